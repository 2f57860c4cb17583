"""``twsbr certify``: whether a requirement (default no-fall) is violated with probability at
most epsilon under a sweep's distributions, at a stated confidence, by exact binomial bounds on
plain Monte-Carlo runs (``twsbr_jax.analysis.certify``, docs/certify.md)."""

from __future__ import annotations

import json
import sys

from twsbr_jax.analysis.bounds import budget_need, make_rule
from twsbr_jax.analysis.certify import BATCH, certify, check, dry_run, save
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.cli.sweep import add_sweep_args, sweep_plan
from twsbr_jax.core import validate

#: the keys ``--json`` prints
JSON_KEYS = ("verdict", "epsilon", "confidence", "simulations", "violations", "upper", "lower",
             "method", "statement", "need", "seed", "wall_s")


def register(sub) -> None:
    p = sub.add_parser("certify",
                       help="certify P(violation) <= epsilon at a confidence (pass, fail or "
                            "inconclusive) by exact binomial bounds on Monte-Carlo runs of the "
                            "sweep's distributions")
    add_sweep_args(p)
    g = p.add_argument_group("certificate (docs/certify.md)")
    g.add_argument("--epsilon", required=True, metavar="E",
                   help="the violation probability to certify, in (0, 1)")
    g.add_argument("--confidence", default="0.999", metavar="C",
                   help="the confidence of the verdict, in (0, 1) (default 0.999)")
    g.add_argument("--budget", default=None, metavar="N",
                   help="simulations at most (default: the zero-failure need of the schedule)")
    g.add_argument("--method", default="cp",
                   help="cp (sequential Clopper-Pearson, beta spent over the looks) or sprt (Wald's "
                        "SPRT of p >= E against p <= E / --indifference) (default cp)")
    g.add_argument("--indifference", default="4", metavar="DELTA",
                   help="sprt: the indifference region is (E / DELTA, E) (default 4)")
    g.add_argument("--batch", default=str(BATCH),
                   help=f"simulations per look, the compiled chunk (default {BATCH})")
    g.add_argument("--dry-run", action="store_true",
                   help="print the simulations a zero-failure pass needs and the wall time "
                        "(one batch calibrated), run nothing else")
    g.add_argument("--json", action="store_true",
                   help='print {"verdict", "epsilon", "confidence", "simulations", "violations", '
                        '"upper", "lower", "method", ...} as JSON')
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write certificate.json, certificate.png (the running bounds) and "
                        "violations.csv (replayable: twsbr replay) here")
    p.set_defaults(func=run_certify)


def _budget(args) -> int:
    """The budget given, else the zero-failure need of the schedule at ``--batch``."""
    if args.budget is not None:
        return validate.count("budget", args.budget)
    batch = validate.count("batch", args.batch)
    eps, conf = validate.finite("epsilon", args.epsilon), validate.finite("confidence", args.confidence)
    delta = validate.finite("indifference", args.indifference)
    return budget_need(make_rule(args.method, eps, conf, 1, batch, delta), batch)


def _checked(args):
    """The plan and the certificate's values, every one checked before anything is compiled."""
    plan = sweep_plan(args)
    budget = _budget(args)
    check(plan, args.epsilon, args.confidence, budget, args.method, args.batch, args.indifference)
    if args.out is not None:
        validate.writable_file(args.out, create=False)
    kw = dict(method=args.method, batch=int(args.batch), indifference=float(args.indifference))
    return plan, float(args.epsilon), float(args.confidence), budget, kw


def run_certify(args, check_only: bool = False) -> None:
    plan, eps, conf, budget, kw = _checked(args)
    if args.out is not None and not args.dry_run:
        validate.writable_dir(args.out, create=not check_only)
    if check_only:
        return
    if args.dry_run:
        d = dry_run(plan, eps, conf, budget, **kw)
        if args.json:
            print(json.dumps(d.to_json(), allow_nan=False))
        else:
            print(f"a zero-failure pass needs {d.need} simulations ({d.batches} batch(es) of "
                  f"{d.batch}; budget {d.budget}; a single look: {d.one_look}); about {d.wall_s:.1f} s "
                  f"({d.compile_s:.1f} s compiling, {d.batch_s:.2f} s a batch, calibrated here)")
        return
    c = certify(plan, eps, conf, budget, progress=_progress(), **kw)
    rec = save(c, args.out, getattr(args, "invocation", None)) if args.out is not None else c.to_json()
    if args.json:
        print(json.dumps({k: rec[k] for k in JSON_KEYS}, allow_nan=False))
    else:
        print(c.statement)
        print(f"{c.simulations} simulations, {c.violations} violation(s), {c.method}, "
              f"{c.wall_s:.1f} s (seed {c.seed}: the certificate's own stream)")
    if args.out is not None:
        print(f"twsbr certify: wrote {', '.join(rec['files'])}", file=sys.stderr)
