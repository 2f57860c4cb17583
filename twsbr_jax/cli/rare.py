"""``twsbr fall-probability``: the probability that a requirement (default no-fall) is violated
under a sweep's distributions, with a 95 % interval (``twsbr_jax.analysis.rare``)."""

from __future__ import annotations

import json
import sys

from twsbr_jax.analysis.rare import RareSearch, fall_inputs, fall_probability, save
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.cli.sweep import add_sweep_args, sweep_plan
from twsbr_jax.core import validate
from twsbr_jax.sim.requirements import parse_requirements


def register(sub) -> None:
    p = sub.add_parser("fall-probability",
                       help="probability that a requirement (default no-fall) is violated under "
                            "the sweep's distributions, with a 95 %% interval")
    add_sweep_args(p)
    g = p.add_argument_group("estimator (docs/rare-events.md)")
    g.add_argument("--method", default="auto",
                   help="mc (plain Monte-Carlo), subset (subset simulation), ce (cross-entropy "
                        "importance sampling) or auto: a Monte-Carlo pilot of --batch, then "
                        "Monte-Carlo where it can reach the width in the budget, else ce with at "
                        "most 5 random axes, subset with more (default auto)")
    g.add_argument("--target-rel-width", default="0.3", metavar="W",
                   help="stop once the 95 %% interval's (hi - lo) / p is below W (default 0.3; "
                        "'none': spend the whole budget)")
    g.add_argument("--budget", default="20000", help="simulations at most (default 20000)")
    g.add_argument("--batch", default="1000",
                   help="simulations per batch (mc, ce) or samples per level (subset) (default 1000)")
    g.add_argument("--p0", default="0.1",
                   help="conditional probability of a subset level, elite share of a ce level (default 0.1)")
    g.add_argument("--max-levels", default="12", help="levels at most (subset, ce; default 12)")
    g.add_argument("--search-seed", default="0",
                   help="seed of the estimator's draws and offset of its noise samples (default 0)")
    g.add_argument("--json", action="store_true",
                   help='print {"p", "ci95": [lo, hi], "simulations", "method", ...} as JSON')
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write fall_probability.json and fall_probability.png here")
    p.set_defaults(func=run_fall_probability)


def _checked(args):
    """The plan (its requirements those of ``--require``) and estimator, every value checked
    before anything is compiled."""
    plan = sweep_plan(args)
    parse_requirements(args.require or ["no-fall"], plan.sim.T)
    width = None if str(args.target_rel_width).strip().lower() == "none" else args.target_rel_width
    search = RareSearch(method=args.method, budget=args.budget, target_rel_width=width,
                        batch=args.batch, p0=args.p0, seed=args.search_seed, max_levels=args.max_levels)
    fall_inputs(plan)
    if args.out is not None:
        validate.writable_file(args.out, create=False)
    return plan, search


def run_fall_probability(args, check_only: bool = False) -> None:
    plan, search = _checked(args)
    if args.out is not None:
        validate.writable_dir(args.out, create=not check_only)
    if check_only:
        return
    r = fall_probability(plan, search, progress=_progress())
    rec = save(r, plan, args.out) if args.out is not None else r.to_json()
    if args.json:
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
    if args.out is not None:
        print(f"twsbr fall-probability: wrote {', '.join(rec['files'])}", file=sys.stderr)
