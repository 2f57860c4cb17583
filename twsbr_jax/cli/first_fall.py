"""``twsbr first-fall``: the worst-case first falling body mass under the box of a sweep's axes
(``twsbr_jax.analysis.first_fall``): bisection over ``--mass LO:HI``, at each mass the box's
corners and a worst-case search, each candidate the ``--quantile`` of its robustness over
``--realisations`` noise realisations."""

from __future__ import annotations

import json
import pathlib
import sys

from twsbr_jax.analysis import first_fall as ff
from twsbr_jax.analysis.worst import Search
from twsbr_jax.cli.sweep import add_sweep_args, sweep_plan
from twsbr_jax.core import validate
from twsbr_jax.sim.requirements import parse_requirements
from twsbr_jax.study.sweep import sweep


def register(sub) -> None:
    p = sub.add_parser("first-fall", help="the worst-case first falling body mass under the box of "
                                          "a sweep's axes")
    add_sweep_args(p)
    g = p.add_argument_group("first falling mass (docs/worst-cases.md)")
    g.add_argument("--mass", default="0.5:100", metavar="LO:HI",
                   help="body-mass range bisected [kg] (default 0.5:100); not --mp")
    g.add_argument("--mass-tol", default="0.25", help="bisection tolerance [kg] (default 0.25)")
    g.add_argument("--corners", default=str(ff.CORNERS),
                   help=f"corners of the box tried at each mass, at most (default {ff.CORNERS}; all "
                        "of them up to that many, else as many drawn with --search-seed)")
    g.add_argument("--method", default="cem", help="search at each mass: cem or random (default cem)")
    g.add_argument("--budget", default=str(ff.BUDGET),
                   help=f"simulations of the search at each mass (default {ff.BUDGET})")
    g.add_argument("--population", default="64", help="candidates per generation (default 64)")
    g.add_argument("--realisations", default=str(ff.REALISATIONS),
                   help=f"noise realisations per candidate (default {ff.REALISATIONS})")
    g.add_argument("--quantile", default=str(ff.QUANTILE),
                   help=f"value a candidate by this quantile over them (default {ff.QUANTILE}: the median)")
    g.add_argument("--search-seed", default="0", help="seed of the search's own draws (default 0)")
    g.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write first_fall.json, at_first.csv and last_safe.csv (the worst points "
                        "as sweeps of one point, one row a realisation, replayable) here")
    p.set_defaults(func=run_first_fall)


def mass_range(text: str) -> tuple[float, float]:
    """``LO:HI`` as two masses (checked by the library: positive, LO < HI)."""
    parts = str(text).split(":")
    if len(parts) != 2:
        raise ValueError(f"--mass must be LO:HI in kg, got {text!r}")
    return (validate.text_number("--mass", parts[0], text), validate.text_number("--mass", parts[1], text))


def _checked(args):
    """The plan, mass range, tolerance, search and requirements, checked before any compile."""
    if args.mp is not None:
        raise ValueError("first-fall bisects the body mass: give its range as --mass LO:HI, not --mp")
    plan = sweep_plan(args)
    reqs = args.require or ["no-fall"]
    parse_requirements(reqs, plan.sim.T)
    search = Search(method=args.method, budget=args.budget, population=args.population,
                    realisations=args.realisations, quantile=args.quantile, seed=args.search_seed,
                    stop_at_violation=True)
    if search.method not in ("cem", "random"):
        raise ValueError(f"--method must be cem or random (a quantile over realisations), got {args.method!r}")
    masses = mass_range(args.mass)
    ff.check(plan, masses, args.mass_tol, search, args.corners)
    return plan, reqs, search, masses


def _progress(step) -> None:
    print(f"twsbr first-fall: {step.Mp_kg:.6g} kg {'falls' if step.falls else 'safe'} "
          f"(robustness {step.robustness:.4g}, {step.found_by}; {step.simulations} simulations, "
          f"{step.wall_s:.1f} s)", file=sys.stderr, flush=True)


def _write(r, plan, reqs, search, out, invocation) -> dict:
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rec = r.to_json()
    files = []
    for name, step in (("at_first", r.at_first), ("last_safe", r.last_safe)):
        if step is None:
            continue
        per = search.realisations if search.quantile is not None else 1
        rows = sweep(ff.point_plan(plan, step.Mp_kg, step.point, reqs, per), out=out / f"{name}.csv",
                     fresh=True, invocation=invocation)
        rec[name]["replay_robustness"] = ff.quantile_value(rows, search.quantile)
        files.append(str(out / f"{name}.csv"))
    rec["files"] = [*files, str(out / "first_fall.json")]
    (out / "first_fall.json").write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    return rec


def run_first_fall(args, check_only: bool = False) -> None:
    plan, reqs, search, masses = _checked(args)
    if args.out is not None:
        validate.writable_dir(args.out, create=not check_only)
    if check_only:
        return
    quiet = getattr(args, "quiet", False)
    r = ff.first_fall(plan, masses, tol=float(args.mass_tol), search=search, requirements=reqs,
                      corners=int(args.corners), progress=None if quiet else _progress)
    rec = r.to_json()
    if args.out is not None:
        rec = _write(r, plan, reqs, search, args.out, getattr(args, "invocation", None))
    if args.json:
        print(json.dumps(rec, allow_nan=False))
    else:
        print(r.statement)
        for name, step in (("at the first falling mass", r.at_first), ("at the last safe mass", r.last_safe)):
            if step is not None:
                point = ", ".join(f"{k}={v:.6g}" for k, v in step.point.items())
                print(f"{name} ({step.Mp_kg:.6g} kg): robustness {step.robustness:.4g} at {point}")
        print(f"{r.simulations} simulations, {len(r.steps)} masses, {r.wall_s:.1f} s")
    if args.out is not None:
        print(f"twsbr first-fall: wrote {', '.join(rec['files'])}", file=sys.stderr)
