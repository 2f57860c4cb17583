"""Robustness margins: the largest scale of a sweep's box whose worst case found still meets the
plan's requirements (docs/model.md §13), by doubling and bisection over
:func:`~twsbr_jax.analysis.worst.worst_case` searches of the scaled box; a box of one continuous
axis with the ``auto`` method by a grid and bisection of the axis itself (:func:`_one_axis`)."""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from twsbr_jax.analysis.evaluator import Evaluator, plan_requirements
from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.analysis.search import Objective
from twsbr_jax.analysis.worst import Search, WorstCase, worst_case
from twsbr_jax.core import validate
from twsbr_jax.study.box import Dim
from twsbr_jax.study.plan import SweepPlan


class Margin(NamedTuple):
    """The result of :func:`margin`."""

    margin: float  # k*: the largest scale of the box whose worst case found meets the requirements
    bounded: bool  # False: no violation up to k_max (the margin is at least k_max)
    point: dict | None  # the worst point at the smallest violating scale found (None if unbounded)
    per_axis: dict  # {column: k*} with only that axis scaled
    simulations: int
    steps: list  # [(k, robustness)] of the bisection

    def to_json(self) -> dict:
        return {"margin": self.margin, "bounded": self.bounded, "point": self.point,
                "per_axis": self.per_axis, "simulations": self.simulations,
                "steps": [[k, r] for k, r in self.steps]}


class Bisection(NamedTuple):
    """A scale search's outcome: ``k`` the largest scale found to meet, ``hi`` the smallest found
    to violate (None: none up to ``k_max``) and its worst ``point``, the simulations spent and
    each step's ``(k, robustness)``."""

    k: float
    hi: float | None
    point: dict | None
    sims: int
    steps: list


class _ScaledBox(NamedTuple):
    """The worst case of ``dims`` with the dims ``which`` scaled by ``k``, the others at their
    centres; each search appended to ``steps``."""

    plan: SweepPlan
    search: Search
    dims: list[Dim]
    which: set
    steps: list

    def worst(self, k: float) -> WorstCase:
        box = [d.scaled(k) if i in self.which else d.centred() for i, d in enumerate(self.dims)]
        r = worst_case(self.plan, self.search, dims=box)
        self.steps.append((float(k), r.robustness, r.simulations))
        return r


def _bisect(box: _ScaledBox, k_max: float, tol: float, known=None) -> Bisection:
    """k* over the box's scaled dims: doubling from 1, then bisection. ``known``: ``(k,
    point)``, a violation already found at scale ``k`` (a one-axis box's, which the joint box
    holds): the search goes no higher."""
    def done(k, hi, point):
        return Bisection(k, hi, point, sum(s for _, _, s in box.steps), [(k_, r) for k_, r, _ in box.steps])

    top = k_max if known is None else min(k_max, known[0])
    lo, hi, point = 0.0, None, None
    k = 1.0
    while hi is None:
        k = min(k, top)
        if known is not None and k >= known[0]:
            hi, point = known
            break
        r = box.worst(k)
        if r.violated:
            hi, point = k, r.point
            break
        lo = k
        if k >= top:
            return done(k_max, None, None)
        k *= 2.0
    while (hi - lo) > tol * hi:
        mid = 0.5 * (lo + hi)
        r = box.worst(mid)
        if r.violated:
            hi, point = mid, r.point
        else:
            lo = mid
    return done(lo, hi, point)


def _ends(d: Dim, s: np.ndarray) -> np.ndarray:
    """The values of the axis ``d`` at signed scales ``s``: the lower end of ``d.scaled(-s)`` where
    ``s < 0``, the upper end of ``d.scaled(s)`` elsewhere (the box at ``k`` is ``|s| <= k``)."""
    return np.asarray([d.scaled(-x).lo if x < 0 else d.scaled(x).hi for x in s], float)


