"""The hardware study's verdicts as worst cases (issue 22, item 5).

``experiments/hardware_study.py`` gives Monte-Carlo verdicts under one hardware envelope
(``ENVELOPE``: tilt bias +0.5 deg, its sensor noise, 1 ms delay, 5 N m per wheel), e.g. the first
body mass that falls. Here the envelope is a box, searched for its worst case
(``twsbr_jax.analysis.worst``):

* tilt bias of either sign: ``bias_theta`` in [-0.0087, +0.0087] rad;
* each sensor-noise std in [0.5x, 2x] of the envelope's, independently (6 axes: tilt, tilt rate,
  speed, yaw rate, X, Y); the encoder quantisation stays as the envelope's;
* delay 0, 1 or 2 periods (``Values(0, 1, 2)``);
* torque limit 4-6 N m per wheel (5 N m +-20 %).

For each run of the study's ``RUNS``:

1. **the worst-case first falling mass** (``twsbr_jax.first_fall``, as ``twsbr first-fall``):
   bisection over Mp in [0.5, 100] kg (to ``--mass-tol``), at each mass the box's corners (at
   most ``--corners``) and a CEM search of the box (``--ff-budget`` simulations, stopping at the
   first violation of no-fall), each candidate the ``--quantile`` (0.5: the median) of its
   robustness over ``--realisations`` (16) noise realisations; beside it the same bisection at
   the study's own point (the envelope, bias +0.5 deg) and at its mirror (bias -0.5 deg), one
   simulation per mass;
2. **the margin k\\* of the box at the nominal 3 kg** (``twsbr_jax.analysis.margin.margin``: every axis's
   range about its centre scaled by k), and the per-axis margins (only that axis scaled, the
   others at their centres: bias 0, noise 1.25x, delay 1, torque 5 N m). The joint box at ``k``
   holds every one-axis box at ``k``, so ``k*`` is at most each per-axis margin:
   ``margins.csv``'s ``k_star_at_most`` is that bound where the joint search stopped above it
   (CEM, a local search, can miss a violation strictly inside the box). Each has its own
   smaller search budget (one axis: ``--axis-budget``), for ``--margin-axes`` (by default the
   bias, the tilt noise, the delay and the torque limit; ``lqr_paper``'s were run for all nine).

**Horizon.** ``--T 10`` s, not the study's 150 s: every fall of the study's 1,920 envelope runs
(``results/hardware/mass.csv``) happened in the start-up transient, before 4.4 s. The verdict's
two bracketing points (the worst point found at the first falling mass and at the last safe
one) are replayed at 150 s, and the replay's verdicts are written beside them
(``check_T150``).

Writes ``results/hardware_worst/``: ``<run>.json`` per run (every bisection step with its worst
point and simulations, resumable: a run whose file exists is skipped unless ``--fresh``),
``verdicts.csv`` and ``margins.csv``. Run: ``python experiments/hardware_worst.py [--runs
lqr_paper,...] [--T 10] [--ff-budget 4096] [--realisations 16] [--quantile 0.5]
[--corners 64] [--budget 256] [--axis-budget 32] [--k-tol 0.02] [--fresh]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

BIAS = 0.0087
NOISE = {"theta": 0.001, "theta_dot": 0.004, "v": 0.01, "phi_dot": 0.004, "X": 0.002, "Y": 0.002}
NOISE_COLUMNS = {"theta": "noise_theta_rad", "theta_dot": "noise_theta_dot_rad_s", "v": "noise_v_m_s",
                 "phi_dot": "noise_phi_dot_rad_s", "X": "noise_X_m", "Y": "noise_Y_m"}
MASS_RANGE = (0.5, 100.0)
NOMINAL_MASS = 3.0


def box_hardware(centre_except: str | None = None, *, every_axis: bool = True):
    """The envelope as a box (``every_axis``), or with only the column ``centre_except`` a
    range and the other axes at their centres (a per-axis margin's plan)."""
    import twsbr_jax as tj
    from twsbr_jax.study.axes import Uniform, Values

    def ax(column, lo, hi, centre):
        if every_axis or column == centre_except:
            return Uniform(lo, hi)
        return centre

    noise = tj.Channels(**{ch: ax(NOISE_COLUMNS[ch], 0.5 * s, 2.0 * s, 1.25 * s) for ch, s in NOISE.items()})
    delay = Values(0, 1, 2) if every_axis or centre_except == "delay_steps" else 1.0
    return tj.Hardware(torque_limit=ax("torque_limit_Nm", 4.0, 6.0, 5.0), delay_steps=delay, noise=noise,
                       bias=tj.Channels(theta=ax("bias_theta_rad", -BIAS, BIAS, 0.0)),
                       quantum=tj.Channels(s=0.0006, phi=0.004))


AXES = ["bias_theta_rad", *NOISE_COLUMNS.values(), "delay_steps", "torque_limit_Nm"]
# the per-axis margins computed by default: the tilt noise stands for the six noise channels (for
# Table 2's LQR all six came out at k_max = 100, i.e. beyond 150x the envelope's noise)
MARGIN_AXES = ["bias_theta_rad", "noise_theta_rad", "delay_steps", "torque_limit_Nm"]


def plan_at(ctrl, gains, mass: float, hardware, T: float):
    import twsbr_jax as tj

    return tj.plan_sweep(ctrl, tj.Space(plant=tj.PlantParams(Mp=mass), hardware=hardware), gains=gains,
                         sim=tj.SimOptions(T=T))


def replay(ctrl, gains, mass, point: dict, T: float, a) -> dict:
    """The sweep of ``point`` (at ``mass``) at horizon ``T`` over the verdict's realisations:
    their ``--quantile`` of the robustness decides, as in the bisection."""
    import numpy as np

    import twsbr_jax as tj
    from twsbr_jax.analysis.first_fall import point_plan, quantile_value

    plan = plan_at(ctrl, gains, mass, box_hardware(), T)
    rows = tj.sweep(point_plan(plan, mass, point, ["no-fall"], a.realisations))
    fa = rows["fell_at_s"].to_numpy(float)
    value = quantile_value(rows, a.quantile)
    return {"Mp_kg": mass, "T": T, "fell": bool(value < 0), "robustness": value,
            "fell_share": float(np.mean(rows["fell"].to_numpy(bool))),
            "first_fell_at_s": float(np.nanmin(fa)) if np.isfinite(fa).any() else None}


def one_run(ctrl, gains, label, a, out: pathlib.Path) -> dict:
    import twsbr_jax as tj
    from twsbr_jax.analysis.first_fall import bisect_mass, first_fall
    from twsbr_jax.analysis.margin import margin
    from twsbr_jax.analysis.worst import Search

    path = out / f"{label}.json"
    if path.exists() and not a.fresh:
        print(f"{label}: {path} exists, kept (--fresh reruns it)", flush=True)
        return json.loads(path.read_text())
    t0 = time.perf_counter()
    rec = {"run": label, "controller": ctrl, "gains": gains if not gains.endswith(".json") else
           str(pathlib.Path(gains).relative_to(ROOT)), "T": a.T, "budget": a.budget,
           "axis_budget": a.axis_budget, "method": "cem", "population": a.population,
           "mass_tol_kg": a.mass_tol, "first_fall_budget": a.ff_budget, "realisations": a.realisations,
           "quantile": a.quantile, "corners": a.corners, "k_max": a.k_max, "k_tol": a.k_tol,
           "argv": ["python", *sys.argv]}
    search = Search(method="cem", budget=a.budget, population=a.population, seed=0, stop_at_violation=True,
                    spread=4)
    ff_search = Search(method="cem", budget=a.ff_budget, population=a.population, seed=0,
                       stop_at_violation=True, realisations=a.realisations, quantile=a.quantile)
    sims = {"n": 0}

    def point_at(bias):
        hw = tj.Hardware(torque_limit=5.0, delay_steps=1.0, noise=tj.Channels(**NOISE),
                         bias=tj.Channels(theta=bias), quantum=tj.Channels(s=0.0006, phi=0.004))

        def falls(mass):
            row = tj.sweep(dataclasses.replace(plan_at(ctrl, gains, mass, hw, a.T), requirements=("no-fall",)))
            sims["n"] += 1
            return bool(row["robustness"].iloc[0] < 0), {"robustness": float(row["robustness"].iloc[0])}
        return falls

    verdicts = {}
    for name, bias in (("study_point_plus", +BIAS), ("study_point_minus", -BIAS)):
        t1 = time.perf_counter()
        first, bad, _, safe, raw = bisect_mass(point_at(bias), *MASS_RANGE, a.mass_tol)
        verdicts[name] = {"first_falling_mass_kg": first, "at_first": bad, "last_safe": safe,
                          "steps": [{"Mp_kg": m, "falls": f, **info} for m, f, info in raw],
                          "wall_s": time.perf_counter() - t1}
        print(f"{label} {name}: first falling mass {first} ({time.perf_counter() - t1:.0f} s)", flush=True)
    t1 = time.perf_counter()
    r = first_fall(plan_at(ctrl, gains, NOMINAL_MASS, box_hardware(), a.T), MASS_RANGE, tol=a.mass_tol,
                   search=ff_search, corners=a.corners,
                   progress=lambda s: print(f"  {s.Mp_kg:.6g} kg: {'falls' if s.falls else 'safe'} "
                                            f"({s.found_by}, {s.wall_s:.0f} s)", flush=True))
    sims["n"] += r.simulations
    verdicts["worst_case"] = {**r.to_json(), "wall_s": time.perf_counter() - t1}
    print(f"{label} worst_case: {r.statement} ({time.perf_counter() - t1:.0f} s)", flush=True)
    w = verdicts["worst_case"]
    checks = {}
    if w["first_falling_mass_kg"] is not None:
        checks["at_first"] = replay(ctrl, gains, w["first_falling_mass_kg"], w["at_first"]["point"], 150.0, a)
        if w["last_safe_mass_kg"] is not None:
            checks["last_safe"] = replay(ctrl, gains, w["last_safe_mass_kg"], w["last_safe"]["point"], 150.0, a)
    else:  # nothing falls: the worst point at 100 kg, replayed
        checks["at_100kg"] = replay(ctrl, gains, MASS_RANGE[1], w["last_safe"]["point"], 150.0, a)
    w["check_T150"] = checks
    rec["mass"] = verdicts

    t1 = time.perf_counter()
    nominal = plan_at(ctrl, gains, NOMINAL_MASS, box_hardware(), a.T)
    try:
        m = margin(nominal, search, k_max=a.k_max, tol=a.k_tol, per_axis=False)
        joint = {"margin": m.margin, "bounded": m.bounded, "point": m.point, "simulations": m.simulations,
                 "steps": m.steps}
    except ValueError as e:  # the nominal point already violates
        joint = {"margin": 0.0, "bounded": True, "error": str(e)}
    sims["n"] += joint.get("simulations", 0)
    per_axis = {}
    axis_search = dataclasses.replace(search, budget=a.axis_budget, population=min(a.population, a.axis_budget))
    for col in a.margin_axes.split(","):
        p = plan_at(ctrl, gains, NOMINAL_MASS, box_hardware(col, every_axis=False), a.T)
        try:
            mi = margin(p, axis_search, k_max=a.k_max, tol=a.k_tol, per_axis=False)
            per_axis[col] = {"margin": mi.margin, "bounded": mi.bounded, "point": mi.point,
                             "simulations": mi.simulations}
        except ValueError as e:
            per_axis[col] = {"margin": 0.0, "bounded": True, "error": str(e)}
        sims["n"] += per_axis[col].get("simulations", 0)
        print(f"{label} margin {col}: {per_axis[col]['margin']:.4g}", flush=True)
    rec["margin"] = {"Mp_kg": NOMINAL_MASS, "joint": joint, "per_axis": per_axis,
                     "wall_s": time.perf_counter() - t1}
    print(f"{label} margin k* = {joint['margin']:.4g} ({time.perf_counter() - t1:.0f} s)", flush=True)
    rec["simulations"] = sims["n"]
    rec["wall_s"] = time.perf_counter() - t0
    path.write_text(json.dumps(_finite(rec), indent=1, allow_nan=False) + "\n")
    return rec


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def tables(recs: list, out: pathlib.Path):
    import pandas as pd

    rows, mrows = [], []
    for r in recs:
        v = r["mass"]
        w = v["worst_case"]
        pt = (w.get("at_first") or {}).get("point") or {}
        rows.append({"run": r["run"], "T_s": r["T"],
                     "first_falling_mass_bias_plus_kg": v["study_point_plus"]["first_falling_mass_kg"],
                     "first_falling_mass_bias_minus_kg": v["study_point_minus"]["first_falling_mass_kg"],
                     "worst_case_first_falling_mass_kg": w["first_falling_mass_kg"],
                     **{f"worst_{k}": val for k, val in pt.items()},
                     "worst_case_simulations": sum(s.get("simulations", 0) for s in w["steps"]),
                     "check_T150": json.dumps(w.get("check_T150", {})),
                     "wall_s": r["wall_s"]})
        m = r["margin"]
        # the joint box at k contains each one-axis box at k, so k* <= every per-axis margin: a
        # joint search that found no violation beyond one of them missed it (a local search)
        axis_min = min([p["margin"] for p in m["per_axis"].values() if p.get("bounded")], default=math.inf)
        mrows.append({"run": r["run"], "Mp_kg": m["Mp_kg"], "k_star": m["joint"]["margin"],
                      "bounded": m["joint"]["bounded"],
                      "k_star_at_most": min(m["joint"]["margin"] if m["joint"]["bounded"] else math.inf, axis_min),
                      **{f"k_{c}": m["per_axis"][c]["margin"] for c in m["per_axis"]},
                      "worst_point_at_k_star": json.dumps(m["joint"].get("point")),
                      "simulations": m["joint"].get("simulations", 0)
                      + sum(p.get("simulations", 0) for p in m["per_axis"].values())})
    pd.DataFrame(rows).to_csv(out / "verdicts.csv", index=False, float_format="%.6g")
    pd.DataFrame(mrows).to_csv(out / "margins.csv", index=False, float_format="%.6g")
    return pd.DataFrame(rows), pd.DataFrame(mrows)


def main(argv=None) -> int:
    from hardware_study import RUNS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=",".join(r[2] for r in RUNS))
    ap.add_argument("--T", type=float, default=10.0)
    ap.add_argument("--budget", type=int, default=256, help="simulations per worst-case search of a margin")
    ap.add_argument("--ff-budget", type=int, default=4096,
                    help="simulations of the search at each mass of the first-fall bisection")
    ap.add_argument("--realisations", type=int, default=16, help="noise realisations per candidate (first fall)")
    ap.add_argument("--quantile", type=float, default=0.5, help="of the robustness over them (first fall)")
    ap.add_argument("--corners", type=int, default=64, help="corners of the box tried at each mass, at most")
    ap.add_argument("--axis-budget", type=int, default=32, help="per worst-case search of one axis")
    ap.add_argument("--population", type=int, default=64)
    ap.add_argument("--margin-axes", default=",".join(MARGIN_AXES),
                    help=f"per-axis margins of these columns (all: {','.join(AXES)})")
    ap.add_argument("--mass-tol", type=float, default=0.25, help="kg")
    ap.add_argument("--k-max", type=float, default=100.0)
    ap.add_argument("--k-tol", type=float, default=0.02, help="relative")
    ap.add_argument("--out", default=str(ROOT / "results" / "hardware_worst"))
    ap.add_argument("--fresh", action="store_true")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    wanted = a.runs.split(",")
    recs = [one_run(ctrl, gains, label, a, out) for ctrl, gains, label in RUNS if label in wanted]
    v, m = tables([r for r in recs], out)
    print(v.drop(columns=["check_T150"]).to_string(index=False))
    print(m.drop(columns=["worst_point_at_k_star"]).to_string(index=False))
    print(f"wall {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    import jax

    import twsbr_jax as tj

    tj.configure_cpu()
    jax.config.update("jax_enable_x64", True)
    raise SystemExit(main())
