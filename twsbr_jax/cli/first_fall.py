"""``twsbr first-fall``: the worst-case first falling body mass under the box of a sweep's axes
(``twsbr_jax.analysis.first_fall``): bisection over ``--mass LO:HI``, at each mass the box's
corners and a worst-case search, each candidate the ``--quantile`` of its robustness over
``--realisations`` noise realisations."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

from twsbr_jax.analysis import first_fall as ff
from twsbr_jax.analysis.worst import Search
from twsbr_jax.cli import plans
from twsbr_jax.cli.common import quiet
from twsbr_jax.cli.sweep import add_sweep_args
from twsbr_jax.core import validate
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.study.sweep import sweep


def register(commands) -> None:
    p = commands.add("first-fall", help="the worst-case first falling body mass under the box of "
                                        "a sweep's axes")
    add_sweep_args(p)
    g = p.group("first falling mass (docs/worst-cases.md)")
    add_bisection_args(g)
    g.add("--corners", default=str(ff.CORNERS),
          help=f"corners of the box tried at each mass, at most (default {ff.CORNERS}; all "
               "of them up to that many, else as many drawn with --search-seed)")
    g.add("--method", default="cem", help="search at each mass: cem or random (default cem)")
    g.add("--budget", default=str(ff.BUDGET),
          help=f"simulations of the search at each mass (default {ff.BUDGET})")
    add_valuation_args(g)
    g.add("--search-seed", default="0", help="seed of the search's own draws (default 0)")
    g.add("--json", action="store_true", help="print the result as JSON")
    p.add("--out", default=None, metavar="DIR",
          help="write first_fall.json, at_first.csv and last_safe.csv (the worst points "
               "as sweeps of one point, one row a realisation, replayable) here")
    p.job(build, run_first_fall)


def add_bisection_args(g) -> None:
    """``--mass LO:HI`` and ``--mass-tol``: the bisection's (``first-fall``'s and ``verify``'s)."""
    g.add("--mass", default="0.5:100", metavar="LO:HI",
          help="body-mass range bisected [kg] (default 0.5:100); not --mp")
    g.add("--mass-tol", default="0.25", help="bisection tolerance [kg] (default 0.25)")
    g.add("--scan", default=None, metavar="KG,KG,...",
          help="masses tried first, in increasing order, the bisection then between the last that "
               "stands and the first that falls: for a verdict that need not be monotone in the "
               "mass (a gain schedule, --controller smc-scheduled)")


def scan_list(text: str) -> tuple[float, ...]:
    """``--scan``'s masses (checked against the mass range by the library)."""
    return tuple(validate.text_number("--scan", t, text) for t in str(text).split(","))


def add_valuation_args(g) -> None:
    """``--population``, ``--realisations`` and ``--quantile``: how the search at each mass
    values its candidates (``first-fall``'s and ``verify``'s)."""
    g.add("--population", default="64", help="candidates per generation, gradient starts (default 64)")
    g.add("--realisations", default=str(ff.REALISATIONS),
          help=f"noise realisations a candidate is valued over (default {ff.REALISATIONS})")
    g.add("--quantile", default=str(ff.QUANTILE),
          help=f"value a candidate by this quantile over them (default {ff.QUANTILE}: the median)")


@dataclasses.dataclass(frozen=True)
class FirstFallJob:
    """A ``twsbr first-fall``: the plan (its box; its requirements, no-fall where it has none),
    the mass range and tolerance, the search at each mass and what is written and printed."""

    plan: SweepPlan
    masses: tuple[float, float]
    tol: float
    search: Search
    corners: int
    out: str | None = None
    json: bool = False
    scan: tuple[float, ...] = ()


def mass_range(text: str) -> tuple[float, float]:
    """``LO:HI`` as two masses (checked by the library: positive, LO < HI)."""
    parts = str(text).split(":")
    if len(parts) != 2:
        raise ValueError(f"--mass must be LO:HI in kg, got {text!r}")
    return (validate.text_number("--mass", parts[0], text), validate.text_number("--mass", parts[1], text))