def _one_axis(plan: SweepPlan, search: Search, d: Dim, k_max: float, tol: float) -> Bisection:
    """k* of a box of the one continuous axis ``d``: the scaled box at ``k`` is the points at
    signed scales ``|s| <= k`` (:func:`_ends`), and its worst point need not be an end (the
    robustness need not be monotone along the axis). Doubling from ``k = 1``, each step values a
    grid of ``population`` points (one generation: half a side) spread evenly over the scales it
    adds to each side; at the first step where some grid point violates, each side's bracket
    (its last meeting grid point below its first violating one) is bisected, one point a side a
    generation, to ``tol`` relative of the smallest violating scale. k* is the smallest side's
    bracket's lower end; the grid is the check that nothing violates nearer the centre (as a
    search's candidates are, at the grid's resolution)."""
    ob = Objective(Evaluator(plan, plan_inputs(plan).fixed, [d.scaled(k_max)]), [d], search)
    steps: list = []

    def value(s: np.ndarray) -> np.ndarray:
        return ob.evaluate_values(len(s), {d.column: _ends(d, s)})

    m = max(1, search.population // 2)
    lo, hi = [0.0, 0.0], [math.inf, math.inf]  # each side's (meeting, violating) scales, -: 0, +: 1
    k_prev, k = 0.0, 1.0
    while min(hi) == math.inf:
        k = min(k, k_max)
        grid = np.linspace(k_prev, k, m + 1)[1:]
        r = value(np.concatenate([-grid, grid])).reshape(2, m)
        steps.append((float(k), float(r.min())))
        for side in range(2):
            bad = np.nonzero(r[side] < 0)[0]
            lo[side] = float(grid[bad[0] - 1]) if len(bad) and bad[0] > 0 else (k_prev if len(bad) else float(k))
            hi[side] = float(grid[bad[0]]) if len(bad) else math.inf
        if min(hi) == math.inf and k >= k_max:
            return Bisection(k_max, None, None, ob.simulations, steps)
        k_prev, k = k, 2.0 * k

    while True:
        top = min(hi)
        sides = [i for i in range(2) if hi[i] < math.inf and lo[i] < top and hi[i] - lo[i] > tol * top]
        if not sides:
            break
        mid = np.asarray([0.5 * (lo[i] + hi[i]) for i in sides])
        r = value(np.asarray([-mid[j] if i == 0 else mid[j] for j, i in enumerate(sides)]))
        for j, i in enumerate(sides):
            steps.append((float(mid[j]), float(r[j])))
            lo[i], hi[i] = (lo[i], float(mid[j])) if r[j] < 0 else (float(mid[j]), hi[i])
    h = min(hi)
    side = hi.index(h)
    point = {d.column: float(_ends(d, np.asarray([-h if side == 0 else h]))[0])}
    return Bisection(min(lo), h, point, ob.simulations, steps)


def margin(plan: SweepPlan, search: Search | None = None, *, k_max: float = 100.0, tol: float = 1e-3,
           per_axis: bool = True) -> Margin:
    """The robustness margin of ``plan``'s box: each axis's range about its centre scaled by
    ``k`` (log axes in log space, a normal axis's std; clipped to the physical domain), ``k*``
    the largest whose worst case found (:func:`~twsbr_jax.analysis.worst.worst_case` with
    ``search``, stopping at the first violation) meets the plan's requirements
    (``plan.requirements``; ``no-fall`` where it has none), by doubling from ``k = 1`` up to
    ``k_max`` and bisection to ``tol`` relative. ``per_axis``: the same with only one axis
    scaled (the others at their centres), computed first: the joint box at ``k`` holds each
    one-axis box at ``k``, so the joint search starts below the smallest scale a one-axis search
    found violated (and k* never exceeds a per-axis margin). A box of one continuous axis with
    ``search.method == "auto"`` is valued by a grid of the axis and bisection instead of a search
    at each scale (:func:`_one_axis`: a few generations where searches spend their budget at every
    meeting scale); its ``steps`` are each grid's ``(k, worst)`` and each bisection point's
    ``(|s|, robustness)``. A nominal point (every axis at its centre) that already violates is a
    ``ValueError`` after its run."""
    search = dataclasses.replace(Search() if search is None else search, stop_at_violation=True)
    k_max = validate.positive("k_max", k_max)
    if k_max < 1:
        raise ValueError(f"k_max must be at least 1, got {k_max!r}")
    tol = validate.positive("tol", tol)
    plan, _ = plan_requirements(plan)
    dims = plan_inputs(plan).box()
    nominal = worst_case(plan, dataclasses.replace(search, method="random", budget=1),
                         dims=[d.centred() for d in dims])
    if nominal.violated:
        raise ValueError(f"the nominal point {nominal.point} already violates the requirements "
                         f"(robustness {nominal.robustness:.4g}): there is no margin")
    sims = nominal.simulations
    axes, known = {}, None
    if per_axis and len(dims) > 1:  # first: the joint box holds every one-axis box
        for i, d in enumerate(dims):
            r = _bisect(_ScaledBox(plan, search, dims, {i}, []), k_max, tol)
            axes[d.column] = r.k
            sims += r.sims
            if r.hi is not None and (known is None or r.hi < known[0]):
                known = (r.hi, r.point)
    if len(dims) == 1 and dims[0].kind != "set" and search.method == "auto":
        r = _one_axis(plan, search, dims[0], k_max, tol)
    else:
        r = _bisect(_ScaledBox(plan, search, dims, set(range(len(dims))), []), k_max, tol, known)
    sims += r.sims
    if per_axis and len(dims) == 1:
        axes[dims[0].column] = r.k
    return Margin(r.k, r.hi is not None, r.point, axes, sims, r.steps)
