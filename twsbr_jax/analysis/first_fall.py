"""The worst-case first falling mass under a box (docs/worst-cases.md): the lightest body mass
``Mp`` at which some point of a sweep's box makes the robot fall (or violate the requirements).

**Bisection** over ``Mp`` in ``[lo, hi]`` to ``tol`` kg, the verdict assumed monotone in the mass:
``hi`` is tried first (nothing falls there: no first falling mass), then ``lo`` (it falls: ``lo``
is the answer), then the midpoints. A design whose verdict need not be monotone (a gain schedule
over the mass) gives a **scan**: those masses are tried first, in increasing order, and the
bisection runs between the last that stands and the first that falls (above the last scanned
mass where none falls), so a fall at a scanned mass is never bisected past. At each mass the
plan's other axes form the box and the mass *falls* when

1. **a corner** of the box falls: every axis at one of its extremes (a range's ends, a set's
   smallest and largest value), all ``2^d`` corners where ``2^d <= corners`` (default 64, i.e.
   six axes), else ``corners`` distinct corners drawn with the search's seed (the record says how
   many of how many were tried); or
2. **a worst-case search** of the box (:func:`~twsbr_jax.worst_case`, CEM by default, within its
   budget) finds a violation. With ``stop_at_violation`` (the default) the search is skipped at a
   mass where a corner already falls.

The corners of a mass are **one batched evaluation** (every corner on each realisation, in chunks
of the search's compiled size, ``population x realisations`` rows): all of them are simulated and
counted in ``simulations`` and ``corners``, and the one reported with ``stop_at_violation`` is the
first falling corner in their order (the one a pass corner by corner, stopping at the first fall,
reported), else the worst.

**The value of a candidate** is the ``q``-quantile of its robustness over ``R`` sensor-noise
realisations (samples ``0 .. R-1`` of the plan's seed; the search's ``realisations`` and
``quantile``; a corner is valued the same way). The default is ``R = 16``, ``q = 0.5``: the
median. On one realisation a verdict is decided by a single draw: at Table 2's SMC's worst point
(77.46 kg on one draw) the fall came from that draw, and with every noise std at 2x the envelope's
the robot's 50 % fall mass is 76.0-76.2 kg (in the engine and in an independent simulator), about
1 kg lighter. The median over 16 draws is that 50 % point: a point falls when most of its
realisations fall (9 of 16 or more: where 8 fall, the mean of the two middle values, one fallen
near 0 and one standing near 1, is positive; the sampling error of a share from 16 draws is
about 0.12 at one half), so no one unlucky draw moves the verdict, and a replay of the point's
16 realisations reproduces it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from twsbr_jax.analysis.evaluator import Evaluator, plan_requirements
from twsbr_jax.analysis.inputs import fixed_plan, plan_inputs
from twsbr_jax.analysis.search import Objective
from twsbr_jax.analysis.worst import Search, worst_case
from twsbr_jax.core import validate
from twsbr_jax.sim.requirements import Requirements
from twsbr_jax.study.plan import SweepPlan

REALISATIONS = 16  # noise realisations per candidate (module docstring)
QUANTILE = 0.5  # the median over them
CORNERS = 64  # at most this many corners per mass (all of them up to six axes)
BUDGET = 4096  # simulations of the search at each mass (256 candidates of 16 realisations)


def default_search(budget: int = BUDGET, *, method: str = "cem", seed: int = 0) -> Search:
    """The search :func:`first_fall` uses by default: ``method`` within ``budget`` simulations,
    each candidate the median of 16 realisations, stopping at the first violation."""
    return Search(method=method, budget=budget, population=64, realisations=REALISATIONS,
                  quantile=QUANTILE, seed=seed, stop_at_violation=True)


class MassStep(NamedTuple):
    """One mass of the bisection: its verdict, the worst point found and what it cost."""

    Mp_kg: float
    falls: bool
    robustness: float  # the worst value found (corners and search), the q-quantile
    point: dict  # {column: value} of the box's axes where it was found
    found_by: str  # "corner" or "search"
    corners: int  # corners evaluated (all of the mass's, one batch)
    corner_robustness: float  # the worst corner's value
    search_robustness: float | None  # None where the search was skipped
    simulations: int
    wall_s: float

    def to_json(self) -> dict:
        return {k: _finite(v) for k, v in self._asdict().items()}


class FirstFall(NamedTuple):
    """The result of :func:`first_fall`."""

    first_falling_mass_kg: float | None  # None: nothing falls up to the range's top
    last_safe_mass_kg: float | None  # None: the range's bottom falls
    at_first: MassStep | None
    last_safe: MassStep | None
    steps: tuple[MassStep, ...]  # in the order they were computed
    mass_range: tuple[float, float]
    tol_kg: float
    realisations: int
    quantile: float | None
    method: str
    budget: int
    corners_total: int  # 2^d
    corners_tried: int  # per mass, at most
    simulations: int
    wall_s: float
    statement: str
    scanned: tuple[float, ...] = ()  # the scan's masses, tried before the bisection

    def to_json(self) -> dict:
        rec = {k: v for k, v in self._asdict().items() if k not in ("at_first", "last_safe", "steps")}
        rec["mass_range"] = list(self.mass_range)
        rec["scanned"] = list(self.scanned)
        for k in ("at_first", "last_safe"):
            step = getattr(self, k)
            rec[k] = None if step is None else step.to_json()
        rec["steps"] = [s.to_json() for s in self.steps]
        return rec


def _finite(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def bisect_mass(falls: Callable[[float], tuple[bool, object]], lo: float, hi: float, tol: float):
    """The first falling mass in ``[lo, hi]`` to ``tol`` of a predicate ``falls(mass) -> (bool,
    info)``, assumed monotone. Returns ``(first, info at first, last safe, its info, steps)``,
    ``steps`` a list of ``(mass, falls, info)``: ``first`` is ``None`` where ``hi`` does not fall,
    ``lo`` where ``lo`` falls (then no last safe mass)."""
    steps = []

    def at(m):
        f, info = falls(m)
        steps.append((m, f, info))
        return f, info

    f_hi, info_hi = at(hi)
    if not f_hi:
        return None, None, hi, info_hi, steps
    f_lo, info_lo = at(lo)
    if f_lo:
        return lo, info_lo, None, None, steps
    bad, safe = info_hi, info_lo
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        f, info = at(mid)
        if f:
            hi, bad = mid, info
        else:
            lo, safe = mid, info
    return hi, bad, lo, safe, steps


def at_mass(plan: SweepPlan, mass: float) -> SweepPlan:
    """``plan`` with the body mass ``Mp`` fixed at ``mass``."""
    space = plan.space
    return dataclasses.replace(plan, space=dataclasses.replace(space, plant=space.plant._replace(Mp=float(mass))))


def point_plan(plan: SweepPlan, mass: float, point: dict, requirements: Requirements = ("no-fall",),
               realisations: int = REALISATIONS) -> SweepPlan:
    """The sweep of ``point`` of the box at ``mass``: one grid point, ``realisations`` samples
    (noise realisations ``0 .. R-1``, those the verdict was valued on), replayable."""
    p = fixed_plan(at_mass(plan, mass), point, requirements)
    return dataclasses.replace(p, samples=validate.count("realisations", realisations))


def _extremes(plan: SweepPlan) -> list[tuple[str, tuple[float, float]]]:
    """Each searched axis's column and its two extremes (a range's ends, a set's min and max)."""
    dims = plan_inputs(plan).box()
    return [(d.column, (min(d.values), max(d.values)) if d.kind == "set" else (d.lo, d.hi)) for d in dims]


