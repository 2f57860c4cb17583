"""A falsification scoreboard (issue 22, item 4): requirement-and-box instances of this robot,
each searched by every method of ``twsbr_jax.analysis.worst`` over several seeds, scored ARCH-COMP style.

Each instance is a ``tj.plan_sweep`` plan (its axes are the box) and requirement texts, at
``--T`` seconds (20 by default). Every (instance, method, seed) is one
``worst_case(plan, Search(method, budget, population, seed, stop_at_violation=True))``: a
falsification run that stops at the first violation. Per instance and method the script reports

* the falsification rate: the share of seeds that found a violation within ``--budget``;
* the median simulations to the first violation over the seeds that found one, counted two ways:
  ``first_violation_at`` as the library reports it and ``sequential``: the index of the first
  violating candidate in the search's own order (what a one-simulation-at-a-time tool would have
  spent). The library used to count a whole generation (one batched program); since it counts
  within the generation, one candidate at a time, the two agree when each candidate is one
  simulation (``realisations`` 1);
* simulations per second (forward simulations over the search's wall time, compile included
  only in each method's first run of an instance: every method's program is compiled once per
  instance, the gradient's reverse-mode program included, which ``twsbr_jax.analysis.worst`` caches
  between seeds) and the gradient's backward passes;
* the scoreboard's total wall time.

Each instance's entry records its own ``settings`` (seeds, budget, T, population, methods, probe),
its ``wall_s`` and when it finished, so with ``--merge`` a reader can tell instances of different
runs apart.

``--probe N`` first runs a uniform sweep of ``N`` samples of each box (the plan itself, drawn
uniformly) and reports the share that violates: how hard the instance is for random sampling.

``interior`` instances (a violating set that no corner or edge of the box reaches, at their own
horizon ``INTERIOR_T``) are checked to be so by a dense probe first (``interior_probe``:
``--edge-points`` points on every edge, corners included, and an ``--inner-grid`` squared grid
inside). For every instance the gradient step's cost in forward simulations is measured in the
process (``gradient_cost``: a step of ``--population`` candidates over a forward generation of
as many, best CPU time of 3), and each run records its simulations to the first violation with
every gradient-step candidate before it counted at that cost (``weighted_first``); the summary
gives their mean and how many seeds falsified within the budget so counted
(``interior_table``).

Where a violation was found in a ``corner`` instance of the LQR or SMC with Table 2 gains, one
counterexample is replayed by the independent NumPy simulator ``tests/hardware_reference.py``
(``simulate_rows``) and its fall / peak tilt reported beside the engine's.

Writes ``results/bench_worst_case.json``. Run:
``python benchmarks/worst_case_scoreboard.py [--seeds 20] [--budget 1500] [--T 20]
[--instances a,b,...] [--probe 512] [--population 64]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import platform
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
TUNED = ROOT / "results" / "tune_smc" / "tuned_gains.json"
METHODS = ("gradient", "cem", "random")
# instances whose controller and gains the NumPy reference has (Table 2's LQR and SMC)
# and a no-fall requirement (the reference computes the metrics, not the windowed signals)
REFERENCE = ("lqr_env_corner", "smc_torque_delay", "smc_env_box")
INTERIOR_T = 10.0  # the horizon of the interior instances (their bounds are set at it) [s]


def instances(T: float) -> dict:
    """name -> (plan, requirements, kind, why). ``kind``: ``easy``, ``corner`` or ``none``
    (the expected verdict, from the ``--probe`` sweeps and the Monte-Carlo study)."""
    import twsbr_jax as tj
    from twsbr_jax.study.axes import Uniform, Values

    sim = tj.SimOptions(T=T)
    ts = min(5.0, T / 4)  # the settling time of the settle forms (5 s at the full T = 20 s)
    noise = tj.Channels(theta=0.001, theta_dot=0.004, v=0.01, phi_dot=0.004, X=0.002, Y=0.002)
    quantum = tj.Channels(s=0.0006, phi=0.004)
    bias = tj.Channels(theta=Uniform(-0.0087, 0.0087))
    env = tj.Hardware(torque_limit=5.0, delay_steps=1.0, noise=noise, bias=bias, quantum=quantum)

    def heading_plan():
        return tj.plan_sweep("lqr", tj.Space(plant=tj.PlantParams(Mp=Uniform(1.0, 12.0)),
                                             scenario=tj.Scenario(heading0=Uniform(math.pi / 2, 3 * math.pi / 2)),
                                             hardware=tj.Hardware(torque_limit=5.0, delay_steps=1.0)),
                             gains="paper", sim=tj.SimOptions(T=INTERIOR_T))

    def plan(ctrl, gains, hw, mp, extra=None):
        return tj.plan_sweep(ctrl, tj.Space(plant=tj.PlantParams(Mp=mp), hardware=hw, gains=extra or {}),
                             gains=gains, sim=sim)

    return {
        "lqr_env_wide": (
            plan("lqr", "paper", env, Uniform(3.0, 60.0)), ["no-fall"], "easy",
            "Table 2 LQR, the README's hardware envelope with a tilt bias of either sign, "
            "Mp in 3-60 kg: falls above ~27-37 kg, a large share of the box"),
        "lqr_env_corner": (
            plan("lqr", "paper", env, Uniform(3.0, 30.0)), ["no-fall"], "corner",
            "the same, Mp in 3-30 kg: only the heavy end with a negative bias falls"),
        "smc_torque_delay": (
            plan("smc", "paper", tj.Hardware(torque_limit=Uniform(2.0, 6.0), delay_steps=Values(0, 1, 2, 4, 8)),
                 Uniform(3.0, 100.0)), ["no-fall"], "corner",
            "Table 2 SMC, no sensor noise, torque limit 2-6 N m, delay 0-8 periods, Mp 3-100 kg: "
            "it needs ~0.04 N m per kg, so only heavy bodies on weak motors fall"),
        "smc_tuned_env": (
            plan("smc", str(TUNED), env, Uniform(3.0, 50.0)), ["no-fall"], "corner",
            "the tuned SMC under the envelope, Mp 3-60 kg: falls only near the top of the mass range"),
        "pid_noise_settle": (
            plan("pid", "search",
                 tj.Hardware(torque_limit=5.0, delay_steps=1.0,
                             noise=tj.Channels(theta=Uniform(0.0, 0.004), theta_dot=Uniform(0.0, 0.016),
                                               v=Uniform(0.0, 0.04))),
                 Uniform(3.0, 15.0)), [f"settle[{ts:g}] abs_theta_deg<=2.1"], "corner",
            "the PID search set with sensor noise of 0-4x the envelope's on tilt, tilt rate and "
            "speed, Mp 3-15 kg: after 5 s the tilt stays within 2.1 deg (light bodies with noisy "
            "tilt break it)"),
        "lqr_settle": (
            plan("lqr", "paper",
                 tj.Hardware(torque_limit=5.0, delay_steps=1.0, noise=noise, bias=bias, quantum=quantum),
                 Uniform(3.0, 25.0)), [f"settle[{ts:g}] abs_theta_deg<=1.73"], "corner",
            "Table 2 LQR under the envelope, Mp 3-25 kg (none falls): after 5 s the tilt stays "
            "within 1.73 deg (the figure-eight's own tilt is 1.5-1.76 deg)"),
        "smc_env_box": (
            plan("smc", "paper", env._replace(delay_steps=Values(0, 1, 2)), Uniform(0.5, 100.0)), ["no-fall"], "corner",
            "Table 2 SMC under the envelope with a bias of either sign and delay 0-2 periods, Mp "
            "0.5-100 kg: the Monte-Carlo study (bias +0.5 deg, delay 1) saw no fall; only the sharp "
            "vertex 100 kg, -0.5 deg, 2 periods falls"),
        "lqr_env_light_none": (
            plan("lqr", "paper", tj.Hardware(
                torque_limit=Uniform(4.0, 6.0), delay_steps=Values(0, 1, 2),
                noise=tj.Channels(**{ch: Uniform(0.5 * getattr(noise, ch), 2.0 * getattr(noise, ch))
                                     for ch in ("theta", "theta_dot", "v", "phi_dot", "X", "Y")}),
                bias=bias, quantum=quantum), Uniform(3.0, 15.0)), ["no-fall"], "none",
            "Table 2 LQR over experiments/hardware_worst.py's whole envelope box (bias of either "
            "sign, each noise std 0.5-2x, delay 0-2, torque 4-6 N m: 9 axes), Mp 3-15 kg: its "
            "worst-case first falling mass is ~22 kg, so nothing here should fall"),
        "lqr_heading_interior": (heading_plan(), ["rms_tracking_error_m<=0.617"], "interior",
            "Table 2 LQR, 5 N m, 1 ms delay, starting facing backwards (initial heading error "
            "pi/2 to 3 pi/2 rad), Mp 1-12 kg, T = 10 s whatever --T: the RMS tracking error peaks "
            "at 0.622 m near 5 kg and 2.7 rad; the box's edges reach 0.612 m at most (dense probe), "
            "so only an interior region violates the 0.617 m bound"),
        "lqr_heading_interior_tight": (heading_plan(), ["rms_tracking_error_m<=0.620"], "interior",
            "the same box with a 0.620 m bound: a smaller interior region around the peak"),
        "lqr_heading_interior_peak": (heading_plan(), ["rms_tracking_error_m<=0.6213"], "interior",
            "the same box with a 0.6213 m bound, 0.3 mm under the peak (0.6216 m): a small region"),
    }


def _sequential_first(history) -> int | None:
    """The 1-based index of the first violating candidate in the search's order."""
    import numpy as np

    r = history["robustness"].to_numpy() if len(history) else np.zeros(0)
    i = np.flatnonzero(r < 0)
    return int(i[0]) + 1 if len(i) else None


