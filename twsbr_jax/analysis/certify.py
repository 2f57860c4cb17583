"""Certificates: ``P(violation) <= epsilon`` at confidence ``C``, stated by exact binomial bounds
on plain Monte-Carlo simulations of a :class:`~twsbr_jax.SweepPlan`'s distributions
(docs/certify.md; the statistics in :mod:`twsbr_jax.analysis.bounds`).

**The runs** are samples of one sweep: the plan with its ``samples`` set to the budget, its
requirements (``no-fall`` where it has none; no-fall is always part of the conjunction) and its
seed replaced by the certificate's (below). Batch ``j`` is rows ``n_{j-1}:n_j`` of that sweep's
sample table, simulated by the sweep's own batched slot program (early exit of fallen samples,
``twsbr_jax.study.batch.run_chunk``, chunks of ``batch``); a violation is a robustness below 0 or
not finite. Every random axis is drawn as the sweep draws it, and each sample has its own noise
realisation. A grid or a set of several values is refused (certify one grid point at a time), as
is a plan with nothing random.

**Its seeds.** The certificate's sample stream is the sweep of seed
``certificate_seed(s) = s + CERTIFY_TAG * 2**32`` for the plan's seed ``s`` (``0 <= s < 2**32``).
JAX's key of a seed is its two 32-bit words, so every key the certificate draws from starts with
the word ``CERTIFY_TAG``, where a sweep, a tuning (``PRNGKey(seed)``), a worst-case search or a
fall-probability estimate of any seed below ``2**32`` has 0: no drawn value or noise realisation
of the certificate is one of theirs. A certificate on the scenarios a design was tuned on would
certify nothing.

**Its records** (``--out``): ``certificate.json`` (the verdict, the bounds at every look, the
certificate's plan), ``certificate.png`` (the running bounds), and ``violations.csv``: the
violating samples' rows as a sweep file with the certificate plan's provenance
(``violations.csv.meta.json``), so ``twsbr replay violations.csv --sample I`` reruns sample ``I``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time
from typing import NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.analysis.bounds import METHODS, Rule, budget_need, make_rule, zero_failure_need
from twsbr_jax.core import validate
from twsbr_jax.io import provenance
from twsbr_jax.io.files import atomic_write
from twsbr_jax.sim.requirements import parse_requirements
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study import uncertainty
from twsbr_jax.study.batch import run_chunk
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.study.sweep import Prepared, parse_plan, prepare
from twsbr_jax.viz.certificate import bounds_figure

#: the high word of the certificate's seeds (module docstring): "CE47"
CERTIFY_TAG = 0xCE47
#: the default batch: simulations per look, and the compiled chunk
BATCH = 8192


def certificate_seed(seed: int) -> int:
    """The seed of a certificate's sample stream for a plan of seed ``seed``: ``seed +
    CERTIFY_TAG * 2**32`` (module docstring)."""
    seed = validate.integer("seed", seed, minimum=0)
    if seed >= 2**32:
        raise ValueError(f"a certificate needs a plan seed below 2**32, got {seed}")
    return seed + CERTIFY_TAG * 2**32


def certificate_plan(plan: SweepPlan, budget: int) -> SweepPlan:
    """The sweep whose first samples a certificate runs: ``plan`` with ``budget`` samples, the
    certificate's seed and its requirements (``no-fall`` where none). Grids and plans with
    nothing random are refused."""
    if not isinstance(plan, SweepPlan):
        raise ValueError(f"certify takes a SweepPlan (twsbr_jax.plan_sweep), got {type(plan).__name__}")
    p = parse_plan(plan)
    for col, ax in p.columns.items():
        if not (ax.random or ax.fixed):
            raise ValueError(f"{col}: {ax.text()!r} is a grid or a set of values; a certificate is "
                             "over random axes only: certify one grid point at a time (give it one value)")
    if not any(ax.random for ax in p.columns.values()) and not uncertainty.needs_noise_replicates(p.axes):
        raise ValueError("no random axis: give at least one axis a distribution (e.g. --mp "
                         "normal:3:0.3); a certificate is a probability over the plan's distributions")
    reqs = tuple(plan.requirements) or ("no-fall",)
    parse_requirements(reqs, plan.sim.T)
    return dataclasses.replace(plan, samples=budget, seed=certificate_seed(plan.seed), requirements=reqs)


def check(plan: SweepPlan, epsilon, confidence, budget, method: str = "cp", batch=BATCH,
          indifference=4.0) -> tuple[Rule, SweepPlan]:
    """The certificate's rule and plan, every value checked (nothing compiled): epsilon and
    confidence in (0, 1), a budget no smaller than the zero-failure need (said with it)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    eps = validate.finite("epsilon", epsilon)
    conf = validate.finite("confidence", confidence)
    delta = validate.finite("indifference", indifference)
    batch = validate.count("batch", batch)
    budget = validate.count("budget", budget)
    if budget >= 2**32:
        raise ValueError(f"budget must be below 2**32 (the sample indices), got {budget}")
    rule = make_rule(method, eps, conf, budget, batch, delta)
    cplan = certificate_plan(plan, budget)
    if rule.need is None:
        need = budget_need(rule, batch)
        how = ("a Clopper-Pearson look within one batch" if method == "cp" and need <= batch else
               f"the last of its looks of {batch} (beta / 2 at the last)" if method == "cp" else
               f"Wald's SPRT with delta {delta:g}")
        raise ValueError(f"the budget {budget} is below the {need} simulations a zero-failure pass "
                         f"needs (epsilon {eps:g}, confidence {conf:g}, {how})")
    return rule, cplan