def corner_points(plan: SweepPlan, limit: int = CORNERS, seed: int = 0) -> tuple[list[dict], int]:
    """The corners of ``plan``'s box tried at each mass (all where ``2^d <= limit``, else
    ``limit`` distinct ones drawn with ``seed``) and how many it has."""
    ext = _extremes(plan)
    d = len(ext)
    total = 2 ** d
    if total <= limit:
        codes = list(range(total))
    else:
        rng = np.random.default_rng(seed)
        codes = sorted(int(c) for c in rng.choice(total, size=limit, replace=False)) if d < 63 else \
            sorted({int(x) for x in rng.integers(0, 2 ** 62, size=limit)})
    pts = [{col: ends[(c >> j) & 1] for j, (col, ends) in enumerate(ext)} for c in codes]
    return pts, total


def quantile_value(rows, q: float | None) -> float:
    """A point's value from its sweep rows: the ``q``-quantile of their robustness (sample 0's
    where ``q`` is None)."""
    r = rows["robustness"].to_numpy(float)
    if q is None:
        return float(r[0])
    return float(np.quantile(r, q))


class Valuation(NamedTuple):
    """How a candidate is valued: the ``quantile`` of its robustness over ``realisations`` noise
    realisations (samples ``0 .. R-1``; ``quantile`` None: sample 0's alone)."""

    realisations: int = REALISATIONS
    quantile: float | None = QUANTILE

    @property
    def per(self) -> int:
        """Simulations a candidate costs."""
        return self.realisations if self.quantile is not None else 1