def probe(plan, reqs, n: int) -> dict:
    import twsbr_jax as tj

    t0 = time.perf_counter()
    df = tj.sweep(dataclasses.replace(plan, samples=n, requirements=tuple(reqs)))
    r = df["robustness"].to_numpy()
    return {"samples": n, "violating_share": float((r < 0).mean()), "min_robustness": float(r.min()),
            "wall_s": time.perf_counter() - t0}


def interior_probe(plan, reqs, per_edge: int, inner: int) -> dict:
    """Check that no corner or edge of the box violates: ``per_edge`` evenly spaced points on
    every edge of the box (its corners included; each pair of continuous axes' faces for more
    than two axes: every point with all but one axis at an end) and an ``inner`` x ``inner``
    grid of the interior (every other axis at the box's centre beyond two), simulated as one
    sweep each. Reports the worst robustness on the edges and inside, and the violating share
    of each."""
    import itertools

    import numpy as np

    from twsbr_jax.analysis.inputs import plan_inputs

    t0 = time.perf_counter()
    plan = dataclasses.replace(plan, requirements=tuple(reqs))
    inp = plan_inputs(plan)
    dims = inp.box()
    k = len(dims)
    t = np.linspace(0.0, 1.0, per_edge)
    edge = [np.array(c, float) for c in itertools.product((0.0, 1.0), repeat=k - 1)]
    U_edge = np.vstack([np.insert(np.tile(c, (per_edge, 1)), j, t, axis=1) for j in range(k) for c in edge])
    g = (np.arange(inner) + 0.5) / inner
    U_in = np.full((inner * inner, k), 0.5)
    U_in[:, 0], U_in[:, min(1, k - 1)] = np.repeat(g, inner), np.tile(g, inner)

    ev_rows = _rows_robustness(plan, inp, dims)
    r_edge, r_in = ev_rows(U_edge), ev_rows(U_in)
    return {"per_edge": per_edge, "edge_points": len(U_edge), "inner_grid": inner,
            "edge_min_robustness": float(r_edge.min()), "edge_violating": int((r_edge < 0).sum()),
            "inner_min_robustness": float(r_in.min()), "inner_violating_share": float((r_in < 0).mean()),
            "interior_only": bool((r_edge >= 0).all() and (r_in < 0).any()),
            "wall_s": time.perf_counter() - t0}


