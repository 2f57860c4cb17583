"""``twsbr certify``: whether a requirement (default no-fall) is violated with probability at
most epsilon under a sweep's distributions, at a stated confidence, by exact binomial bounds on
plain Monte-Carlo runs (``twsbr_jax.analysis.certify``, docs/certify.md)."""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any

from twsbr_jax.analysis.bounds import budget_need, make_rule
from twsbr_jax.analysis.certify import BATCH, certify, check, dry_run, save
from twsbr_jax.cli import plans
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.cli.sweep import add_sweep_args
from twsbr_jax.core import validate
from twsbr_jax.study.plan import SweepPlan

#: the keys ``--json`` prints
JSON_KEYS = ("verdict", "epsilon", "confidence", "simulations", "violations", "upper", "lower",
             "method", "statement", "need", "seed", "wall_s")


def register(commands) -> None:
    p = commands.add("certify",
                     help="certify P(violation) <= epsilon at a confidence (pass, fail or "
                          "inconclusive) by exact binomial bounds on Monte-Carlo runs of the "
                          "sweep's distributions")
    add_sweep_args(p)
    g = p.group("certificate (docs/certify.md)")
    g.add("--epsilon", required=True, metavar="E",
          help="the violation probability to certify, in (0, 1)")
    g.add("--confidence", default="0.999", metavar="C",
          help="the confidence of the verdict, in (0, 1) (default 0.999)")
    g.add("--budget", default=None, metavar="N",
          help="simulations at most (default: the zero-failure need of the schedule)")
    g.add("--method", default="cp",
          help="cp (sequential Clopper-Pearson, beta spent over the looks) or sprt (Wald's "
               "SPRT of p >= E against p <= E / --indifference) (default cp)")
    g.add("--indifference", default="4", metavar="DELTA",
          help="sprt: the indifference region is (E / DELTA, E) (default 4)")
    g.add("--batch", default=str(BATCH),
          help=f"simulations per look, the compiled chunk (default {BATCH})")
    g.add("--dry-run", action="store_true",
          help="print the simulations a zero-failure pass needs and the wall time "
               "(one batch calibrated), run nothing else")
    g.add("--json", action="store_true",
          help='print {"verdict", "epsilon", "confidence", "simulations", "violations", '
               '"upper", "lower", "method", ...} as JSON')
    p.add("--out", default=None, metavar="DIR",
          help="write certificate.json, certificate.png (the running bounds) and "
               "violations.csv (replayable: twsbr replay) here")
    p.job(build, run_certify)


@dataclasses.dataclass(frozen=True)
class CertifyJob:
    """A ``twsbr certify``: the plan (with its requirements; no-fall where it has none), the
    certificate's settings and what is written and printed."""

    plan: SweepPlan
    epsilon: float
    confidence: float
    budget: int
    method: str = "cp"
    batch: int = BATCH
    indifference: float = 4.0
    dry_run: bool = False
    out: str | None = None
    json: bool = False


def _budget(v) -> int:
    """The budget given, else the zero-failure need of the schedule at ``--batch``."""
    if v.text("budget") is not None:
        return v.one("budget", lambda t: validate.count("budget", t))
    batch = validate.count("batch", v.text("batch"))
    eps = validate.finite("epsilon", v.text("epsilon"))
    conf = validate.finite("confidence", v.text("confidence"))
    delta = validate.finite("indifference", v.text("indifference"))
    return budget_need(make_rule(v.text("method"), eps, conf, 1, batch, delta), batch)


def build(v) -> CertifyJob:
    """The plan and the certificate's values from the job's values (the flags' or a study
    job's), every one checked before anything is compiled."""
    plan = plans.sweep_plan(v)
    budget = v.check(None, _budget, v)
    eps, conf, method = v.text("epsilon"), v.text("confidence"), v.text("method")
    batch, delta = v.text("batch"), v.text("indifference")
    v.check(None, check, plan, eps, conf, budget, method, batch, delta)
    out = v.one("out", lambda t: (validate.writable_file(t, create=False), t)[1])
    return CertifyJob(plan, float(eps), float(conf), budget, method, int(batch), float(delta),
                      v.flag("dry-run"), out, v.flag("json"))


def run_certify(job: CertifyJob, *, invocation=None, check_only: bool = False) -> None:
    plan, eps, conf, budget = job.plan, job.epsilon, job.confidence, job.budget
    kw: dict[str, Any] = dict(method=job.method, batch=job.batch, indifference=job.indifference)
    if job.out is not None and not job.dry_run:
        validate.writable_dir(job.out, create=not check_only)
    if check_only:
        return
    if job.dry_run:
        d = dry_run(plan, eps, conf, budget, **kw)
        if job.json:
            print(json.dumps(d.to_json(), allow_nan=False))
        else:
            print(f"a zero-failure pass needs {d.need} simulations ({d.batches} batch(es) of "
                  f"{d.batch}; budget {d.budget}; a single look: {d.one_look}); about {d.wall_s:.1f} s "
                  f"({d.compile_s:.1f} s compiling, {d.batch_s:.2f} s a batch, calibrated here)")
        return
    c = certify(plan, eps, conf, budget, progress=_progress(), **kw)
    rec = save(c, job.out, invocation) if job.out is not None else c.to_json()
    if job.json:
        print(json.dumps({k: rec[k] for k in JSON_KEYS}, allow_nan=False))
    else:
        print(c.statement)
        print(f"{c.simulations} simulations, {c.violations} violation(s), {c.method}, "
              f"{c.wall_s:.1f} s (seed {c.seed}: the certificate's own stream)")
    if job.out is not None:
        print(f"twsbr certify: wrote {', '.join(rec['files'])}", file=sys.stderr)