def build(v) -> FirstFallJob:
    """The plan, mass range, tolerance and search from the job's values (the flags' or a study
    job's), every value checked before anything is compiled."""
    if v.given("mp"):
        raise v.fail("mp", "first-fall bisects the body mass: give its range as --mass LO:HI, not --mp")
    plan = plans.sweep_plan(v)
    search = v.check(None, lambda: Search(
        method=v.text("method"), budget=v.text("budget"), population=v.text("population"),
        realisations=v.text("realisations"), quantile=v.text("quantile"), seed=v.text("search-seed"),
        stop_at_violation=True))
    if search.method not in ("cem", "random"):
        raise v.fail("method", f"--method must be cem or random (a quantile over realisations), "
                               f"got {v.text('method')!r}")
    masses = v.check("mass", ff.mass_bounds, v.one("mass", mass_range))
    v.check("mass-tol", validate.positive, "mass tolerance", v.text("mass-tol"))
    v.check("corners", validate.count, "corners", v.text("corners"))
    _, _, tol, corners = v.check(None, ff.check, plan, masses, v.text("mass-tol"), search, v.text("corners"))
    scan = v.check("scan", ff.scan_masses, v.one("scan", scan_list) or (), *masses)
    out = v.one("out", lambda t: (validate.writable_file(t, create=False), t)[1])
    return FirstFallJob(plan, masses, tol, search, corners, out, v.flag("json"), scan)


def _progress(step) -> None:
    print(f"twsbr first-fall: {step.Mp_kg:.6g} kg {'falls' if step.falls else 'safe'} "
          f"(robustness {step.robustness:.4g}, {step.found_by}; {step.simulations} simulations, "
          f"{step.wall_s:.1f} s)", file=sys.stderr, flush=True)


def _write(r, job: FirstFallJob, invocation) -> dict:
    out, search = pathlib.Path(str(job.out)), job.search
    out.mkdir(parents=True, exist_ok=True)
    rec = r.to_json()
    files = []
    reqs = tuple(job.plan.requirements) or ("no-fall",)
    for name, step in (("at_first", r.at_first), ("last_safe", r.last_safe)):
        if step is None:
            continue
        per = search.realisations if search.quantile is not None else 1
        rows = sweep(ff.point_plan(job.plan, step.Mp_kg, step.point, reqs, per), out=out / f"{name}.csv",
                     fresh=True, invocation=invocation)
        rec[name]["replay_robustness"] = ff.quantile_value(rows, search.quantile)
        files.append(str(out / f"{name}.csv"))
    rec["files"] = [*files, str(out / "first_fall.json")]
    (out / "first_fall.json").write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    return rec


def run_first_fall(job: FirstFallJob, *, invocation=None, check_only: bool = False) -> None:
    if job.out is not None:
        validate.writable_dir(job.out, create=not check_only)
    if check_only:
        return
    r = ff.first_fall(job.plan, job.masses, tol=job.tol, search=job.search, corners=job.corners,
                      progress=None if quiet() else _progress, scan=job.scan)
    rec = _write(r, job, invocation) if job.out is not None else r.to_json()
    if job.json:
        print(json.dumps(rec, allow_nan=False))
    else:
        print(r.statement)
        for name, step in (("at the first falling mass", r.at_first), ("at the last safe mass", r.last_safe)):
            if step is not None:
                point = ", ".join(f"{k}={v:.6g}" for k, v in step.point.items())
                print(f"{name} ({step.Mp_kg:.6g} kg): robustness {step.robustness:.4g} at {point}")
        print(f"{r.simulations} simulations, {len(r.steps)} masses, {r.wall_s:.1f} s")
    if job.out is not None:
        print(f"twsbr first-fall: wrote {', '.join(rec['files'])}", file=sys.stderr)
