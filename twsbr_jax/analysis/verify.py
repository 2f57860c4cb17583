"""A design verified apart from its tuning (docs/worst-cases.md): its worst-case first falling
mass (:func:`~twsbr_jax.first_fall`) recomputed by each of several methods at a larger budget and
at seeds no tuning or search draws with, every corner of the box tried at each mass.

**Methods.** ``cem`` (the cross-entropy search of :func:`~twsbr_jax.first_fall`) and
``gradient`` (multi-start projected Adam on exact gradients of the smooth robustness, which
follows one noise realisation), each a bisection of its own at ``budget_factor x budget``
simulations a mass. The corners are the same for every method (all of them, or the same
draw), so a mass's corners are simulated once and their values shared between the methods' bisections.
Every candidate's verdict is valued the same way, the
:class:`~twsbr_jax.analysis.first_fall.Valuation` (the median over 16 noise realisations by
default): the gradient method's worst point at each mass is valued by it afterwards (16 more
simulations), so both methods' numbers are first falling masses under one definition. **The
verified mass is the lowest** of the methods' first falling masses; the record keeps each.

**Seeds.** A verification draws with seed ``VERIFY_SEEDS + s`` (``VERIFY_SEEDS`` = 1,000,000),
``s`` the seed of the tuning or search being verified (default 0), for every method and for the
corners drawn where not all are tried; tunings and searches use seeds below ``VERIFY_SEEDS`` (the
library's and the command line's defaults are 0), so a verification never repeats a tuning's
draws. The noise realisations are the verdict's (samples ``0 .. R-1`` of the plan's seed), so a
recorded point replays its verdict exactly; tracking on fresh realisations is the ``tracking``
hook's (``envelope_tracking``).

**Corners.** ``corners="all"``: all ``2^d`` corners at each mass (512 for the hardware box's nine
axes; docs/worst-cases.md gives the cost), else at most that many drawn with the
verification's seed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple

from twsbr_jax.analysis import first_fall as ff
from twsbr_jax.analysis.evaluator import plan_requirements
from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.analysis.worst import Search
from twsbr_jax.core import validate
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.study.sweep import sweep

VERIFY_SEEDS = 1_000_000  # a verification's seeds: VERIFY_SEEDS + the verified tuning's seed
BUDGET_FACTOR = 4  # the verification's budget a mass, in multiples of the tuning's inner one
METHODS = ("cem", "gradient")
ALL_CORNERS_UP_TO = 2 ** 16  # corners="all" refused beyond this many corners


class MethodVerdict(NamedTuple):
    """One method's bisection: its first falling mass and what it cost."""

    method: str
    seed: int
    budget: int  # simulations of the search at each mass
    first_falling_mass_kg: float | None
    last_safe_mass_kg: float | None
    simulations: int
    wall_s: float
    result: ff.FirstFall

    def to_json(self) -> dict:
        rec = {k: v for k, v in self._asdict().items() if k != "result"}
        rec["first_fall"] = self.result.to_json()
        return rec


class Verification(NamedTuple):
    """The result of :func:`verify_design`."""

    verified_first_fall_kg: float | None  # the lowest of the methods' (None: none falls up to HI)
    last_safe_mass_kg: float | None  # the last safe mass of the method that gives it
    by: str  # that method
    stated_kg: float | None  # the mass the design is said to carry (its tuning's M)
    holds: bool | None  # nothing falls at or below stated_kg (None without one)
    at_first: ff.MassStep | None  # the worst point at the verified mass
    last_safe: ff.MassStep | None
    methods: tuple[MethodVerdict, ...]
    plant: str
    corners: int  # tried at each mass
    corners_total: int
    valuation: ff.Valuation
    nonlinear: Verification | None  # the same on the nonlinear plant, where asked
    tracking: dict | None  # the tracking hook's record (envelope_tracking), where given
    simulations: int
    wall_s: float
    statement: str

    def to_json(self) -> dict:
        rec = {k: v for k, v in self._asdict().items()
               if k not in ("at_first", "last_safe", "methods", "nonlinear", "valuation")}
        rec["valuation"] = self.valuation._asdict()
        rec["at_first"] = None if self.at_first is None else self.at_first.to_json()
        rec["last_safe"] = None if self.last_safe is None else self.last_safe.to_json()
        rec["by_method"] = {m.method: m.first_falling_mass_kg for m in self.methods}
        rec["methods"] = [m.to_json() for m in self.methods]
        rec["nonlinear"] = None if self.nonlinear is None else self.nonlinear.to_json()
        return rec


