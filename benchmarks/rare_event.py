"""A fall probability near 1e-4 to a relative 95 % interval width of 30 % (issue 25, speed and
accuracy): simulations, estimate, interval and wall time of each estimator against the truth.

The instance: LQR (paper gains) with a 1 N m torque limit, T = ``--T`` s, an initial tilt
``theta0 ~ Normal(0.2, s)``. The robot falls exactly when ``theta0`` exceeds a threshold
``theta*`` (no sensor noise: deterministic), found first by bisection with the simulator (grids
of 17 points, 6 rounds); ``s = (theta* - 0.2) / beta`` with ``beta = Phi^{-1}(1 - p_true)``, so
the true probability is ``p_true`` (1e-4) by construction (the lower tail, ``theta0`` below about
``-theta*``, is ``(theta* + 0.2) / s`` > 5 standard deviations further out: under 1e-12).

Runs, each with ``--target-rel-width`` 0.3:

* ``ce``: cross-entropy importance sampling, ``--repeats`` independent runs (search seeds
  0..R-1): the simulations each needed, how many intervals hold the truth;
* ``subset``: subset simulation, one pooled estimate within ``--subset-budget``;
* ``mc``: plain Monte-Carlo with CE's median budget, and the simulations plain Monte-Carlo needs
  for the width, ``(2 * 1.96 / 0.3)^2 (1 - p) / p``.

Writes ``results/bench_rare_event.json``. Run (a few minutes on 2 cores):
``nice -n 10 python benchmarks/rare_event.py [--T 1] [--repeats 20] [--p 1e-4]``.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import platform
import statistics
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=float, default=1.0)
    ap.add_argument("--p", type=float, default=1e-4, help="the true fall probability")
    ap.add_argument("--repeats", type=int, default=20, help="independent CE runs")
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--target-rel-width", type=float, default=0.3)
    ap.add_argument("--subset-budget", type=int, default=60000)
    ap.add_argument("--out", default="results/bench_rare_event.json")
    a = ap.parse_args(argv)

    import jax
    import numpy as np

    import twsbr_jax as tj
    from twsbr_jax.analysis.rare import RareSearch, fall_probability, needed_mc

    tj.configure_cpu()
    jax.config.update("jax_enable_x64", True)
    hw = tj.Hardware(torque_limit=1.0)
    sim = tj.SimOptions(T=a.T)

    def plan(theta0):
        return tj.plan_sweep("lqr", tj.Space(scenario=tj.Scenario(theta0=theta0), hardware=hw), sim=sim)

    t0 = time.perf_counter()
    lo, hi = 0.3, 1.0
    for _ in range(6):
        grid = np.linspace(lo, hi, 17)
        r = tj.sweep(tj.plan_sweep("lqr", tj.Space(scenario=tj.Scenario(theta0=tj.Grid(lo, hi, 17)), hardware=hw),
                                   sim=sim, requirements=("no-fall",)))["robustness"].to_numpy()
        i = int(np.argmax(r < 0))
        assert r[0] > 0 and i > 0 and np.all(r[i:] < 0), r  # one crossing: a threshold
        lo, hi = float(grid[i - 1]), float(grid[i])
    theta_star = 0.5 * (lo + hi)
    beta = statistics.NormalDist().inv_cdf(1 - a.p)
    mu, s = 0.2, (theta_star - 0.2) / beta
    truth = 0.5 * math.erfc(beta / math.sqrt(2))
    print(f"theta* = {theta_star:.7f} rad (bracket {hi - lo:.1e}), s = {s:.6g}, P = {truth:.4g} "
          f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    the_plan = plan(tj.Normal(mu, s))
    need = needed_mc(truth, a.target_rel_width)

    def run(method, seed, budget, width=a.target_rel_width):
        t = time.perf_counter()
        res = fall_probability(the_plan, RareSearch(method=method, budget=budget, batch=a.batch,
                                                                 target_rel_width=width, seed=seed))
        wall = time.perf_counter() - t
        rec = dict(method=res.method, seed=seed, p=res.p, ci95=list(res.ci95), simulations=res.simulations,
                   rel_width=None if math.isinf(res.rel_width) else res.rel_width, converged=res.converged,
                   covers_truth=bool(res.ci95[0] <= truth <= res.ci95[1]), wall_s=wall)
        print(f"{method} seed {seed}: p {res.p:.4g} [{res.ci95[0]:.4g}, {res.ci95[1]:.4g}], "
              f"{res.simulations} sims, {wall:.1f} s", file=sys.stderr)
        return rec

    run("ce", 10_000, 4 * a.batch)  # compiles the batch program (not counted)
    ce = [run("ce", seed, 50_000) for seed in range(a.repeats)]
    sims = [r["simulations"] for r in ce]
    med = int(statistics.median(sims))
    subset = run("subset", 0, a.subset_budget)
    mc = run("mc", 0, med, width=None)
    out = {
        "instance": {"controller": "lqr", "gains": "paper", "torque_limit_Nm": 1.0, "T_s": a.T,
                     "theta0": f"normal:{mu}:{s:.9g}", "theta_star_rad": theta_star,
                     "theta_star_bracket_rad": hi - lo, "requirement": "no-fall"},
        "truth": truth, "target_rel_width": a.target_rel_width, "batch": a.batch,
        "mc_needed_simulations": need,
        "ce": {"runs": ce, "median_simulations": med, "max_simulations": max(sims),
               "reduction_vs_mc_median": need / med, "reduction_vs_mc_worst": need / max(sims),
               "covered": sum(r["covers_truth"] for r in ce), "repeats": len(ce),
               "median_wall_s": statistics.median(r["wall_s"] for r in ce),
               "all_within_target": all(r["rel_width"] is not None and r["rel_width"] <= a.target_rel_width
                                        for r in ce)},
        "subset": dict(subset, reduction_vs_mc=need / subset["simulations"]),
        "mc_at_ce_median_budget": mc,
        "machine": {"python": platform.python_version(), "jax": jax.__version__,
                    "cpus": len(jax.devices()), "platform": platform.platform()},
    }
    path = pathlib.Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"ce: median {med} simulations ({need / med:.0f}x fewer than plain MC's {need:.3g}), "
          f"{out['ce']['covered']}/{len(ce)} intervals hold the truth; subset: "
          f"{subset['simulations']} simulations, rel width {subset['rel_width']}; -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
