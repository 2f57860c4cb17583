"""LQR options and the SMC on the nonlinear (Lagrangian) plant, with the paper's plant for contrast.

Controllers (``twsbr_jax/control/design.py``): LQR with Table 2's ``K`` (``paper``), with ``K`` designed
once on the nominal 3 kg model of the plant in use (``nominal``), and with ``K(Mp)`` designed on
each sampled plant (``scheduled``, one vmapped Riccati solve); the SMC with Table 2's gains. The
SMC's internal model is always eq. 7's coefficients at the nominal mass (``rollout.py`` builds it
with ``paper_coefficients``), so on the nonlinear plant it controls a plant it has the wrong model
of -- by a factor 23 in ``B4`` -- which is part of what is measured here, not a choice of this
script. Default LQR weights: ``design.bryson_weights()``.

Outputs in ``results/nonlinear/`` (every CSV has the Metrics columns of the paper-case table):

* ``paper_cases_nonlinear.csv``: the paper's five cases (docs/model.md §7) on the nonlinear plant;
* ``paper_cases_paper.csv``: the same on the paper's plant (eqs. 4-7), for contrast;
* ``robustness.csv``: a grid of body masses on both plants, each sample with its linearised
  stability (``linear.linear_stability``: continuous ``max_real``, digital ``spectral_radius``);
* ``robustness_summary.csv``: per plant and controller, how many masses fell and where;
* ``robustness.png``: RMS tracking error against ``Mp``, falls marked;
* ``gains_nominal_{paper,nonlinear}.json``: the nominal designs as ``--gains`` files.

Every rollout: T = 150 s, dt = 1 ms, float64, the figure-eight of docs/model.md §3. The sample axis
is split over the CPU cores (``simulate_sharded``). About 65 s on 2 CPU cores (1,600 rollouts of
150,000 steps for the mass grid, 40 for the cases, compilation included).

Run: ``python experiments/nonlinear_comparison.py [--out results/nonlinear] [--n-mass 200]
[--mass-max 200] [--T 150]``.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

import twsbr_jax as tj
from twsbr_jax.control.design import bryson_weights, nominal_gains, option_gains
from twsbr_jax.control.gainsets import save_gains
from twsbr_jax.control.linear import linear_stability
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import broadcast_tree, cast_tree
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.rollout import Scenario, make_config
from twsbr_jax.sim.sharding import simulate_sharded
from twsbr_jax.study.cases import PAPER_CASES, run_cases

ROOT = pathlib.Path(__file__).resolve().parents[1]
DTYPE = jnp.float64
DT = 1e-3  # [s]
PLANTS = ("nonlinear", "paper")
# (controller, gains) pairs; for the LQR the gains name is a design.LQR_OPTIONS entry
RUNS = (("lqr", "paper"), ("lqr", "nominal"), ("lqr", "scheduled"), ("smc", "paper"))
STABILITY_NAMES = ("max_real", "stable_linear", "spectral_radius", "stable_digital")


def _gains(ctrl: str, gname: str, plant: str, params):
    """Gains with the sample axis of ``params``."""
    n = params.Mp.shape[0]
    if ctrl == "lqr":
        return option_gains(gname, plant, params)
    return broadcast_tree(tj.get_controller(ctrl).default_gains(), n, DTYPE)


def _run(ctrl: str, gname: str, plant: str, params, scenario, T: float):
    config = make_config(T, DT, plant=plant)
    g = _gains(ctrl, gname, plant, params)
    model = cast_tree(PlantParams(), DTYPE)  # the SMC's internal model: nominal, eq. 7
    m, _ = simulate_sharded(tj.get_controller(ctrl), config, g, params, model, scenario)
    return jax.device_get(m), g


def _stability(ctrl: str, plant: str, gains, params):
    c = tj.get_controller(ctrl)

    def one(g, p):
        return linear_stability(c, g, p, PlantParams(), DT, plant)

    return jax.device_get(jax.jit(jax.vmap(one))(gains, cast_tree(params, DTYPE)))


def _mass_batch(mps):
    n = len(mps)
    return broadcast_tree(PlantParams(), n, DTYPE)._replace(Mp=jnp.asarray(mps, DTYPE))


def paper_cases(plant: str, T: float) -> pd.DataFrame:
    """The five cases for every run of ``RUNS`` on ``plant``; the columns of ``cases.run_cases``."""
    return run_cases(RUNS, PAPER_CASES, sim=tj.SimOptions(T=T, dt=DT, dtype=DTYPE, plant=plant), record_every=0)[0]


def robustness(mps, T: float) -> pd.DataFrame:
    """Every run of ``RUNS`` on every mass of ``mps`` on both plants, with linear stability."""
    params = _mass_batch(mps)
    scen = broadcast_tree(Scenario(), len(mps), DTYPE)
    frames = []
    for plant in PLANTS:
        for ctrl, gname in RUNS:
            m, g = _run(ctrl, gname, plant, params, scen, T)
            st = _stability(ctrl, plant, g, params)
            cols = {"plant": plant, "controller": ctrl, "gains": gname, "Mp_kg": np.asarray(mps)}
            cols.update({k: np.asarray(getattr(st, k)) for k in STABILITY_NAMES})
            cols.update({k: np.asarray(getattr(m, k)) for k in METRIC_NAMES})
            frames.append(pd.DataFrame(cols))
    df = pd.concat(frames, ignore_index=True)
    df["fell"] = df["fell"].astype(bool)
    return df


def _ranges(mps, flags) -> str:
    """``flags`` (bool per mass) as ranges of masses, e.g. ``1-7, 12`` (empty: none)."""
    out, start, prev = [], None, None
    for mp, f in zip(mps, flags):
        if f and start is None:
            start = mp
        if not f and start is not None:
            out.append(f"{start:g}" if start == prev else f"{start:g}-{prev:g}")
            start = None
        prev = mp
    if start is not None:
        out.append(f"{start:g}" if start == prev else f"{start:g}-{prev:g}")
    return ", ".join(out)


def summarise(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for (plant, ctrl, gname), g in df.groupby(["plant", "controller", "gains"], sort=False):
        g = g.sort_values("Mp_kg")
        mps = g["Mp_kg"].to_numpy()
        fell = g["fell"].to_numpy()
        unstable = ~(g["stable_linear"].to_numpy() & g["stable_digital"].to_numpy())
        alive = g[~g["fell"]]
        rows.append({
            "plant": plant, "controller": ctrl, "gains": gname, "n_mass": len(g),
            "n_fell": int(fell.sum()), "fell_at_Mp_kg": _ranges(mps, fell),
            "linearly_unstable_at_Mp_kg": _ranges(mps, unstable),
            "median_rms_survivors_m": float(alive["rms_tracking_error_m"].median())
            if len(alive) else float("nan"),
            "max_rms_survivors_m": float(alive["rms_tracking_error_m"].max())
            if len(alive) else float("nan"),
        })
    return pd.DataFrame(rows)


_STYLE = {("lqr", "paper"): ("tab:gray", ":", "LQR, Table 2 K"),
          ("lqr", "nominal"): ("tab:orange", "--", "LQR, K designed at 3 kg"),
          ("lqr", "scheduled"): ("tab:blue", "-", "LQR, K(Mp) scheduled"),
          ("smc", "paper"): ("tab:red", "-.", "SMC, Table 2 (eq. 7 model)")}


def plot(df: pd.DataFrame, path, T: float):
    """Two columns (plants); top: a strip with a cross per mass that fell, one row per controller;
    bottom: RMS tracking error of the survivors against ``Mp`` (log-log)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 6.5))
    axes = fig.subplots(2, 2, sharex=True, gridspec_kw={"height_ratios": [1, 3.5]})
    keys = list(_STYLE)
    for col, plant in enumerate(PLANTS):
        strip, ax = axes[0, col], axes[1, col]
        d = df[df["plant"] == plant]
        for i, key in enumerate(keys):
            color, ls, label = _STYLE[key]
            g = d[(d["controller"] == key[0]) & (d["gains"] == key[1])].sort_values("Mp_kg")
            mp = g["Mp_kg"].to_numpy()
            fell = g["fell"].to_numpy()
            rms = np.where(fell, np.nan, g["rms_tracking_error_m"].to_numpy())
            ax.plot(mp, rms, color=color, ls=ls, lw=1.6, label=f"{label}: {int(fell.sum())} fell")
            strip.plot(mp[fell], np.full(fell.sum(), i), "x", color=color, ms=3.5)
        strip.set_yticks(range(len(keys)), [_STYLE[k][2].split(",")[0] + " " + k[1] for k in keys],
                         fontsize=7)
        strip.set_ylim(len(keys) - 0.5, -0.5)
        strip.set_title(f"{plant} plant" + (" (Lagrangian)" if plant == "nonlinear" else
                                            " (eqs. 4-7)") + "   x: fell", fontsize=10)
        strip.grid(True, axis="x", which="both", alpha=0.3)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("body mass Mp [kg] (nominal 3 kg)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    axes[1, 0].set_ylabel("RMS tracking error [m], runs that did not fall")
    fig.suptitle(f"Figure-eight tracking over body mass: T = {T:g} s, dt = 1 ms, "
                 f"{df['Mp_kg'].nunique()} masses")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "results" / "nonlinear"))
    ap.add_argument("--n-mass", type=int, default=200, help="masses on the grid (default 200)")
    ap.add_argument("--mass-max", type=float, default=200.0, help="largest mass [kg] (default 200)")
    ap.add_argument("--T", type=float, default=150.0, help="horizon [s] (default 150)")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pd.set_option("display.width", 200)
    pd.set_option("display.max_columns", 20)
    t_all = time.perf_counter()
    print(f"devices: {len(jax.devices())} x {jax.devices()[0].platform}")

    Q, R = bryson_weights()
    print("weights (Bryson): Q = diag", np.diag(np.asarray(Q)).tolist(), " R = diag",
          np.diag(np.asarray(R)).tolist())
    for plant in PLANTS:
        g = nominal_gains(plant)
        K = np.array2string(np.asarray(g.K), precision=4, suppress_small=True)
        print(f"nominal K on the {plant} plant (Mp = 3 kg):\n{K}")
        save_gains(out / f"gains_nominal_{plant}.json", "lqr", f"nominal-{plant}", g,
                   note=f"LQR designed on the {plant} plant linearised at Table 1 (Mp = 3 kg), "
                        "weights design.bryson_weights(); experiments/nonlinear_comparison.py",
                   plant=plant)

    cols = ["case", "controller", "gains", "Mp_kg", "disturbance_Nm", "fell", "fell_at_s",
            "rms_tracking_error_m", "max_abs_theta_deg", "peak_torque_Nm"]
    for plant in PLANTS:
        t0 = time.perf_counter()
        df = paper_cases(plant, args.T)
        path = out / f"paper_cases_{plant}.csv"
        df.to_csv(path, index=False, float_format="%.10g")
        print(f"\nfive cases on the {plant} plant ({time.perf_counter() - t0:.1f} s) -> {path}")
        print(df[cols].to_string(index=False))

    t0 = time.perf_counter()
    mps = np.linspace(1.0, args.mass_max, args.n_mass)
    df = robustness(mps, args.T)
    dt_rob = time.perf_counter() - t0
    df.to_csv(out / "robustness.csv", index=False, float_format="%.10g")
    summary = summarise(df)
    summary.to_csv(out / "robustness_summary.csv", index=False, float_format="%.6g")
    plot(df, out / "robustness.png", args.T)
    print(f"\nrobustness: {len(mps)} masses {mps[0]:g}..{mps[-1]:g} kg x {len(RUNS)} runs x "
          f"{len(PLANTS)} plants, T = {args.T:g} s ({dt_rob:.1f} s) -> {out}/robustness.*")
    print(summary.to_string(index=False))
    print(f"\ntotal {time.perf_counter() - t_all:.1f} s")


if __name__ == "__main__":
    tj.configure_cpu()  # a JAX host device per core and the XLA:CPU options, as the CLI does
    jax.config.update("jax_enable_x64", True)
    main()
