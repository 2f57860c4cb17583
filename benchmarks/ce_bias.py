"""Is the cross-entropy estimator's 95 % interval a 95 % interval? (issue 33, item 2.)

The case: ``experiments/hardware_rare.py``'s plan (Table 2's LQR by default; body mass
``LogNormal(5 kg, 0.5)``, tilt bias ``Normal(0, 0.0044 rad)``, tilt noise std ``LogNormal(1 mrad,
0.5)``, the hardware envelope) on a horizon of ``--T`` s (3 s: falls near 1e-4, as at 10 s).

* **The reference**: a plain likelihood-ratio estimate with the engine's own simulator
  (:class:`twsbr_jax.analysis.estimators.sampler.NormalSampler`): the mass drawn from a shifted log-normal (its
  standard-normal coordinate ``z ~ N(shift, 1)``), every other input from its prior, each
  simulation with its own noise realisation; ``p = mean(w 1{fall})``, ``w = exp(-shift z +
  shift^2 / 2)`` (bounded over the failure region, which lies above a mass). ``--ref-sims``
  simulations, its own seed, kept apart from the estimators' (offset ``2^31``).
* **The estimators**, each over ``--seeds`` search seeds as ``fall_probability`` runs them (seed
  ``s``: ``numpy.random.default_rng(s)``, noise samples from ``s * 2^27``), one compiled
  simulator reused: ``ce`` (and, with ``--subset`` / ``--mc``, subset simulation and plain
  Monte-Carlo at CE's mean budget). Per estimator: the mean estimate against the reference (its
  bias with a 95 % interval over the seeds), the median, and the coverage of its 95 % intervals
  (the share that holds the reference, with its Wilson 95 % interval over the seeds).
* **The weights' tail** (``ce``): per seed, the Hill estimate of the tail index of the
  estimation sample's weights on violations (the largest 10 %): below 2 the weighted mean's
  variance is infinite, below 4 its sample variance (the interval's width) is unreliable.

``--sigma LO,HI`` overrides ``CE_SIGMA`` (the bounds of the proposal's standard deviations) to
measure the estimator with other bounds; ``--rare-file`` runs another copy of ``rare.py`` (the
code before issue 33: ``git show 6fefb7d:twsbr_jax/analysis/rare.py > /tmp/rare_before.py``).
The reference is computed once per case and kept in the JSON (reused by every tag). Writes ``--out``
(``results/bench_ce_coverage.json``; ``--tag`` names the run's entry, entries of other tags are
kept).

Before / after issue 33 (results/bench_ce_coverage.json)::

    git show 6fefb7d:twsbr_jax/analysis/rare.py > /tmp/rare_before.py
    nice -n 10 python benchmarks/ce_bias.py --T 3 --seeds 100 --rare-file /tmp/rare_before.py --tag before
    nice -n 10 python benchmarks/ce_bias.py --T 3 --seeds 100 --subset --mc --tag after
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import pathlib
import platform
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))


def reference(sim, j: int, d: int, shift: float, n: int, rng) -> tuple[float, float]:
    """The plain likelihood-ratio estimate ``(p, se)``: coordinate ``j`` (the mass) from ``N(shift,
    1)``, the others from the prior, ``n`` simulations in batches of ``sim.batch``."""
    ys = []
    for i in range(0, n, sim.batch):
        Z = rng.standard_normal((min(sim.batch, n - i), d))
        Z[:, j] += shift
        ys.append(np.exp(-shift * Z[:, j] + shift * shift / 2) * (sim(Z) < 0))
    y = np.concatenate(ys)
    return float(y.mean()), float(y.std(ddof=1) / math.sqrt(len(y)))


def hill(w: np.ndarray, share: float = 0.1) -> float:
    """The Hill estimate of the tail index of the positive values ``w`` (their largest ``share``)."""
    w = np.sort(w[w > 0])[::-1]
    k = max(int(share * len(w)), 5)
    if len(w) <= k:
        return math.nan
    return float(1.0 / np.mean(np.log(w[:k] / w[k])))


def summary(est, lo, hi, sims, truth: float, tails=None) -> dict:
    """The estimator's bias, spread and coverage over the seeds against ``truth``."""
    from twsbr_jax.study.maps import wilson_interval

    est, lo, hi = map(np.asarray, (est, lo, hi))
    n = len(est)
    k = int(np.sum((lo <= truth) & (truth <= hi)))
    half = 1.96 * float(est.std(ddof=1)) / math.sqrt(n)
    out = dict(seeds=n, mean=float(est.mean()), bias=float(est.mean() / truth - 1),
               bias_ci95=[float((est.mean() - half) / truth - 1), float((est.mean() + half) / truth - 1)],
               median_bias=float(np.median(est) / truth - 1), rel_std=float(est.std(ddof=1) / truth),
               coverage=k / n, coverage_ci95=list(wilson_interval(k, n)),
               low=int(np.sum(hi < truth)), high=int(np.sum(lo > truth)),
               mean_simulations=float(np.mean(sims)))
    if tails is not None:
        t = np.asarray(tails, float)
        out["tail_index_median"] = float(np.nanmedian(t))
        out["tail_index_below_4"] = float(np.nanmean(t < 4))
    return out


