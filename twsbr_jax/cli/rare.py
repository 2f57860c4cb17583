"""``twsbr fall-probability``: the probability that a requirement (default no-fall) is violated
under a sweep's distributions, with a 95 % interval (``twsbr_jax.analysis.rare``)."""

from __future__ import annotations

import dataclasses
import json
import sys

from twsbr_jax.analysis.rare import RareSearch, fall_inputs, fall_probability, save
from twsbr_jax.cli import plans
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.cli.sweep import add_sweep_args
from twsbr_jax.core import validate
from twsbr_jax.study.plan import SweepPlan


def register(commands) -> None:
    p = commands.add("fall-probability",
                       help="probability that a requirement (default no-fall) is violated under "
                            "the sweep's distributions, with a 95 %% interval")
    add_sweep_args(p)
    g = p.group("estimator (docs/rare-events.md)")
    g.add("--method", default="auto",
          help="mc (plain Monte-Carlo), subset (subset simulation), ce (cross-entropy "
               "importance sampling) or auto: a Monte-Carlo pilot of --batch, then "
               "Monte-Carlo where it can reach the width in the budget, else ce with at "
               "most 5 random axes, subset with more (default auto)")
    g.add("--target-rel-width", default="0.3", metavar="W",
          help="stop once the 95 %% interval's (hi - lo) / p is below W (default 0.3; "
               "'none': spend the whole budget)")
    g.add("--budget", default="20000", help="simulations at most (default 20000)")
    g.add("--batch", default="1000",
          help="simulations per batch (mc, ce) or samples per level (subset) (default 1000)")
    g.add("--p0", default="0.1",
          help="conditional probability of a subset level, elite share of a ce level (default 0.1)")
    g.add("--max-levels", default="12", help="levels at most (subset, ce; default 12)")
    g.add("--search-seed", default="0",
          help="seed of the estimator's draws and offset of its noise samples (default 0)")
    g.add("--json", action="store_true",
          help='print {"p", "ci95": [lo, hi], "simulations", "method", ...} as JSON')
    p.add("--out", default=None, metavar="DIR",
          help="write fall_probability.json and fall_probability.png here")
    p.job(build, run_fall_probability)


@dataclasses.dataclass(frozen=True)
class RareJob:
    """A ``twsbr fall-probability``: the plan (with its requirements; no-fall where it has none), the estimator
    and what is written and printed."""

    plan: SweepPlan
    search: RareSearch
    out: str | None = None
    json: bool = False


def build(v) -> RareJob:
    """The plan, requirements and estimator from the job's values (the flags' or a study
    job's), every value checked before anything is compiled."""
    plan = plans.sweep_plan(v)
    text = v.text("target-rel-width")
    width = None if str(text).strip().lower() == "none" else text
    search = v.check(None, lambda: RareSearch(
        method=v.text("method"), budget=v.text("budget"), target_rel_width=width,
        batch=v.text("batch"), p0=v.text("p0"), seed=v.text("search-seed"),
        max_levels=v.text("max-levels")))
    v.check(None, fall_inputs, plan)
    out = v.one("out", lambda t: (validate.writable_file(t, create=False), t)[1])
    return RareJob(plan, search, out, v.flag("json"))


def run_fall_probability(job: RareJob, *, invocation=None, check_only: bool = False) -> None:
    plan, search = job.plan, job.search
    if job.out is not None:
        validate.writable_dir(job.out, create=not check_only)
    if check_only:
        return
    r = fall_probability(plan, search, progress=_progress())
    rec = save(r, plan, job.out) if job.out is not None else r.to_json()
    if job.json:
        print(json.dumps({k: rec[k] for k in ("p", "ci95", "simulations", "method", "converged",
                                               "statement", "rel_width", "cov", "wall_s")},
                         allow_nan=False))
    else:
        lo, hi = r.ci95
        if r.converged:
            print(f"P(violated) = {r.p:.4g}, 95 % interval [{lo:.4g}, {hi:.4g}] "
                  f"(relative width {r.rel_width:.3g})")
        else:
            print(f"P(violated) < {hi:.4g} at 95 % (not resolved)")
        print(r.statement)
        print(f"{r.simulations} simulations, {r.method}, {r.wall_s:.1f} s")
    if job.out is not None:
        print(f"twsbr fall-probability: wrote {', '.join(rec['files'])}", file=sys.stderr)