def simulate(prep: Prepared, start: int, stop: int, *, chunk: int, devices) -> pd.DataFrame:
    """Rows ``start:stop`` of the certificate's sweep, simulated as the sweep simulates them (the
    slot program, early exit; every metric and the requirements' robustness). The one place a
    certificate runs simulations."""
    return run_chunk(prep.job, prep.rows(start, stop), chunk=chunk, devices=devices, with_linear=False)


def violated(rows: pd.DataFrame) -> np.ndarray:
    """A row's violation: its robustness below 0, or not finite."""
    g = rows["robustness"].to_numpy(np.float64)
    return ~(np.isfinite(g) & (g >= 0))


class Certificate(NamedTuple):
    """The result of :func:`certify`."""

    verdict: str  # "pass", "fail" or "inconclusive"
    epsilon: float
    confidence: float
    simulations: int
    violations: int
    upper: float  # the exact upper bound at the stop (1 - beta, valid over every look)
    lower: float
    method: str
    statement: str
    need: int  # the simulations a zero-failure pass needs on this schedule
    seed: int  # the certificate's seed (certificate_seed of the plan's)
    wall_s: float
    looks: pd.DataFrame  # one row per look: simulations, violations, lower, upper, alpha
    violating: pd.DataFrame  # the violating samples' rows (sweep rows of ``plan``)
    plan: SweepPlan  # the certificate's sweep
    indifference: float | None = None

    def to_json(self) -> dict:
        return {"verdict": self.verdict, "epsilon": self.epsilon, "confidence": self.confidence,
                "simulations": self.simulations, "violations": self.violations, "upper": self.upper,
                "lower": self.lower, "method": self.method, "statement": self.statement,
                "need": self.need, "seed": self.seed, "indifference": self.indifference,
                "wall_s": self.wall_s, "looks": self.looks.to_dict(orient="records"),
                "requirements": list(self.plan.requirements), "controller": self.plan.controller.name,
                "plan": self.plan.to_dict()}


def statement(rule: Rule, verdict: str, n: int, k: int, lower: float, upper: float) -> str:
    """One sentence: what the verdict states, on what evidence."""
    eps, conf = rule.epsilon, 1.0 - rule.beta
    seen = f"{k} violation(s) in {n} simulations"
    how = (f"Clopper-Pearson, beta spent over {len(rule.looks)} look(s)" if rule.method == "cp" else
           f"Wald's SPRT of p >= {eps:g} against p <= {eps / float(rule.indifference or 4.0):g}")
    bounds = f"exact bounds [{lower:.4g}, {upper:.4g}], each one-sided at {conf:g} over every look"
    if verdict == "pass":
        return f"pass: P(violation) <= {eps:g} at confidence {conf:g}; {seen}; {bounds} ({how})"
    if verdict == "fail":
        floor = eps if rule.method == "cp" else eps / float(rule.indifference or 4.0)
        return f"fail: P(violation) > {floor:g} at confidence {conf:g}; {seen}; {bounds} ({how})"
    return f"inconclusive at the budget: {seen}; {bounds} ({how})"


