"""The uncertainty box of a robust tuning (:class:`~twsbr_jax.tuning.plan.Robust`) as the
worst-case search takes it: the box's space with its mass axis cut at ``M``, the sweep plan of
the box at given gains (:func:`box_plan`), and the checks of both, made before anything is
compiled (:func:`check_robust`)."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, cast

from twsbr_jax.analysis.evaluator import Evaluator
from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.study.box import Dim
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.study.sweep import plan_sweep
from twsbr_jax.tuning.plan import Robust, TunePlan
from twsbr_jax.tuning.samples import sample_axis


def box_space(robust: Robust):
    """The box's :class:`~twsbr_jax.Space`, its ``Mp`` axis cut to ``[lo, M]`` where ``mass`` is
    given (``M`` in ``(lo, hi]`` of the axis, else a ``ValueError``)."""
    box = robust.box
    if robust.mass is None:
        return box
    ax = sample_axis("mp", box.plant.Mp, positive=True)
    lo, hi = getattr(ax, "lo", None), getattr(ax, "hi", None)
    if lo is None or hi is None or ax.fixed:
        raise ValueError(f"robust: the box's Mp must be a range (e.g. uniform:0.5:100) to be cut at "
                         f"M = {robust.mass:g} kg, got {ax.text()!r}")
    if not lo < robust.mass <= hi:
        raise ValueError(f"robust: the required mass M = {robust.mass:g} kg is outside the box's mass "
                         f"axis [{lo:g}, {hi:g}] kg")
    return dataclasses.replace(box, plant=box.plant._replace(Mp=dataclasses.replace(cast(Any, ax), hi=robust.mass)))


def box_plan(plan: TunePlan, gains: Any) -> SweepPlan:
    """The sweep plan of the box at ``gains``: one sample (a candidate's noise is that of sample
    index 0 of the tuning's seed, further realisations the next indices), the requirements of
    the robust tuning, the tuning's horizon, period, plant and nominal model."""
    r = plan.robust
    if r is None:
        raise ValueError("box_plan: the tuning plan has no robust part")
    return plan_sweep(plan.controller, box_space(r), gains=gains, model=plan.model, samples=1,
                      seed=plan.seed, sim=plan.sim, requirements=r.requirements, linear=False)


class Box(NamedTuple):
    """A robust tuning's box, checked: its sweep plan at the initial gains, the searched dims,
    the fixed columns and the evaluator of its rows."""

    plan: SweepPlan
    dims: list[Dim]
    fixed: dict
    evaluator: Evaluator


def check_robust(plan: TunePlan, *, build: bool = False) -> Box | None:
    """Every check of the robust part of ``plan`` (the box non-empty and not reversed, ``M``
    in the mass axis, the requirements within the horizon); ``build``: also the
    :class:`Box` (its evaluator prepares the box's program settings)."""
    if plan.robust is None:
        return None
    bp = box_plan(plan, plan.initial)
    inputs = plan_inputs(bp)
    dims = inputs.box()
    return Box(bp, dims, inputs.fixed, Evaluator(bp, inputs.fixed, dims)) if build else None
