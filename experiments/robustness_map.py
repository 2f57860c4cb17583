"""Robustness of the three controllers over body mass and disturbance (issue 3).

For LQR (Table 2), SMC (Table 2) and PID (the ``search`` set; Table 2's PID falls everywhere):

* metric vs mass: a grid of 1,000 masses over [0.5, 100] kg, no disturbance;
* a mass x disturbance map: 64 x 64 grid, Mp in [0.5, 100] kg, pulse in [0, 800] N m (1 s from
  10 s). The range is wide on purpose: on this linear plant a linear controller cannot be
  destabilised by a pulse, only pushed past the 90 degree fall threshold, which takes hundreds
  of N m (the paper's 0.5 N m moves the body by under 1 degree);
* Monte-Carlo: 1,000 samples, Mp ~ loguniform(0.5, 100) kg, pulse ~ uniform(0, 5) N m, seed 0,
  summarised as fall probability, mean, p50, p95, CVaR95 of the tracking error and peak tilt.

Writes ``results/robustness/`` (CSV per sweep, PNGs, ``mc_summary.csv``). The sweeps are
resumable: an interrupted run picks up where it stopped.

Run: ``python experiments/robustness_map.py [--out results] [--T 150]``. The same sweeps as a
study file: ``twsbr run experiments/robustness_map.toml`` (the same CSV bytes), then
``python experiments/robustness_map.py --figures-only`` for the figures and ``mc_summary.csv``,
drawn from those CSVs.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import jax
import pandas as pd
from matplotlib.figure import Figure

import twsbr_jax as tj
from twsbr_jax.study.axes import Grid, LogUniform, Uniform
from twsbr_jax.study.maps import draw_map, mc_summary

RUNS = (("lqr", "paper"), ("smc", "paper"), ("pid", "search"))
COLORS = {"lqr": "tab:blue", "smc": "tab:red", "pid": "tab:green"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--T", type=float, default=150.0)
    ap.add_argument("--mass-points", type=int, default=1000)
    ap.add_argument("--map-points", type=int, default=64)
    ap.add_argument("--mc-samples", type=int, default=1000)
    ap.add_argument("--figures-only", action="store_true",
                    help="read the sweeps' CSVs (twsbr run experiments/robustness_map.toml) "
                         "instead of running them")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out) / "robustness"
    out.mkdir(parents=True, exist_ok=True)
    sim, execution = tj.SimOptions(T=args.T), tj.Execution(chunk=1024)

    def sweep(ctrl, gains, out, mp, disturbance=0.0, samples=1):
        if args.figures_only:
            return pd.read_csv(out)
        space = tj.Space(plant=tj.PlantParams(Mp=mp), scenario=tj.Scenario(disturbance=disturbance))
        plan = tj.plan_sweep(ctrl, space, gains=gains, samples=samples, seed=0, sim=sim)
        # fresh: this script regenerates results/, whatever the files held before
        return tj.sweep(plan, out=out, execution=execution, progress=True, fresh=True)

    mass, maps, mcs = {}, {}, []
    for ctrl, gains in RUNS:
        mass[ctrl] = sweep(ctrl, gains, out / f"mass_{ctrl}.csv", Grid(0.5, 100.0, args.mass_points))
        n = args.map_points
        maps[ctrl] = sweep(ctrl, gains, out / f"map_{ctrl}.csv", Grid(0.5, 100.0, n), Grid(0.0, 800.0, n))
        draw_map(maps[ctrl], "rms_tracking_error_m",
                 title=f"{ctrl} ({gains}): RMS tracking error, T = {args.T:g} s"
                 ).savefig(out / f"map_{ctrl}.png", dpi=110)
        mcs.append(sweep(ctrl, gains, out / f"mc_{ctrl}.csv", LogUniform(0.5, 100.0), Uniform(0.0, 5.0),
                         samples=args.mc_samples))

    summary = mc_summary(pd.concat(mcs, ignore_index=True))
    summary.to_csv(out / "mc_summary.csv", index=False, float_format="%.6g")
    print(summary.to_string(index=False))

    fig = Figure(figsize=(12, 4.5))
    ax = fig.subplots(1, 2)
    for ctrl, gains in RUNS:
        d = mass[ctrl]
        ok = ~d.fell
        for a, col in zip(ax, ("rms_tracking_error_m", "max_abs_theta_deg")):
            a.plot(d.Mp_kg[ok], d[col][ok], ".", ms=2, color=COLORS[ctrl], label=f"{ctrl} ({gains})")
            if (~ok).any():
                a.plot(d.Mp_kg[~ok], [a.get_ylim()[0]] * int((~ok).sum()), "|", color=COLORS[ctrl],
                       ms=8)
        first = d.Mp_kg[d.fell]
        print(f"{ctrl}: falls at {len(first)} of {len(d)} masses"
              + (f", first at {first.min():.2f} kg" if len(first) else ""), file=sys.stderr)
    for a, lab in zip(ax, ("RMS tracking error [m]", "max |theta| [deg]")):
        a.set(xscale="log", yscale="log", xlabel="body mass Mp [kg]", ylabel=lab)
        a.grid(alpha=0.3, which="both")
    ax[0].legend(fontsize=8, markerscale=4)
    fig.suptitle(f"Survivors vs body mass (ticks at the bottom: fell), T = {args.T:g} s, no disturbance")
    fig.tight_layout()
    fig.savefig(out / "mass_sweep.png", dpi=110)
    print(f"wrote {out}/", file=sys.stderr)


if __name__ == "__main__":
    tj.configure_cpu()  # a JAX host device per core and the XLA:CPU options, as the CLI does
    jax.config.update("jax_enable_x64", True)
    main()
