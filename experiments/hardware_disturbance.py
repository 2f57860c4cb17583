"""The worst disturbance, not the worst pulse: per controller of Table 2 (the SMC, the LQR, the
PID ``search`` set), on ideal hardware and under the hardware study's envelope
(``experiments/hardware_study.py``'s ``ENVELOPE``: 5 N m per wheel, 1 ms delay, tilt bias
+0.5 deg, its sensor noise and encoder quantisation):

1. **the worst disturbance of at most 0.5 N m**: ``u_d`` as a signal of ``--K`` piecewise-constant
   control points on the paper's pulse window [10, 11] s (``tj.SignalAxis``, ``|d| <= 0.5``),
   horizon ``--T`` (16 s: 5 s past the window), searched (``twsbr_jax.analysis.worst.worst_case``,
   ``--method``, ``auto``: the gradient, and ``--budget``) for the largest tilt from the window on:
   the worst case of ``always[10,end] abs_theta_deg<=10`` (``WINDOW_REQ``; its robustness is
   ``1 - peak / 10 deg``). ``no-fall`` alone would not rank these signals: its value is the peak
   over the whole run, the start-up transient's (2.5 deg for the LQR) before 5 s, which 0.5 N m
   at 10 s does not exceed. Its waveform, window peak and fall replayed as a one-sample sweep;
2. **the disturbance margin D\\***: ``twsbr_jax.analysis.margin.margin`` of that box (every point's
   bound scaled by k, ``D* = k* 0.5 N m``, no per-axis margins) for ``no-fall``, up to ``--k-max``, to ``--k-tol``
   relative, each scale a search of ``--margin-budget``; the worst waveform found at the smallest
   violating scale (the one just above D\\*) replayed.

Each candidate under the envelope is one sensor-noise realisation (``realisations`` 1).

**The torque limit.** Under the envelope the per-wheel limit ``C_max = 5 N m`` clips ``u_d`` with
the control (docs/model.md §12.4): above about ``2 C_max = 10 N m`` a larger disturbance adds
nothing, so a margin there measures the clipping, not the controller (``clipping`` in the table).
On ideal hardware nothing clips.

Where an ideal run's margin is bounded, its bracket is replayed by the independent NumPy simulator
``tests/hardware_reference.py`` (``reference_check``: the waveform just beyond D* falls, the same
waveform at 0.99 D* does not).

Writes ``results/hardware_disturbance/``: ``<controller>_<hardware>.json`` per run (resumable: a
run whose file exists is skipped unless ``--fresh``), ``summary.csv`` and ``waveforms.png`` (the
worst waveform at 0.5 N m and at the margin, per run). Run: ``python
experiments/hardware_disturbance.py [--runs smc_ideal,...] [--K 10] [--T 16] [--budget 128]
[--margin-budget 64] [--k-max 100] [--k-tol 0.02] [--population 8] [--lr 0.5] [--fresh]``.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

CONTROLLERS = (("smc", "paper"), ("lqr", "paper"), ("pid", "search"))
HARDWARE = ("ideal", "envelope")
WINDOW, D = (10.0, 11.0), 0.5  # the paper's pulse window [s] and the bound on |u_d| [N m]
C_MAX = 5.0  # the envelope's torque limit per wheel [N m]
WINDOW_BOUND = 10.0  # [deg]: the tilt bound whose worst case ranks the signals by their peak tilt
WINDOW_REQ = f"always[{WINDOW[0]:g},end] abs_theta_deg<={WINDOW_BOUND:g}"


def run_names() -> list[str]:
    return [f"{c}_{h}" for c, _ in CONTROLLERS for h in HARDWARE]


def build_plan(name: str, K: int, T: float, requirement: str = "no-fall"):
    """The run's plan: its controller and gains, hardware, and ``u_d`` as K points ``|d| <= D``
    on ``WINDOW``; ``requirement``."""
    import hardware_study as hs

    import twsbr_jax as tj

    ctrl, hw = name.split("_")
    gains = dict(CONTROLLERS)[ctrl]
    sig = tj.SignalAxis(WINDOW[0], WINDOW[1], K, D)
    space = tj.Space(scenario=tj.Scenario(disturbance_signal=sig),
                     hardware=hs.ENVELOPE if hw == "envelope" else None)
    return tj.plan_sweep(ctrl, space, gains=gains, sim=tj.SimOptions(T=T), requirements=[requirement]), sig


def replay(plan, sig, point: dict) -> dict:
    """The point's waveform (its K points), and the one-sample sweep's tilt and fall."""
    import numpy as np

    import twsbr_jax as tj
    from twsbr_jax.analysis.inputs import fixed_plan

    row = tj.sweep(fixed_plan(plan, point, list(plan.requirements)))
    v = sig.values_of(np.asarray([point[c] for c in sig.columns()], float))
    fell_at = float(row["fell_at_s"].iloc[0])
    return {"points_Nm": [float(x) for x in v], "max_abs_theta_deg": float(row["max_abs_theta_deg"].iloc[0]),
            "fell": bool(row["fell"].iloc[0]), "fell_at_s": fell_at if np.isfinite(fell_at) else None,
            "robustness": float(row["robustness"].iloc[0])}


def search(a, budget: int):
    """The searches' settings: the scoreboard's on signal boxes (8 starts, Adam's step 0.5,
    reverse-mode blocks of 200 steps) unless given."""
    from twsbr_jax.analysis.worst import Search

    return Search(method=a.method, budget=budget, seed=a.seed, population=a.population, lr=a.lr, checkpoint=200)


def one_run(name: str, a) -> dict:
    """The worst disturbance of at most D and the margin D* of one run (module docstring)."""
    from twsbr_jax.analysis.margin import margin
    from twsbr_jax.analysis.worst import worst_case

    plan, sig = build_plan(name, a.K, a.T, WINDOW_REQ)
    t0 = time.perf_counter()
    w = worst_case(plan, search(a, a.budget))
    calm = replay(plan, sig, {c: 0.0 for c in sig.columns()})
    out = {"run": name, "signal": sig.text(), "T": a.T, "method": w.method, "requirement": WINDOW_REQ,
           "no_disturbance_window_peak_deg": WINDOW_BOUND * (1.0 - calm["robustness"]),
           "worst": {"simulations": w.simulations, "robustness": w.robustness, "violated": w.violated,
                     "window_peak_deg": WINDOW_BOUND * (1.0 - w.robustness),
                     "statement": w.statement, "wall_s": time.perf_counter() - t0,
                     **replay(plan, sig, w.point)}}
    print(f"{name}: worst at {D:g} N m {out['worst']}", flush=True)
    t0 = time.perf_counter()
    plan, sig = build_plan(name, a.K, a.T)
    try:
        m = margin(plan, search(a, a.margin_budget), k_max=a.k_max,
                   tol=a.k_tol, per_axis=False)
    except ValueError as e:  # the nominal point (no disturbance) already falls
        out["margin"] = {"error": str(e)}
        return out
    mm = {"k_star": m.margin, "D_star_Nm": m.margin * D, "bounded": m.bounded, "simulations": m.simulations,
          "steps": [[k, r] for k, r in m.steps], "wall_s": time.perf_counter() - t0,
          "clipping": name.endswith("envelope") and m.margin * D > 2 * C_MAX}
    if m.point is not None:
        mm["worst_beyond"] = replay(plan, sig, m.point)
    out["margin"] = mm
    print(f"{name}: margin {mm}", flush=True)
    return out


def linear_margin(name: str, K: int, T: float) -> float:
    """The linearised, unsaturated loop's D* for ``|theta| <= pi/2`` (the fall threshold) over K
    points on ``WINDOW`` (``twsbr_jax.control.worst_linf``: ``(pi/2) / sum_j |H_j|``, the worst
    time up to T): a cross-check of the ideal runs' D*, not a bound (the loop is far from linear
    at a fall)."""
    import numpy as np

    import twsbr_jax as tj
    from twsbr_jax.control.gainsets import named_gains
    from twsbr_jax.control.worst_linf import worst_linf_disturbance
    from twsbr_jax.model.params import as_params

    ctrl = name.split("_")[0]
    P = as_params(np.float64)
    w = worst_linf_disturbance(tj.get_controller(ctrl), named_gains(ctrl, dict(CONTROLLERS)[ctrl]), P, P,
                               WINDOW, 1.0, K=K, horizon=T)
    return w.margin(math.pi / 2)


def reference_check(rec: dict) -> dict:
    """The margin's bracket in the independent NumPy simulator (``tests/hardware_reference.py``,
    ideal hardware): the worst waveform just beyond D* (should fall) and the same waveform scaled
    to 0.99 D* (should not)."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "tests"))
    import hardware_reference as hr

    ctrl = rec["run"].split("_")[0]
    pts = np.asarray(rec["margin"]["worst_beyond"]["points_Nm"], float)
    below = pts / np.max(np.abs(pts)) * 0.99 * rec["margin"]["D_star_Nm"]
    out = hr.simulate(ctrl, T=rec["T"], hardware=False, gains=hr.pid_search_gains() if ctrl == "pid" else None,
                      ud=hr.PiecewiseConstant(WINDOW[0], WINDOW[1], np.vstack([pts, below])))
    return {"beyond_fell": bool(out["fell"][0]), "beyond_fell_at_s": float(out["fell_at_s"][0]),
            "below_0.99_D_star_fell": bool(out["fell"][1]),
            "max_abs_theta_deg": [float(x) for x in out["max_abs_theta_deg"]]}