@dataclasses.dataclass(frozen=True)
class VerifyOptions:
    """How :func:`verify_design` verifies (checked when built): each method's search at
    ``budget_factor x budget`` simulations a mass (``budget``: the tuning's inner budget),
    ``population`` candidates a generation (gradient: starts), seeds ``VERIFY_SEEDS + seed``,
    ``corners`` (``"all"`` or at most that many) at each mass, every candidate valued by
    ``valuation``; ``scan``: masses each method tries before its bisection (``first_fall``: a
    design whose verdict need not be monotone in the mass, a gain schedule)."""

    methods: tuple[str, ...] = METHODS
    budget: int = ff.BUDGET
    budget_factor: int = BUDGET_FACTOR
    population: int = 64
    seed: int = 0
    corners: int | str = "all"
    valuation: ff.Valuation = ff.Valuation()
    scan: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        methods = tuple(self.methods)
        if not methods or any(m not in ("cem", "gradient", "random") for m in methods) \
                or len(set(methods)) != len(methods):
            raise ValueError(f"methods must be distinct ones of cem, gradient, random, got {self.methods!r}")
        object.__setattr__(self, "methods", methods)
        object.__setattr__(self, "scan", ff.scan_masses(self.scan, -math.inf, math.inf))
        object.__setattr__(self, "budget", validate.count("budget", self.budget))
        object.__setattr__(self, "budget_factor", validate.count("budget factor", self.budget_factor))
        object.__setattr__(self, "population", validate.count("population", self.population))
        seed = validate.integer("seed", self.seed, minimum=0)
        if seed >= VERIFY_SEEDS:
            raise ValueError(f"the verified tuning's seed must be below {VERIFY_SEEDS:,} (a "
                             f"verification draws with {VERIFY_SEEDS:,} + it), got {seed}")
        object.__setattr__(self, "seed", seed)
        if self.corners != "all":
            object.__setattr__(self, "corners", validate.count("corners", self.corners))
        v = self.valuation
        object.__setattr__(self, "valuation", ff.Valuation(
            validate.count("realisations", v.realisations),
            None if v.quantile is None else validate.finite("quantile", v.quantile)))
        self.search("cem")  # the searches' own checks (a quantile in [0, 1], a budget paying for one)

    @property
    def verify_seed(self) -> int:
        return VERIFY_SEEDS + self.seed

    def search(self, method: str) -> Search:
        """The search of ``method`` at each mass (gradient: one realisation, no quantile)."""
        v = self.valuation
        one = method == "gradient"
        return Search(method=method, budget=self.budget * self.budget_factor, population=self.population,
                      realisations=1 if one else v.realisations, quantile=None if one else v.quantile,
                      seed=self.verify_seed, stop_at_violation=True)


def corner_limit(plan: SweepPlan, corners: int | str) -> int:
    """The corners tried at each mass: all ``2^d`` for ``"all"`` (refused beyond
    ``ALL_CORNERS_UP_TO``), else at most ``corners``."""
    d = len(plan_inputs(plan).box())
    if corners != "all":
        return int(corners)
    if 2 ** d > ALL_CORNERS_UP_TO:
        raise ValueError(f"the box has {d} axes: all 2^{d} corners at each mass is too many; give "
                         f"a number of corners")
    return 2 ** d


def check(plan: SweepPlan, mass_range, tol, options: VerifyOptions, stated_kg) -> tuple:
    """Every value of :func:`verify_design` checked before anything is compiled: ``(lo, hi, tol,
    corners, stated_kg)``."""
    if not isinstance(options, VerifyOptions):
        raise ValueError(f"options must be a twsbr_jax.VerifyOptions, got {type(options).__name__}")
    limit = corner_limit(plan, options.corners) if isinstance(plan, SweepPlan) else 1
    for m in options.methods:
        lo, hi, tol, limit = ff.check(plan, mass_range, tol, options.search(m), limit)
    ff.scan_masses(options.scan, lo, hi)
    if stated_kg is not None:
        stated_kg = validate.positive("stated mass", stated_kg)
        if not lo <= stated_kg <= hi:
            raise ValueError(f"the stated mass {stated_kg:g} kg lies outside the mass range "
                             f"[{lo:g}, {hi:g}] kg")
    return lo, hi, tol, limit, stated_kg


def _lowest(verdicts: Sequence[MethodVerdict]) -> MethodVerdict:
    """The method whose first falling mass is the lowest (None counts as above every mass; ties:
    the first in order)."""
    return min(verdicts, key=lambda v: math.inf if v.first_falling_mass_kg is None else v.first_falling_mass_kg)


def _statement(best: MethodVerdict, verdicts, stated_kg, plant: str, corners: int, total: int) -> str:
    each = ", ".join(f"{v.method} {'none' if v.first_falling_mass_kg is None else f'{v.first_falling_mass_kg:.4g} kg'}"
                     for v in verdicts)
    m = best.first_falling_mass_kg
    head = (f"nothing falls up to {best.result.mass_range[1]:g} kg" if m is None else
            f"verified first falling mass {m:.4g} kg (by {best.method}; last safe "
            f"{'none' if best.last_safe_mass_kg is None else f'{best.last_safe_mass_kg:.4g} kg'})")
    s = f"{head} on the {plant} plant: {each}; {corners} of {total} corners at each mass"
    if stated_kg is not None:
        if m is not None and m <= stated_kg:
            s += f"; FALLS below the stated {stated_kg:g} kg: verified {m:.4g} kg against stated {stated_kg:g} kg"
        else:
            s += f"; holds the stated {stated_kg:g} kg"
    return s


