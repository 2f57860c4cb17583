"""``twsbr worst-case`` and ``twsbr margin``: the worst case of requirements over a sweep's box,
and the largest scale of the box that still meets them (``twsbr_jax.analysis.worst``)."""

from __future__ import annotations

import json
import sys

from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.analysis.margin import margin
from twsbr_jax.analysis.worst import Search, save, worst_case
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.cli.sweep import add_sweep_args, sweep_plan
from twsbr_jax.core import validate
from twsbr_jax.sim.requirements import parse_requirements


def register(sub) -> None:
    p = sub.add_parser("worst-case", help="search the box of a sweep's axes for its worst case")
    add_sweep_args(p)
    _add_search_args(p)
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write worst_point.csv (a one-row sweep, replayable), history.csv, "
                        "convergence.png and worst_case.json here")
    p.add_argument("--no-baseline", action="store_true",
                   help="skip the random search of the same budget drawn beside the method's curve")
    p.set_defaults(func=run_worst_case)
    p = sub.add_parser("margin", help="how far the box of a sweep's axes can grow before a "
                                      "requirement is violated")
    add_sweep_args(p)
    _add_search_args(p, budget="200")
    p.add_argument("--k-max", default="100", help="largest scale tried (default 100)")
    p.add_argument("--tol", default="0.001", help="relative tolerance of the bisection (default 0.001)")
    p.add_argument("--no-per-axis", action="store_true", help="skip the per-axis margins")
    p.add_argument("--out", default=None, metavar="FILE.json", help="also write the result here")
    p.set_defaults(func=run_margin)


def _add_search_args(p, budget: str = "1500") -> None:
    g = p.add_argument_group("search (docs/model.md §13)")
    g.add_argument("--method", default="auto", help="gradient, cem, random or auto (default auto)")
    g.add_argument("--budget", default=budget, help=f"forward simulations (default {budget})")
    g.add_argument("--population", default="64", help="candidates per generation (default 64)")
    g.add_argument("--temperature", default="0.01",
                   help="of the smooth robustness the gradient follows (default 0.01)")
    g.add_argument("--lr", default="0.05", help="gradient step in unit coordinates (default 0.05)")
    g.add_argument("--realisations", default="1", help="noise realisations per candidate (default 1)")
    g.add_argument("--quantile", default=None,
                   help="value a candidate by this quantile of its robustness over the realisations")
    g.add_argument("--spread", default="16", help="realisations at the worst point (default 16)")
    g.add_argument("--search-seed", default="0", help="seed of the search's own draws (default 0)")
    g.add_argument("--json", action="store_true", help="print the result as JSON")


def _search(args, **kw):
    return Search(method=args.method, budget=args.budget, population=args.population,
                  temperature=args.temperature, lr=args.lr, realisations=args.realisations,
                  quantile=args.quantile, spread=args.spread, seed=args.search_seed, **kw)


def _checked(args):
    """The plan (its requirements those of ``--require``) and search, every value checked before
    anything is compiled."""
    plan = sweep_plan(args)
    parse_requirements(args.require or ["no-fall"], plan.sim.T)
    search = _search(args)
    plan_inputs(plan).box()
    if args.out is not None:
        validate.writable_file(args.out, create=False)
    return plan, search


def run_worst_case(args, check_only: bool = False) -> None:
    import dataclasses

    plan, search = _checked(args)
    if args.out is not None:
        validate.writable_dir(args.out, create=not check_only)
    if check_only:
        return
    r = worst_case(plan, search, progress=_progress())
    base = None
    if not args.no_baseline and r.method != "random":
        base = worst_case(plan, dataclasses.replace(search, method="random"), progress=_progress())
    rec = r.to_json()
    if args.out is not None:
        rec = save(r, plan, args.out, baseline=base, invocation=getattr(args, "invocation", None))
    elif base is not None:
        rec["baseline"] = {k: base.to_json()[k] for k in ("robustness", "simulations", "first_violation_at")}
    if args.json:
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
    if args.out is not None:
        print(f"twsbr worst-case: wrote {', '.join(rec['files'])}", file=sys.stderr)


def run_margin(args, check_only: bool = False) -> None:
    import pathlib

    plan, search = _checked(args)
    k_max, tol = validate.positive("k-max", args.k_max), validate.positive("tol", args.tol)
    if k_max < 1:
        raise ValueError(f"--k-max must be at least 1, got {args.k_max!r}")
    if check_only:
        return
    m = margin(plan, search, k_max=k_max, tol=tol, per_axis=not args.no_per_axis)
    rec = m.to_json()
    if args.out is not None:
        pathlib.Path(args.out).write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    if args.json:
        print(json.dumps(rec, allow_nan=False))
        return
    at_least = "" if m.bounded else "at least "
    print(f"margin k* = {at_least}{m.margin:.6g} (the stated box is k = 1)")
    if m.point:
        print("worst point just beyond it: " + ", ".join(f"{k}={v:.6g}" for k, v in m.point.items()))
    for col, k in m.per_axis.items():
        print(f"  {col}: k* = {k:.6g}")
    print(f"{m.simulations} simulations")
