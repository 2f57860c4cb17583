"""``twsbr verify``: a design (the controller and gains of the sweep flags) verified apart from
its tuning (``twsbr_jax.analysis.verify``): its worst-case first falling mass under the box of
the sweep's axes recomputed by CEM and by the gradient method at ``--budget-factor`` x
``--budget`` simulations a mass and seeds of their own, every corner of the box at each mass;
the verified mass is the lowest, compared with ``--stated-mass``."""

from __future__ import annotations

import dataclasses
import json
import sys

from twsbr_jax.analysis import first_fall as ff
from twsbr_jax.analysis import verify as vf
from twsbr_jax.cli import plans
from twsbr_jax.cli.common import quiet
from twsbr_jax.cli.first_fall import add_bisection_args, add_valuation_args, mass_range, scan_list
from twsbr_jax.cli.sweep import add_sweep_args
from twsbr_jax.core import validate
from twsbr_jax.study.plan import SweepPlan


def register(commands) -> None:
    p = commands.add("verify", help="a design's worst-case first falling mass verified apart from "
                                    "its tuning (CEM and gradient, every corner)")
    add_sweep_args(p)
    g = p.group("verification (docs/worst-cases.md)")
    add_bisection_args(g)
    g.add("--corners", default="all",
          help="corners of the box tried at each mass: all (the default) or at most this many")
    g.add("--methods", default=",".join(vf.METHODS),
          help=f"the bisections, comma-separated of cem, gradient, random (default {','.join(vf.METHODS)})")
    g.add("--budget", default=str(ff.BUDGET),
          help=f"the tuning's inner search budget a mass (default {ff.BUDGET})")
    g.add("--budget-factor", default=str(vf.BUDGET_FACTOR),
          help=f"each method searches this many times --budget at each mass (default {vf.BUDGET_FACTOR})")
    add_valuation_args(g)
    g.add("--search-seed", default="0",
          help=f"the seed of the tuning or search verified (default 0); the verification draws "
               f"with {vf.VERIFY_SEEDS:,} + it")
    g.add("--stated-mass", default=None, metavar="KG",
          help="the mass the design is said to carry (its tuning's M): a fall at or below it is "
               "reported with both numbers")
    g.add("--also-nonlinear", action="store_true",
          help="verify on the nonlinear plant too (the record's nonlinear)")
    g.add("--json", action="store_true", help="print the record as JSON")
    p.add("--out", default=None, metavar="DIR",
          help="write verification.json, at_first.csv and last_safe.csv (the worst point at the "
               "verified mass and the last safe point, one row a realisation, replayable) here")
    p.job(build, run_verify)


@dataclasses.dataclass(frozen=True)
class VerifyJob:
    """A ``twsbr verify``: the design's plan (its box), the mass range and tolerance, how it is
    verified, and what is written and printed."""

    plan: SweepPlan
    masses: tuple[float, float]
    tol: float
    options: vf.VerifyOptions
    stated_kg: float | None = None
    nonlinear: bool = False
    out: str | None = None
    json: bool = False


def _corners(text: str) -> int | str:
    return "all" if str(text).strip() == "all" else validate.count("--corners", text)


def build(v) -> VerifyJob:
    """The plan and the verification from the job's values, every value checked before anything
    is compiled."""
    if v.given("mp"):
        raise v.fail("mp", "verify bisects the body mass: give its range as --mass LO:HI, not --mp")
    plan = plans.sweep_plan(v)
    methods = tuple(m.strip() for m in str(v.text("methods")).split(","))
    options = v.check(None, lambda: vf.VerifyOptions(
        methods=methods, budget=v.text("budget"), budget_factor=v.text("budget-factor"),
        population=v.text("population"), seed=v.text("search-seed"), corners=_corners(v.text("corners")),
        valuation=ff.Valuation(v.text("realisations"), v.text("quantile")),
        scan=v.one("scan", scan_list) or ()))
    masses = v.one("mass", mass_range)
    stated = v.text("stated-mass")
    _, _, tol, _, stated = v.check(None, vf.check, plan, masses, v.text("mass-tol"), options,
                                   None if stated is None else validate.text_number("--stated-mass", stated, stated))
    out = v.one("out", lambda t: (validate.writable_file(t, create=False), t)[1])
    return VerifyJob(plan, masses, tol, options, stated, v.flag("also-nonlinear"), out, v.flag("json"))


def _progress(method: str, step) -> None:
    print(f"twsbr verify: {method} {step.Mp_kg:.6g} kg {'falls' if step.falls else 'safe'} "
          f"(robustness {step.robustness:.4g}, {step.found_by}; {step.simulations} simulations, "
          f"{step.wall_s:.1f} s)", file=sys.stderr, flush=True)


def _print(r: vf.Verification) -> None:
    print(r.statement)
    for m in r.methods:
        first = "none" if m.first_falling_mass_kg is None else f"{m.first_falling_mass_kg:.6g} kg"
        print(f"  {m.method} (seed {m.seed}, {m.budget} simulations a mass): first falling mass {first}, "
              f"{m.simulations} simulations, {m.wall_s:.1f} s")
    for name, step in (("at the verified mass", r.at_first), ("at the last safe mass", r.last_safe)):
        if step is not None:
            point = ", ".join(f"{k}={x:.6g}" for k, x in step.point.items())
            print(f"{name} ({step.Mp_kg:.6g} kg): robustness {step.robustness:.4g} at {point}")
    if r.nonlinear is not None:
        print(f"nonlinear plant: {r.nonlinear.statement}")
    print(f"{r.simulations} simulations, {r.wall_s:.1f} s")


def run_verify(job: VerifyJob, *, invocation=None, check_only: bool = False) -> None:
    if job.out is not None:
        validate.writable_dir(job.out, create=not check_only)
    if check_only:
        return
    r = vf.verify_design(job.plan, job.masses, tol=job.tol, options=job.options, stated_kg=job.stated_kg,
                         nonlinear=job.nonlinear, progress=None if quiet() else _progress)
    rec = vf.save_verification(r, job.plan, job.out, invocation=invocation) if job.out is not None else r.to_json()
    if job.json:
        print(json.dumps(rec, allow_nan=False))
    else:
        _print(r)
    if job.out is not None:
        print(f"twsbr verify: wrote {', '.join(rec['files'])}", file=sys.stderr)
