"""``twsbr worst-case`` and ``twsbr margin``: the worst case of requirements over a sweep's box,
and the largest scale of the box that still meets them (``twsbr_jax.analysis.worst``)."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.analysis.margin import margin
from twsbr_jax.analysis.worst import Search, note_short_horizon, save, worst_case
from twsbr_jax.cli import plans
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.cli.sweep import add_sweep_args
from twsbr_jax.core import validate
from twsbr_jax.study.plan import SweepPlan


def register(commands) -> None:
    p = commands.add("worst-case", help="search the box of a sweep's axes for its worst case")
    add_sweep_args(p)
    _add_search_args(p)
    p.add("--out", default=None, metavar="DIR",
          help="write worst_point.csv (a one-row sweep, replayable), history.csv, "
               "convergence.png and worst_case.json here")
    p.add("--no-baseline", action="store_true",
          help="skip the random search of the same budget drawn beside the method's curve")
    p.job(build_worst_case, run_worst_case)
    p = commands.add("margin", help="how far the box of a sweep's axes can grow before a "
                                      "requirement is violated")
    add_sweep_args(p)
    _add_search_args(p, budget="200")
    p.add("--k-max", default="100", help="largest scale tried (default 100)")
    p.add("--tol", default="0.001", help="relative tolerance of the bisection (default 0.001)")
    p.add("--no-per-axis", action="store_true", help="skip the per-axis margins")
    p.add("--out", default=None, metavar="FILE.json", help="also write the result here")
    p.job(build_margin, run_margin)


def _add_search_args(p, budget: str = "1500") -> None:
    g = p.group("search (docs/model.md §13)")
    g.add("--method", default="auto", help="gradient, cem, random or auto (default auto)")
    g.add("--budget", default=budget, help=f"forward simulations (default {budget})")
    g.add("--population", default="64", help="candidates per generation (default 64)")
    g.add("--temperature", default="0.01",
          help="of the smooth robustness the gradient follows (default 0.01)")
    g.add("--lr", default="0.05", help="gradient step in unit coordinates (default 0.05)")
    g.add("--realisations", default="1", help="noise realisations per candidate (default 1)")
    g.add("--quantile", default=None,
          help="value a candidate by this quantile of its robustness over the realisations")
    g.add("--spread", default="16", help="realisations at the worst point (default 16)")
    g.add("--search-seed", default="0", help="seed of the search's own draws (default 0)")
    g.add("--json", action="store_true", help="print the result as JSON")


@dataclasses.dataclass(frozen=True)
class WorstJob:
    """A ``twsbr worst-case`` or ``twsbr margin``: the plan (with its requirements; no-fall where
    it has none), the search and what is written and printed (``k_max``, ``tol``, ``per_axis``: a margin's)."""

    plan: SweepPlan
    search: Search
    out: str | None = None
    json: bool = False
    baseline: bool = True
    k_max: float | None = None
    tol: float | None = None
    per_axis: bool = True


def _search(v) -> Search:
    return v.check(None, lambda: Search(
        method=v.text("method"), budget=v.text("budget"), population=v.text("population"),
        temperature=v.text("temperature"), lr=v.text("lr"), realisations=v.text("realisations"),
        quantile=v.text("quantile"), spread=v.text("spread"), seed=v.text("search-seed")))


def _checked(v) -> WorstJob:
    """The plan (its requirements those of ``require``) and search, every value checked before
    anything is compiled."""
    plan = plans.sweep_plan(v)
    search = _search(v)
    v.check(None, lambda p: plan_inputs(p).box(), plan)
    out = v.one("out", lambda t: (validate.writable_file(t, create=False), t)[1])
    return WorstJob(plan, search, out, v.flag("json"))


def build_worst_case(v) -> WorstJob:
    """A worst-case search's objects from its values (the flags' or a study job's)."""
    return dataclasses.replace(_checked(v), baseline=not v.flag("no-baseline"))


def build_margin(v) -> WorstJob:
    """A margin's objects from its values (the flags' or a study job's)."""
    job = _checked(v)
    k_max = v.one("k-max", lambda t: validate.positive("k-max", t))
    tol = v.one("tol", lambda t: validate.positive("tol", t))
    if k_max < 1:
        raise v.fail("k-max", f"--k-max must be at least 1, got {v.text('k-max')!r}")
    return dataclasses.replace(job, k_max=k_max, tol=tol, per_axis=not v.flag("no-per-axis"))


def run_worst_case(job: WorstJob, *, invocation=None, check_only: bool = False) -> None:
    plan, search = job.plan, job.search
    if job.out is not None:
        validate.writable_dir(job.out, create=not check_only)
    if check_only:
        return
    note_short_horizon(plan)
    r = worst_case(plan, search, progress=_progress())
    base = None
    if job.baseline and r.method != "random":
        base = worst_case(plan, dataclasses.replace(search, method="random"), progress=_progress())
    rec = r.to_json()
    if job.out is not None:
        rec = save(r, plan, job.out, baseline=base, invocation=invocation)
    elif base is not None:
        rec["baseline"] = {k: base.to_json()[k] for k in ("robustness", "simulations", "first_violation_at")}
    if job.json:
        print(json.dumps(rec, allow_nan=False))
    else:
        point = ", ".join(f"{k}={v:.6g}" for k, v in rec["point"].items())
        print(f"{'VIOLATED' if rec['violated'] else 'met'}: robustness {rec['robustness']:.6g} at {point}")
        print(rec["statement"])
        if rec.get("spread"):
            s = rec["spread"]
            print(f"over {s['realisations']} noise realisations at that point: min {s['min']:.4g}, "
                  f"median {s['median']:.4g}, violated in {100 * s['violated_share']:.0f} %")
        if base is not None:
            b = rec["baseline"]
            print(f"random search, same budget: robustness {b['robustness']:.6g}, first violation "
                  f"after {b['first_violation_at']} simulations")
        print(f"{rec['simulations']} simulations, {rec['backward_passes']} backward passes, "
              f"{rec['wall_s']:.1f} s ({rec['simulations'] / max(rec['wall_s'], 1e-9):.0f} sim/s)")
    if job.out is not None:
        print(f"twsbr worst-case: wrote {', '.join(rec['files'])}", file=sys.stderr)


def run_margin(job: WorstJob, *, invocation=None, check_only: bool = False) -> None:
    if check_only:
        return
    assert job.k_max is not None and job.tol is not None  # a margin's job
    note_short_horizon(job.plan)
    m = margin(job.plan, job.search, k_max=job.k_max, tol=job.tol,
               per_axis=job.per_axis)
    rec = m.to_json()
    if job.out is not None:
        pathlib.Path(job.out).write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    if job.json:
        print(json.dumps(rec, allow_nan=False))
        return
    at_least = "" if m.bounded else "at least "
    print(f"margin k* = {at_least}{m.margin:.6g} (the stated box is k = 1)")
    if m.point:
        print("worst point just beyond it: " + ", ".join(f"{k}={v:.6g}" for k, v in m.point.items()))
    for col, k in m.per_axis.items():
        print(f"  {col}: k* = {k:.6g}")
    print(f"{m.simulations} simulations")
