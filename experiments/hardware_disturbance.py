"""The worst disturbance of at most D (default 0.5 N m) for each design of the hardware study, on
ideal hardware and under the study's envelope (``experiments/hardware_study.py``'s
``ENVELOPE``), by ``twsbr worst-case`` over a signal axis (docs/model.md §5.1).

The disturbance ``u_d`` is a piecewise-constant signal of ``--K`` control points over the paper's
pulse window (10 to 11 s), each in ``[-D, D]``: the paper's pulse of 0.5 N m is one point of
that box. Each design's worst waveform (``tj.worst_case``, ``--method``, ``--budget``
simulations, no-fall and the tilt bound ``--tilt``) is written with its robustness and drawn.
The horizon is ``--T`` (default 16 s: 5 s past the window). Under the envelope's 5 N m torque
limit the signal is clipped with the control (docs/model.md §12.4).

This is a small version: one search per design and hardware, not a margin; ``--quick`` runs a
2 s horizon with the window at 0.5-1.5 s and a budget of 8 (a check that it runs, nothing to
report). Writes ``--out`` (default ``results/hardware_disturbance/``): ``worst.csv`` (one row
per design and hardware: robustness, violated, simulations, the worst points), ``worst.json``
and ``waveforms.png``. Run: ``python experiments/hardware_disturbance.py [--K 20] [--D 0.5]
[--T 16] [--budget 256] [--method auto] [--tilt 20] [--runs lqr_paper,...] [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import jax
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

import twsbr_jax as tj
from twsbr_jax.analysis.worst import Search, worst_case

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
from hardware_study import ENVELOPE, RUNS  # noqa: E402


def search_one(ctrl, gains, hardware, a) -> dict:
    """One worst case of the signal box for a design on ``hardware`` (None: ideal)."""
    t0, t1 = (0.5, 1.5) if a.quick else (10.0, 11.0)
    sig = tj.SignalAxis(t0, t1, a.K, a.D)
    plan = tj.plan_sweep(ctrl, tj.Space(scenario=tj.Scenario(disturbance_signal=sig), hardware=hardware),
                         gains=gains, sim=tj.SimOptions(T=a.T),
                         requirements=["no-fall", f"max_abs_theta_deg<={a.tilt}"])
    r = worst_case(plan, Search(method=a.method, budget=a.budget))
    return {"robustness": r.robustness, "violated": r.violated, "simulations": r.simulations,
            "method": r.method, "statement": r.statement,
            "points": [r.point[c] for c in sig.columns()], "t0": t0, "t1": t1}


def figure(rows: list[dict], path: pathlib.Path) -> None:
    fig = Figure(figsize=(9, 4.5))
    ax = fig.add_subplot()
    for row in rows:
        v = np.asarray(row["points"])
        edges = np.linspace(row["t0"], row["t1"], len(v) + 1)
        ax.step(edges, np.append(v, v[-1]), where="post",
                label=f"{row['run']} ({row['hardware']}): robustness {row['robustness']:.3g}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("u_d [N m]")
    ax.set_title("worst disturbance found per design")
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=110)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--K", type=int, default=20)
    p.add_argument("--D", type=float, default=0.5)
    p.add_argument("--T", type=float, default=None)
    p.add_argument("--budget", type=int, default=256)
    p.add_argument("--method", default="auto")
    p.add_argument("--tilt", type=float, default=20.0)
    p.add_argument("--runs", default=None, help="labels of hardware_study.RUNS, comma-separated")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default=str(ROOT / "results" / "hardware_disturbance"))
    a = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    if a.quick:
        a.T, a.budget, a.K = a.T or 2.0, min(a.budget, 8), min(a.K, 5)
    a.T = a.T or 16.0
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    wanted = None if a.runs is None else set(a.runs.split(","))
    rows = []
    for ctrl, gains, label in RUNS:
        if wanted is not None and label not in wanted:
            continue
        for name, hw in (("ideal", None), ("envelope", ENVELOPE)):
            row = {"run": label, "hardware": name, **search_one(ctrl, gains, hw, a)}
            print(f"{label} {name}: robustness {row['robustness']:.4g}, violated {row['violated']}, "
                  f"{row['simulations']} simulations", flush=True)
            rows.append(row)
    settings = {k: getattr(a, k) for k in ("K", "D", "T", "budget", "method", "tilt", "quick")}
    (out / "worst.json").write_text(json.dumps({"settings": settings, "rows": rows}, indent=1) + "\n")
    pd.DataFrame([{k: v for k, v in r.items() if k not in ("points", "statement")} for r in rows]).to_csv(
        out / "worst.csv", index=False)
    figure(rows, out / "waveforms.png")


if __name__ == "__main__":
    main()