def _tagged(progress: Callable[[str, ff.MassStep], None] | None, method: str
            ) -> Callable[[ff.MassStep], None] | None:
    """``progress`` of one method's steps, told the method."""
    if progress is None:
        return None
    return lambda step: progress(method, step)


def verify_design(plan: SweepPlan, mass_range: tuple[float, float] = (0.5, 100.0), *, tol: float = 0.25,
                  options: VerifyOptions | None = None, stated_kg: float | None = None,
                  nonlinear: bool = False, tracking: Callable[[SweepPlan], dict] | None = None,
                  progress: Callable[[str, ff.MassStep], None] | None = None) -> Verification:
    """The design of ``plan`` (its controller and gains; its axes the box, no body mass) verified
    apart from its tuning (module docstring): each method's first falling mass over
    ``mass_range`` to ``tol``, the lowest the verified one, compared with ``stated_kg`` (the mass
    the design is said to carry) where given. ``nonlinear``: the same again on the nonlinear plant
    (``nonlinear`` of the record). ``tracking(plan)``: a JSON-able record of the design's tracking
    on fresh noise realisations, kept as ``tracking`` (the hook ``envelope_tracking`` fills).
    ``progress(method, step)`` after each mass. Every value is checked before anything is
    compiled."""
    options = VerifyOptions() if options is None else options
    lo, hi, tol, limit, stated_kg = check(plan, mass_range, tol, options, stated_kg)
    plan, _ = plan_requirements(plan)
    t0 = time.perf_counter()
    verdicts = []
    memo: dict = {}  # the corners' values by mass, shared by the methods (the same corners and valuation)
    for method in options.methods:
        search = options.search(method)
        t1 = time.perf_counter()
        r = ff.first_fall(plan, (lo, hi), tol=tol, search=search, corners=limit, valuation=options.valuation,
                          progress=_tagged(progress, method), corner_memo=memo, scan=options.scan)
        verdicts.append(MethodVerdict(method, search.seed, search.budget, r.first_falling_mass_kg,
                                      r.last_safe_mass_kg, r.simulations, time.perf_counter() - t1, r))
    best = _lowest(verdicts)
    total, tried = best.result.corners_total, best.result.corners_tried
    m = best.first_falling_mass_kg
    holds = None if stated_kg is None else (m is None or m > stated_kg)
    other = None
    if nonlinear and plan.sim.plant != "nonlinear":
        other = verify_design(dataclasses.replace(plan, sim=dataclasses.replace(plan.sim, plant="nonlinear")),
                              (lo, hi), tol=tol, options=options, stated_kg=stated_kg, progress=progress)
    track = None if tracking is None else tracking(plan)
    sims = sum(v.simulations for v in verdicts) + (0 if other is None else other.simulations)
    return Verification(m, best.last_safe_mass_kg, best.method, stated_kg, holds, best.result.at_first,
                        best.result.last_safe, tuple(verdicts), plan.sim.plant, tried, total,
                        options.valuation, other, track, sims, time.perf_counter() - t0,
                        _statement(best, verdicts, stated_kg, plan.sim.plant, tried, total))


def save_verification(result: Verification, plan: SweepPlan, out, *, invocation: dict | None = None) -> dict:
    """Write ``result`` into directory ``out``: ``verification.json`` and the worst point at the
    verified mass and the last safe point as sweeps of one point (``at_first.csv``,
    ``last_safe.csv``, one row a realisation: ``twsbr replay FILE --sample I`` reruns one;
    ``replay_robustness`` in the record is their valuation), the nonlinear plant's in
    ``out/nonlinear``. Returns the JSON record."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan, reqs = plan_requirements(plan)
    rec = result.to_json()
    files = []
    val = result.valuation
    for name, step in (("at_first", result.at_first), ("last_safe", result.last_safe)):
        if step is None:
            continue
        rows = sweep(ff.point_plan(plan, step.Mp_kg, step.point, reqs, val.per), out=out / f"{name}.csv",
                     fresh=True, invocation=invocation)
        rec[name]["replay_robustness"] = ff.quantile_value(rows, val.quantile)
        files.append(str(out / f"{name}.csv"))
    if result.nonlinear is not None:
        nl = dataclasses.replace(plan, sim=dataclasses.replace(plan.sim, plant="nonlinear"))
        rec["nonlinear"] = save_verification(result.nonlinear, nl, out / "nonlinear", invocation=invocation)
        files += rec["nonlinear"]["files"]
    rec["files"] = [*files, str(out / "verification.json")]
    (out / "verification.json").write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    return rec