def certify(plan: SweepPlan, epsilon: float, confidence: float, budget: int, method: str = "cp", *,
            batch: int = BATCH, indifference: float = 4.0, devices: int | None = None,
            progress: bool = False) -> Certificate:
    """Whether ``plan``'s requirements (``no-fall`` by default) are violated with probability at
    most ``epsilon`` under its distributions, at ``confidence``: batches of ``batch`` plain
    Monte-Carlo simulations, at most ``budget``, until the rule (``cp``: sequential
    Clopper-Pearson; ``sprt``: Wald's SPRT with indifference ratio ``indifference``) states pass or
    fail (module docstring, :mod:`twsbr_jax.analysis.bounds`). Checked before anything compiles."""
    from tqdm.auto import tqdm

    if not validate.x64_enabled():
        raise ValueError("certificates need JAX's 64-bit mode: "
                         "jax.config.update('jax_enable_x64', True) before computing anything")
    rule, cplan = check(plan, epsilon, confidence, budget, method, batch, indifference)
    prep = prepare(cplan)
    prep.layout.check_all(cplan.samples)  # every drawn value in range before anything runs
    devs = local_devices(devices)
    t0 = time.perf_counter()
    bar = tqdm(total=rule.looks[-1], unit="sim", desc="certify", disable=not progress)
    k, prev, verdict, rows, bad = 0, 0, "inconclusive", [], []
    for j, n in enumerate(rule.looks):
        df = simulate(prep, prev, n, chunk=int(batch), devices=devs)
        v = violated(df)
        k, prev = k + int(v.sum()), n
        bad.append(df[v])
        lo, up = rule.bounds(j, k)
        rows.append(dict(look=j, simulations=n, violations=k, lower=lo, upper=up, alpha=rule.alphas[j],
                         k_pass=rule.k_pass[j], k_fail=rule.k_fail[j]))
        bar.update(len(df))
        got = rule.verdict(j, k)
        if got is not None:
            verdict = got
            break
    bar.close()
    last = rows[-1]
    return Certificate(verdict, rule.epsilon, 1.0 - rule.beta, prev, k, last["upper"], last["lower"],
                       method, statement(rule, verdict, prev, k, last["lower"], last["upper"]),
                       int(rule.need or 0), cplan.seed, time.perf_counter() - t0, pd.DataFrame(rows),
                       pd.concat(bad, ignore_index=True), cplan, rule.indifference)


class DryRun(NamedTuple):
    """What a certificate would cost: the simulations a zero-failure pass needs on its schedule,
    the batches to it, and the wall time from one calibrated batch."""

    need: int
    one_look: int  # the classical need of a single look, ceil(ln(beta) / ln(1 - epsilon))
    batches: int
    budget: int
    batch: int
    compile_s: float  # the first batch's time less a second's (compilation)
    batch_s: float  # one batch, compiled
    wall_s: float  # compile_s + batches * batch_s

    def to_json(self) -> dict:
        return self._asdict()


def dry_run(plan: SweepPlan, epsilon: float, confidence: float, budget: int, method: str = "cp", *,
            batch: int = BATCH, indifference: float = 4.0, devices: int | None = None,
            calibrate: bool = True) -> DryRun:
    """The zero-failure need of :func:`certify`'s schedule and (``calibrate``) its wall time: the
    first batch run twice, timed (its rows are the certificate's first; nothing is recorded)."""
    rule, cplan = check(plan, epsilon, confidence, budget, method, batch, indifference)
    need = int(rule.need or 0)
    batches = rule.looks.index(need) + 1
    one = zero_failure_need(rule.epsilon, rule.beta)
    if not calibrate:
        return DryRun(need, one, batches, budget, int(batch), math.nan, math.nan, math.nan)
    if not validate.x64_enabled():
        raise ValueError("certificates need JAX's 64-bit mode: "
                         "jax.config.update('jax_enable_x64', True) before computing anything")
    prep, devs = prepare(cplan), local_devices(devices)
    stop = rule.looks[0]
    times = []
    for _ in range(2):
        t = time.perf_counter()
        simulate(prep, 0, stop, chunk=int(batch), devices=devs)
        times.append(time.perf_counter() - t)
    compile_s = max(times[0] - times[1], 0.0)
    return DryRun(need, one, batches, budget, int(batch), compile_s, times[1], compile_s + batches * times[1])


def save(cert: Certificate, out, invocation: dict | None = None) -> dict:
    """Write ``certificate.json``, ``certificate.png`` and ``violations.csv`` (with its sweep
    provenance: replayable) into directory ``out``; returns the JSON record."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "certificate.json", out / "certificate.png", out / "violations.csv"]
    prep = prepare(cert.plan)
    settings = dict(prep.fingerprint, plan=cert.plan.to_dict(), samples_total=cert.plan.samples,
                    certificate=dict(verdict=cert.verdict, epsilon=cert.epsilon,
                                     confidence=cert.confidence, method=cert.method,
                                     simulations=cert.simulations),
                    note="the violating samples of a certificate's sweep (twsbr certify)")
    rec_csv = provenance.collect("sweep", settings, invocation=invocation)
    provenance.write_csv(cert.violating, files[2], rec_csv, "%.17g")
    fig = bounds_figure(cert.looks["simulations"].to_numpy(), cert.looks["lower"].to_numpy(),
                        cert.looks["upper"].to_numpy(), cert.epsilon,
                        f"{cert.plan.controller.name}: {cert.statement.split(';')[0]}")
    fig.savefig(files[1], dpi=120)
    rec = cert.to_json()
    rec["files"] = [str(f) for f in files]
    rec["replay"] = f"twsbr replay {files[2]} --sample I (I one of the file's samples)"
    rec["invocation"] = invocation
    atomic_write(files[0], (json.dumps(rec, indent=1, allow_nan=False, default=str) + "\n").encode())
    return rec