def valuation_of(search: Search) -> Valuation:
    """The valuation a search values its candidates by (a corner is valued the same way)."""
    return Valuation(search.realisations, search.quantile)


def corner_values(plan: SweepPlan, mass: float, corners: list[dict], valuation: Valuation,
                  chunk: int = 1024) -> np.ndarray:
    """Each corner's value at ``mass`` (``plan`` with its requirements): one batched evaluation of
    every corner on each of the valuation's realisations (``chunk`` rows a program call; the
    worst-case search's size, ``population x realisations``, shares its compiled program)."""
    at = at_mass(plan, mass)
    inputs = plan_inputs(at)
    box = inputs.box()
    ob = Objective(Evaluator(at, inputs.fixed, box),
                   box, Search(method="random", budget=max(len(corners) * valuation.per, valuation.realisations),
                               population=max(1, chunk // valuation.realisations),
                               realisations=valuation.realisations, quantile=valuation.quantile))
    values = {d.column: np.asarray([pt[d.column] for pt in corners], float) for d in box}
    return np.asarray(ob.evaluate_values(len(corners), values), float)


def _corners_at(plan, mass, valuation: Valuation, search: Search, corners: list[dict],
                memo: dict | None = None) -> tuple[float, dict, int, int]:
    """The worst corner at ``mass``: its value and point, the corners evaluated and simulations.
    Every corner is evaluated in one batch; with ``stop_at_violation`` the first falling corner
    (in ``corners``' order) is the one reported, as a one-by-one pass stopping there found it.
    ``memo`` (a dict, shared by calls on one plan): values already computed at this mass, for
    these corners and this valuation, are reused at no simulation."""
    key = (float(mass), valuation, tuple(tuple(sorted(pt.items())) for pt in corners))
    if memo is not None and key in memo:
        v, sims = memo[key], 0
    else:
        v = corner_values(plan, mass, corners, valuation, search.population * valuation.realisations)
        sims = len(corners) * valuation.per
        if memo is not None:
            memo[key] = v
    fallen = np.flatnonzero(v < 0)
    i = int(fallen[0]) if search.stop_at_violation and len(fallen) else int(np.argmin(v))
    return float(v[i]), corners[i], len(corners), sims


def mass_step(plan: SweepPlan, mass: float, search: Search, corners: list[dict],
              valuation: Valuation | None = None, *, corner_memo: dict | None = None) -> MassStep:
    """The verdict at ``mass`` against the plan's requirements: the corners (one batch), then
    (unless a corner fell and the search stops at a violation) the search of the box. Every
    candidate is valued by ``valuation`` (default the search's own); where it differs from the
    search's (the gradient method follows one realisation) the search's worst point is valued by
    it afterwards, at ``valuation.per`` more simulations. ``corner_memo``: see :func:`first_fall`."""
    t0 = time.perf_counter()
    plan, _ = plan_requirements(plan)
    own = valuation_of(search)
    valuation = own if valuation is None else valuation
    c_val, c_pt, tried, sims = _corners_at(plan, mass, valuation, search, corners, corner_memo)
    s_val = None
    value, point, by = c_val, c_pt, "corner"
    if not (c_val < 0 and search.stop_at_violation):
        r = worst_case(at_mass(plan, mass), search)
        sims += r.simulations
        s_val = r.robustness
        if valuation != own:
            s_val = float(corner_values(plan, mass, [r.point], valuation, valuation.per)[0])
            sims += valuation.per
        if s_val < c_val:
            value, point, by = s_val, r.point, "search"
    return MassStep(float(mass), bool(value < 0), float(value), dict(point), by, tried, float(c_val),
                    None if s_val is None else float(s_val), sims, time.perf_counter() - t0)


def mass_bounds(mass_range) -> tuple[float, float]:
    """``(LO, HI)`` checked: two positive masses [kg], ``LO < HI``."""
    try:
        lo, hi = (validate.positive("mass", m) for m in mass_range)
    except (TypeError, ValueError) as e:
        raise ValueError(f"the mass range must be two positive masses LO, HI [kg]: {e}") from None
    if not lo < hi:
        raise ValueError(f"the mass range [{lo:g}, {hi:g}] kg is empty or reversed")
    return lo, hi


def check(plan: SweepPlan, mass_range, tol, search: Search, corners) -> tuple[float, float, float, int]:
    """Every value of :func:`first_fall` checked before anything is computed."""
    if not isinstance(plan, SweepPlan):
        raise ValueError(f"plan must be a twsbr_jax.SweepPlan, got {type(plan).__name__}")
    if not isinstance(search, Search):
        raise ValueError(f"search must be a twsbr_jax.Search, got {type(search).__name__}")
    lo, hi = mass_bounds(mass_range)
    tol = validate.positive("mass tolerance", tol)
    corners = validate.count("corners", corners)
    if search.method == "gradient" and search.quantile is not None:
        raise ValueError("the gradient method follows one noise realisation; a quantile over "
                         "realisations needs method cem or random")
    if any(col == "Mp_kg" for col, _ in _extremes(plan)):
        raise ValueError("the body mass is what first-fall bisects (the mass range); do not give "
                         "it as an axis of the box")
    return lo, hi, tol, corners


def scan_masses(scan, lo: float, hi: float) -> tuple[float, ...]:
    """A first fall's ``scan``: distinct finite masses in ``[lo, hi]``, sorted (``ValueError``
    naming the first bad one)."""
    out = []
    for m in scan:
        m = validate.finite("scan mass", m)
        if not lo <= m <= hi:
            raise ValueError(f"scan mass {m:g} kg lies outside the mass range [{lo:g}, {hi:g}] kg")
        out.append(m)
    return tuple(sorted(set(out)))


def first_fall(plan: SweepPlan, mass_range: tuple[float, float] = (0.5, 100.0), *, tol: float = 0.25,
               search: Search | None = None, corners: int = CORNERS, valuation: Valuation | None = None,
               progress: Callable[[MassStep], None] | None = None, corner_memo: dict | None = None,
               scan=()) -> FirstFall:
    """The worst-case first falling mass of ``plan``'s box over ``mass_range`` (kg, to ``tol``;
    module docstring): at each mass the box's corners (at most ``corners``) and ``search``
    (default :func:`default_search`: CEM, 4,096 simulations, the median of 16 realisations),
    against the plan's requirements (no-fall where it has none), every candidate valued by
    ``valuation`` (default the search's own: :func:`mass_step`). ``progress`` is called with each
    step. ``corner_memo``: a dict shared between bisections of one plan (each method of
    :func:`~twsbr_jax.verify_design`): the corners' values at a mass one of them computed are
    reused by the others (the same corners, valuation and mass give the same values), at no
    simulation. ``scan``: masses tried before the bisection (module docstring), each once. Every
    value is checked before anything is compiled."""
    search = default_search() if search is None else search
    lo, hi, tol, limit = check(plan, mass_range, tol, search, corners)
    grid = scan_masses(scan, lo, hi)
    plan, _ = plan_requirements(plan)
    pts, total = corner_points(plan, limit, search.seed)
    t0 = time.perf_counter()
    done: dict[float, MassStep] = {}  # each mass's step, in the order computed (a scanned mass is not redone)

    def falls(mass):
        if mass not in done:
            done[mass] = mass_step(plan, mass, search, pts, valuation, corner_memo=corner_memo)
            if progress is not None:
                progress(done[mass])
        return done[mass].falls, done[mass]

    b_lo, b_hi = lo, hi
    for m in grid:  # the scan: up to its first fall
        if falls(m)[0]:
            b_hi = m
            break
        b_lo = m
    first, bad, last, safe, _ = bisect_mass(falls, b_lo, b_hi, tol)
    steps = tuple(done.values())
    sims = sum(s.simulations for s in steps)
    val = valuation_of(search) if valuation is None else valuation
    per = f"the {val.quantile:g}-quantile over {val.realisations} realisations" \
        if val.quantile is not None else "one noise realisation"
    if first is None:
        statement = f"nothing falls up to {hi:g} kg ({len(pts)} of {total} corners and {search.method}, {per})"
    elif last is None:
        statement = f"the lightest mass, {lo:g} kg, already falls ({per})"
    else:
        statement = (f"first falling mass {first:.4g} kg (last safe {last:.4g} kg, to {tol:g} kg): "
                     f"{len(pts)} of {total} corners and {search.method} at each mass, {per}")
    if grid:
        statement += f"; {len(grid)} masses scanned first ({grid[0]:g}-{grid[-1]:g} kg)"
    return FirstFall(first, last, bad, safe, steps, (lo, hi), tol, val.realisations, val.quantile,
                     search.method, search.budget, total, len(pts), sims, time.perf_counter() - t0,
                     statement, grid)