class Recorder:
    """A simulator that keeps the coordinates and robustness of every simulation it runs."""

    def __init__(self, sim):
        self.sim, self.Z, self.G = sim, [], []

    @property
    def simulations(self) -> int:
        return self.sim.simulations

    def __call__(self, Z):
        g = self.sim(Z)
        self.Z.append(Z)
        self.G.append(g)
        return g


def tail_index(rec: Recorder, r: dict) -> float:
    """The Hill tail index of the weights on violations of a CE run's estimation sample."""
    if r["proposal"] is None:
        return math.nan
    lv = r["levels"]
    if "stage" not in lv:  # no estimation sample
        return math.nan
    n0 = int(lv.loc[lv["stage"] != "estimate", "simulations"].max())
    Z, G = np.concatenate(rec.Z)[n0:], np.concatenate(rec.G)[n0:]
    mu, sd = np.asarray(r["proposal"]["mean"]), np.asarray(r["proposal"]["std"])
    u = (Z - mu) / sd
    w = np.exp(np.sum(-0.5 * Z * Z + 0.5 * u * u + np.log(sd), axis=1))
    return hill(w[G < 0])


def runs(sim, method: str, search, seeds: int, d: int, estimate) -> tuple[list, list]:
    """Each seed's record as ``fall_probability(method=...)`` makes it, on the shared simulator."""
    recs, tails = [], []
    for s in range(seeds):
        sim.next, sim.simulations = (s * 2**27) % 2**32, 0
        rec = Recorder(sim)
        r = estimate(rec, d, search, np.random.default_rng(s))
        r["simulations"] = sim.simulations
        recs.append(r)
        if method == "ce":
            tails.append(tail_index(rec, r))
    return recs, tails


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="lqr")
    ap.add_argument("--gains", default="paper")
    ap.add_argument("--T", type=float, default=3.0)
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--budget", type=int, default=20000)
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--target-rel-width", type=float, default=0.3, help="<= 0: none (the whole budget)")
    ap.add_argument("--ref-sims", type=int, default=200000)
    ap.add_argument("--shift", type=float, default=3.8, help="the reference's mass shift (std-normal units)")
    ap.add_argument("--sigma", default=None, help="CE_SIGMA override LO,HI (the estimator before a change)")
    ap.add_argument("--rare-file", default=None,
                    help="the estimators from this copy of twsbr_jax/analysis/rare.py (the code before a change, "
                         "e.g. git show 6fefb7d:twsbr_jax/analysis/rare.py > /tmp/rare_before.py)")
    ap.add_argument("--subset", action="store_true")
    ap.add_argument("--mc", action="store_true")
    ap.add_argument("--tag", default="after")
    ap.add_argument("--out", default=str(ROOT / "results" / "bench_ce_coverage.json"))
    a = ap.parse_args(argv)

    import hardware_rare
    import jax

    import twsbr_jax as tj
    from twsbr_jax.analysis import rare
    from twsbr_jax.analysis.estimators import ce as ce_estimator
    from twsbr_jax.analysis.estimators.sampler import NormalSampler
    from twsbr_jax.analysis.evaluator import plan_requirements
    from twsbr_jax.sim.requirements import parse_requirements

    tj.configure_cpu()
    jax.config.update("jax_enable_x64", True)
    if a.rare_file:
        spec = importlib.util.spec_from_file_location("rare_before", a.rare_file)
        rare = importlib.util.module_from_spec(spec)
        sys.modules["rare_before"] = rare
        spec.loader.exec_module(rare)
        if not hasattr(rare, "ESTIMATORS"):  # before issue 33
            rare.ESTIMATORS = {m: getattr(rare, f"_{m}") for m in ("mc", "subset", "ce")}
    ce_module = rare if a.rare_file else ce_estimator  # where CE_SIGMA lives
    if a.sigma:
        ce_module.CE_SIGMA = tuple(float(v) for v in a.sigma.split(","))
    plan = hardware_rare.plan_of(a.controller, a.gains, a.T)
    reqs = parse_requirements(("no-fall",), a.T)
    if a.rare_file:  # the module before the estimators were split out: its own space and simulator
        space = rare.space_of(plan)

        def simulator(batch, offset):
            return rare.Simulator(plan, reqs, space, batch, offset)
    else:
        plan, _ = plan_requirements(plan)
        space = rare.fall_inputs(plan)

        def simulator(batch, offset):
            return NormalSampler(plan, space, batch, offset)
    d, j = len(space.columns), space.columns.index("Mp_kg")
    sim = simulator(a.batch, 2**31)
    path = pathlib.Path(a.out)
    old = json.loads(path.read_text()) if path.exists() else {}
    key = f"reference_{a.controller}_{a.gains}_T{a.T:g}"
    t0 = time.perf_counter()
    if key in old and old[key]["simulations"] == a.ref_sims and old[key]["shift"] == a.shift:
        ref = old[key]  # computed once (its own seed), reused by every tag
    else:
        p_ref, se_ref = reference(sim, j, d, a.shift, a.ref_sims, np.random.default_rng(2**31))
        ref = dict(p=p_ref, se=se_ref, ci95=[p_ref - 1.96 * se_ref, p_ref + 1.96 * se_ref],
                   simulations=a.ref_sims, shift=a.shift, wall_s=time.perf_counter() - t0,
                   command=" ".join(["nice -n 10 python benchmarks/ce_bias.py",
                                     *(sys.argv[1:] if argv is None else argv)]))
        old[key] = ref
        path.write_text(json.dumps(old, indent=1) + "\n")
    p_ref, se_ref = ref["p"], ref["se"]
    rec: dict = dict(reference=key)
    print(f"reference {p_ref:.4g} +- {1.96 * se_ref:.2g} ({a.ref_sims} sims)", file=sys.stderr)
    width = a.target_rel_width if a.target_rel_width > 0 else None
    search = rare.RareSearch(method="ce", budget=a.budget, batch=a.batch, target_rel_width=width)
    t0 = time.perf_counter()
    recs, tails = runs(sim, "ce", search, a.seeds, d, rare.ESTIMATORS["ce"])
    res = {"ce": summary([r["p"] for r in recs], [r["ci95"][0] for r in recs], [r["ci95"][1] for r in recs],
                         [r["simulations"] for r in recs], p_ref, tails)}
    res["ce"]["wall_s"] = time.perf_counter() - t0
    res["ce"]["proposal_std_mean"] = np.mean([r["proposal"]["std"] for r in recs], axis=0).tolist()
    budget = int(round(res["ce"]["mean_simulations"] / a.batch)) * a.batch
    others = [("subset", a.subset, a.budget), ("mc", a.mc, budget)]
    for method, on, b in others:
        if not on:
            continue
        s = rare.RareSearch(method=method, budget=b, batch=a.batch,
                            target_rel_width=width if method == "ce" else None)
        sm = simulator(s.chains if method == "subset" else a.batch, 0)
        t0 = time.perf_counter()
        rr, _ = runs(sm, method, s, a.seeds, d, rare.ESTIMATORS[method])
        res[method] = summary([r["p"] for r in rr], [r["ci95"][0] for r in rr], [r["ci95"][1] for r in rr],
                              [r["simulations"] for r in rr], p_ref)
        res[method]["wall_s"] = time.perf_counter() - t0
    for m, r in res.items():
        print(f"{a.tag} {m}: mean {r['mean']:.4g} bias {r['bias']:+.1%} [{r['bias_ci95'][0]:+.1%}, "
              f"{r['bias_ci95'][1]:+.1%}] median {r['median_bias']:+.1%} coverage {r['coverage']:.3f} "
              f"[{r['coverage_ci95'][0]:.3f}, {r['coverage_ci95'][1]:.3f}] (low {r['low']}, high {r['high']}) "
              f"sims {r['mean_simulations']:.0f}", file=sys.stderr)
    rec.update(estimators=res, ce_sigma=list(ce_module.CE_SIGMA), controller=a.controller, gains=a.gains, T=a.T,
               search=dict(budget=a.budget, batch=a.batch, target_rel_width=width),
               command="nice -n 10 python benchmarks/ce_bias.py " + " ".join(sys.argv[1:] if argv is None else argv),
               machine={"python": platform.python_version(), "jax": jax.__version__,
                        "platform": platform.platform()})
    old = json.loads(path.read_text()) if path.exists() else {}
    old[a.tag] = rec
    path.write_text(json.dumps(old, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