def summary(runs: list[dict]) -> str:
    lines = ["run,calm_window_peak_deg,worst_window_peak_deg,worst_fell,worst_simulations,D_star_Nm,bounded,clipping,"
             "beyond_fell,beyond_max_abs_theta_deg,margin_simulations,linear_D_star_Nm"]
    for r in runs:
        w, m = r["worst"], r["margin"]
        b = m.get("worst_beyond", {})
        lines.append(",".join(str(x) for x in (
            r["run"], f"{r['no_disturbance_window_peak_deg']:.6g}", f"{w['window_peak_deg']:.6g}", w["fell"],
            w["simulations"],
            f"{m['D_star_Nm']:.6g}" if "D_star_Nm" in m else "", m.get("bounded", ""), m.get("clipping", ""),
            b.get("fell", ""), f"{b['max_abs_theta_deg']:.6g}" if b else "", m.get("simulations", ""),
            f"{linear_margin(r['run'], r['settings']['K'], r['T']):.6g}" if r["run"].endswith("ideal") else "")))
    return "\n".join(lines) + "\n"


def figure(runs: list[dict], path: pathlib.Path) -> None:
    """The worst waveform at D (left) and just beyond D* (right) of each run, as steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(len(HARDWARE), 2, figsize=(10, 3.2 * len(HARDWARE)), squeeze=False)
    panels = (("worst", f"worst |u_d| <= {D:g} N m"), ("margin", "just beyond D*"))
    for i, hw in enumerate(HARDWARE):
        for j, (_, what) in enumerate(panels):
            axes[i, j].set_title(f"{hw}: {what}")
        for r in (r for r in runs if r["run"].endswith(hw)):
            for j, (key, _) in enumerate(panels):
                pts = r[key]["points_Nm"] if key == "worst" else r["margin"].get("worst_beyond", {}).get("points_Nm")
                if pts is None:
                    continue
                ctrl = r["run"].split("_")[0]
                edges = np.linspace(WINDOW[0], WINDOW[1], len(pts) + 1)
                axes[i, j].step(edges, list(pts) + [pts[-1]], where="post", label=ctrl,
                                color=f"C{[c for c, _ in CONTROLLERS].index(ctrl)}")
        for ax in axes[i]:
            ax.set_xlabel("t [s]")
            ax.set_ylabel("u_d [N m]")
            if ax.lines:
                ax.legend()
            else:
                ax.text(0.5, 0.5, "no fall found up to the largest scale searched", ha="center",
                        transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="all", help=f"comma-separated of {', '.join(run_names())}, or all")
    ap.add_argument("--K", type=int, default=10)
    ap.add_argument("--T", type=float, default=16.0)
    ap.add_argument("--method", default="auto")
    ap.add_argument("--budget", type=int, default=128)
    ap.add_argument("--margin-budget", type=int, default=64)
    ap.add_argument("--k-max", type=float, default=100.0)
    ap.add_argument("--k-tol", type=float, default=0.02)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--population", type=int, default=8, help="the gradient's starts (CEM's population)")
    ap.add_argument("--lr", type=float, default=0.5, help="the gradient's Adam step in unit coordinates")
    ap.add_argument("--out", default=str(ROOT / "results" / "hardware_disturbance"))
    ap.add_argument("--fresh", action="store_true")
    a = ap.parse_args(argv)
    names = run_names() if a.runs == "all" else a.runs.split(",")
    bad = [n for n in names if n not in run_names()]
    if bad:
        ap.error(f"unknown run {bad[0]!r}: one of {', '.join(run_names())}")
    if a.T < WINDOW[1] + 5.0:
        ap.error(f"--T must be at least {WINDOW[1] + 5.0:g} s (5 s past the signal's window)")

    import twsbr_jax as tj

    tj.configure_cpu()
    import jax

    jax.config.update("jax_enable_x64", True)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        path = out / f"{name}.json"
        if path.exists() and not a.fresh:
            print(f"{name}: {path} exists, skipped", flush=True)
            continue
        rec = {**one_run(name, a), "settings": {k: v for k, v in vars(a).items() if k != "fresh"},
               "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        path.write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    runs = [json.loads((out / f"{n}.json").read_text()) for n in run_names() if (out / f"{n}.json").exists()]
    for rec in runs:
        if rec["run"].endswith("ideal") and rec["margin"].get("bounded") and "reference_check" not in rec:
            rec["reference_check"] = reference_check(rec)
            (out / f"{rec['run']}.json").write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    (out / "summary.csv").write_text(summary(runs))
    figure(runs, out / "waveforms.png")
    print(summary(runs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