def _rows_robustness(plan, inp, dims):
    """``f(U) -> robustness`` of the points ``U`` (unit coordinates of ``dims``) on the plan's
    own evaluator, in chunks of 256."""
    from twsbr_jax.analysis.evaluator import Evaluator, unit_values

    ev = Evaluator(plan, inp.fixed, dims)
    return lambda U: ev.run(ev.rows(len(U), unit_values(dims, U)), 256)["robustness"].to_numpy()


def gradient_cost(plan, reqs, population: int, rounds: int = 3) -> dict:
    """What one gradient step of ``population`` candidates costs in forward simulations on this
    instance: the best process CPU time (and wall time) of the step (the mode the search picks)
    over that of one forward generation of as many candidates (the search's own evaluation),
    same process, interleaved, after a compile of each."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from twsbr_jax.analysis.evaluator import Evaluator, gradient_mode
    from twsbr_jax.analysis.inputs import plan_inputs
    from twsbr_jax.analysis.search import Objective
    from twsbr_jax.analysis.worst import Search

    plan = dataclasses.replace(plan, requirements=tuple(reqs))
    inp = plan_inputs(plan)
    dims = inp.box()
    ob = Objective(Evaluator(plan, inp.fixed, dims), dims, Search(population=population))
    U = np.random.default_rng(0).uniform(size=(population, len(dims)))
    jobs = {"forward": lambda: ob.evaluate(U),
            "gradient": lambda: jax.block_until_ready(ob.gradient(jnp.asarray(U), {}))}
    best = {k: [math.inf, math.inf] for k in jobs}
    for f in jobs.values():
        f()
    for _ in range(rounds):
        for k, f in jobs.items():
            t, c = time.perf_counter(), time.process_time()
            f()
            best[k] = [min(best[k][0], time.perf_counter() - t), min(best[k][1], time.process_time() - c)]
    return {"mode": gradient_mode(dims), "population": population,
            "forward_s": best["forward"], "gradient_s": best["gradient"],
            "cost_cpu": best["gradient"][1] / best["forward"][1], "cost_wall": best["gradient"][0] / best["forward"][0]}


def weighted_first(history, cost: float) -> float | None:
    """Forward simulations to the first violation with each gradient-step candidate before it
    counted as ``cost`` simulations (the first generation's and re-runs' as one)."""
    import numpy as np

    if not len(history):
        return None
    r = history["robustness"].to_numpy()
    i = np.flatnonzero(r < 0)
    if not len(i):
        return None
    upto = history.iloc[:i[0] + 1]
    steps = int((upto["stage"] == "gradient").sum())
    return float(len(upto) - steps + cost * steps)


def verify(plan, reqs, point: dict, T: float) -> dict:
    """Replay ``point`` with the engine (a one-row sweep) and the NumPy reference."""
    sys.path.insert(0, str(ROOT / "tests"))
    import hardware_reference as ref

    import twsbr_jax as tj
    from twsbr_jax.analysis.inputs import fixed_plan

    row = tj.sweep(fixed_plan(plan, point, reqs))
    ctrl = plan.controller.name
    m = ref.simulate_rows(row, ctrl, T=T)
    return _finite({"requirements": reqs,"point": point, "engine": {"robustness": float(row["robustness"].iloc[0]),
                                       "fell": bool(row["fell"].iloc[0]),
                                       "fell_at_s": float(row["fell_at_s"].iloc[0]),
                                       "max_abs_theta_deg": float(row["max_abs_theta_deg"].iloc[0])},
            "reference": {"fell": bool(m["fell"][0]), "fell_at_s": float(m["fell_at_s"][0]),
                          "max_abs_theta_deg": float(m["max_abs_theta_deg"][0])}})


def _finite(x):
    """NaN (e.g. ``fell_at_s`` of a sample that did not fall) as JSON null."""
    import math

    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def summarise(runs: list) -> dict:
    import numpy as np

    hit = [r for r in runs if r["violated"]]
    sims = sum(r["simulations"] for r in runs)
    wall = sum(r["wall_s"] for r in runs)
    return {
        "seeds": len(runs),
        "falsification_rate": len(hit) / len(runs),
        "median_first_violation_at": float(np.median([r["first_violation_at"] for r in hit])) if hit else None,
        "median_first_violation_sequential": float(np.median([r["sequential"] for r in hit])) if hit else None,
        "simulations": sims, "wall_s": wall, "simulations_per_s": sims / wall if wall else None,
        "backward_passes": sum(r["backward"] for r in runs),
        "worst_robustness": min(r["robustness"] for r in runs),
        # a gradient-step candidate counted at its cost in forward simulations (gradient_cost)
        "mean_first_violation_sequential": float(np.mean([r["sequential"] for r in hit])) if hit else None,
        "mean_first_violation_weighted": float(np.mean([r["weighted_first"] for r in hit]))
        if hit and all(r.get("weighted_first") is not None for r in hit) else None,
        "falsified_within_budget_weighted": sum(1 for r in hit if (r.get("weighted_first") or math.inf) <= r["budget"])
        if all("budget" in r for r in runs) else None,
    }


def interior_table(rec: dict) -> str:
    """The interior instances: falsification within the budget with gradient steps at their
    cost, and the mean simulations to the first violation (weighted, and as the library counts)."""
    lines = ["| instance | budget | method | falsified (gradient steps at their cost) | mean sims to 1st violation, "
             "weighted | mean, one a candidate | gradient step cost (forward sims a candidate) |",
             "|---|---|---|---|---|---|---|"]
    for name, inst in rec["instances"].items():
        if inst["kind"] != "interior":
            continue
        cost = inst.get("gradient_cost", {}).get("cost_cpu")
        for m, s in inst["methods"].items():
            w, q = s.get("mean_first_violation_weighted"), s.get("mean_first_violation_sequential")
            lines.append(f"| {name} | {inst['settings']['budget']} | {m} | "
                         f"{s.get('falsified_within_budget_weighted')}/{s['seeds']} | "
                         f"{'–' if w is None else f'{w:.0f}'} | {'–' if q is None else f'{q:.0f}'} | "
                         f"{f'{cost:.2f}' if m == 'gradient' and cost else '1'} |")
    return "\n".join(lines)


def table(rec: dict) -> str:
    lines = ["| instance | expected | probe: violating share | method | falsification rate | median sims to 1st "
             "violation (batched / sequential) | sims/s | backward passes | worst robustness |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, inst in rec["instances"].items():
        share = inst.get("probe", {}).get("violating_share")
        for m, s in inst["methods"].items():
            med = ("–" if s["median_first_violation_at"] is None else
                   f"{s['median_first_violation_at']:.0f} / {s['median_first_violation_sequential']:.0f}")
            lines.append(f"| {name} | {inst['kind']} | {'' if share is None else f'{share:.3f}'} | {m} | "
                         f"{s['falsification_rate']:.2f} ({round(s['falsification_rate'] * s['seeds'])}/{s['seeds']}) "
                         f"| {med} | {s['simulations_per_s']:.1f} | {s['backward_passes']} | "
                         f"{s['worst_robustness']:.4g} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--budget", type=int, default=1500)
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--population", type=int, default=64)
    ap.add_argument("--instances", default="all", help="comma-separated names, or all")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--probe", type=int, default=512, help="uniform samples per box (0: none)")
    ap.add_argument("--edge-points", type=int, default=64, help="interior instances: probe points per edge")
    ap.add_argument("--inner-grid", type=int, default=32, help="interior instances: probe grid per axis inside")
    ap.add_argument("--out", default=str(ROOT / "results" / "bench_worst_case.json"))
    ap.add_argument("--merge", action="store_true",
                    help="keep the instances of an existing --out; each named one is replaced when it finishes")
    a = ap.parse_args(argv)

    import twsbr_jax as tj

    tj.configure_cpu()
    import jax

    jax.config.update("jax_enable_x64", True)
    from twsbr_jax.analysis.worst import Search, worst_case

    allinst = instances(a.T)
    names = list(allinst) if a.instances == "all" else a.instances.split(",")
    methods = a.methods.split(",")
    t_start = time.perf_counter()
    settings = {"seeds": a.seeds, "budget": a.budget, "T": a.T, "population": a.population,
                "methods": methods, "probe": a.probe, "stop_at_violation": True}
    rec = {"settings": {**settings, "argv": ["python", *sys.argv]},
           "machine": {"cpu": _cpu(), "cores": _cores(), "python": platform.python_version(),
                       "jax": jax.__version__, "devices": len(jax.devices())},
           "instances": {}}
    if a.merge and pathlib.Path(a.out).exists():
        old = json.loads(pathlib.Path(a.out).read_text())
        # every old instance stays until its new run finishes: a run stopped part way keeps the
        # old entries of the instances it had not finished. Entries from before per-instance
        # settings get the settings of the file they came from, with the seeds their runs have.
        for k, v in old["instances"].items():
            if "settings" not in v:
                v["settings"] = {**(old.get("settings") or {}),
                                 "seeds": max(len(r) for r in v["runs"].values()),
                                 "recorded": "at merge, from the earlier file's global settings"}
                v["settings"].pop("argv", None)
        rec["instances"] = old["instances"]
        rec["earlier_wall_s"] = old.get("wall_s", 0.0) + old.get("earlier_wall_s", 0.0)
        rec["earlier_settings"] = old.get("settings")
    for name in names:
        plan, reqs, kind, why = allinst[name]
        t_inst = time.perf_counter()
        inst = {"kind": kind, "why": why, "requirements": reqs, "controller": plan.controller.name,
                "settings": {**settings, "argv": ["python", *sys.argv]}, "methods": {}, "runs": {}}
        if a.probe:
            inst["probe"] = probe(plan, reqs, a.probe)
            print(f"{name}: probe {inst['probe']}", flush=True)
        if kind == "interior":
            inst["interior_probe"] = interior_probe(plan, reqs, a.edge_points, a.inner_grid)
            print(f"{name}: interior probe {inst['interior_probe']}", flush=True)
        cost = 1.0
        if "gradient" in methods:
            inst["gradient_cost"] = gradient_cost(plan, reqs, a.population)
            cost = inst["gradient_cost"]["cost_cpu"]
            print(f"{name}: gradient cost {inst['gradient_cost']}", flush=True)
        for m in methods:
            runs = []
            for s in range(a.seeds):
                t0 = time.perf_counter()
                r = worst_case(dataclasses.replace(plan, requirements=tuple(reqs)),
                               Search(method=m, budget=a.budget, population=a.population, seed=s,
                                      stop_at_violation=True))
                runs.append({"seed": s, "violated": r.violated, "robustness": r.robustness,
                             "simulations": r.simulations, "first_violation_at": r.first_violation_at,
                             "sequential": _sequential_first(r.history), "backward": r.backward,
                             "weighted_first": weighted_first(r.history, cost if m == "gradient" else 1.0),
                             "budget": a.budget,
                             "wall_s": time.perf_counter() - t0, "point": r.point})
                print(f"{name} {m} seed {s}: {r.violated} {r.robustness:.4g} sims {r.simulations} "
                      f"first {r.first_violation_at} wall {runs[-1]['wall_s']:.1f}s", flush=True)
            inst["runs"][m] = runs
            inst["methods"][m] = summarise(runs)
        if kind == "corner" and name in REFERENCE:
            found = [r for m in methods for r in inst["runs"][m] if r["violated"]]
            if found:
                best = min(found, key=lambda r: r["robustness"])
                inst["reference_check"] = verify(plan, reqs, best["point"], a.T)
                print(f"{name}: reference check {inst['reference_check']}", flush=True)
        inst["wall_s"] = time.perf_counter() - t_inst
        inst["finished_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        rec["instances"][name] = inst
        rec["wall_s"] = time.perf_counter() - t_start
        _write(a.out, rec)
    rec["wall_s"] = time.perf_counter() - t_start
    _write(a.out, rec)
    print(table(rec))
    print(interior_table(rec))
    print(f"total wall time {rec['wall_s']:.0f} s")
    return 0


def _write(out: str, rec: dict) -> None:
    """Write ``rec`` to ``out`` atomically (a run stopped mid-write leaves the previous file)."""
    path = pathlib.Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    tmp.replace(path)


def _cpu() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except Exception:  # pragma: no cover
        return platform.processor()


def _cores() -> int:
    import os

    return os.cpu_count() or 0


if __name__ == "__main__":
    raise SystemExit(main())
