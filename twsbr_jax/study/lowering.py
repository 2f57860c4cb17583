"""A :class:`~twsbr_jax.study.plan.SweepPlan` lowered to what a sweep computes from: its axes
parsed and range-checked, one per result column, the uncertainty axes with their specs, the
reference path, the controllers' nominal plant and the plan's base gains.

:func:`~twsbr_jax.plan_sweep` lowers its plan once and the plan carries the result
(:attr:`SweepPlan.lowered`); :func:`parse_plan` returns it, and lowers (once per plan object) a
plan that was built otherwise (:meth:`SweepPlan.from_dict`, ``dataclasses.replace``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from twsbr_jax.control import CONTROLLERS, Controller
from twsbr_jax.control.gainsets import builtin_gains
from twsbr_jax.core import validate
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.reference import Figure8
from twsbr_jax.sim.requirements import parse_requirements
from twsbr_jax.sim.rollout import Scenario
from twsbr_jax.study import uncertainty
from twsbr_jax.study.axes import Axis, is_axis, parse_axis
from twsbr_jax.study.plan import HARDWARE_AXES, PULSE_AXES, SCENARIO_AXES, GainSet, SweepPlan, differs

#: The gain sets of LQR designed when the sweep runs (by Riccati): no values before.
DESIGNED = ("nominal", "scheduled")


class LoweredPlan(NamedTuple):
    """A plan's axes, parsed and range-checked: ``mp``, ``disturbance``, ``gains`` (name ->
    axis), ``names`` (every sweepable gain name, :func:`gain_axis_names`), ``axes`` (the
    uncertainty axes, ``(spec, axis)``), ``columns`` (every result column of an axis -> its axis,
    in the table's order), the reference ``path`` and its fingerprint ``path_text``, the
    controllers' ``nominal`` plant, ``model_given`` (a nominal plant other than Table 1's), the
    ``base`` scenario (the fixed leaves without a column), ``gain_values`` (the base gains:
    None for LQR's ``nominal`` and ``scheduled``, designed when the sweep runs), ``checks``
    (the drawn columns whose values need a range check: ``TableLayout.checks``) and the plan's
    ``requirements`` parsed (:class:`~twsbr_jax.sim.requirements.Requirement`)."""

    mp: Axis
    disturbance: Axis
    gains: dict
    names: dict
    axes: list
    columns: dict
    path: Any
    path_text: str
    nominal: PlantParams
    model_given: bool
    base: Scenario
    gain_values: Any
    checks: tuple
    requirements: tuple


def gain_axis_names(ctrl: Controller) -> dict[str, tuple[str, int | None]]:
    """Sweepable gain names -> (gains field, index): a scalar field by its name, entry ``i`` of a
    vector field as ``NAME{i+1}`` (``c1``, ``eta2``). LQR: ``k_scale``, a factor on ``K``."""
    if ctrl is CONTROLLERS["lqr"]:
        return {"k_scale": ("K", None)}
    base = ctrl.default_gains()
    names: dict[str, tuple[str, int | None]] = {}
    for f in base._fields:
        shape = np.shape(getattr(base, f))
        if shape == ():
            names[f] = (f, None)
        elif len(shape) == 1:
            for i in range(shape[0]):
                names[f"{f}{i + 1}"] = (f, i)
    return names


def is_designed(ctrl: Controller, gains: GainSet) -> bool:
    """Whether ``gains`` are LQR's designed ones (``nominal``, ``scheduled``: no values yet)."""
    return ctrl is CONTROLLERS["lqr"] and gains.values is None and gains.name in DESIGNED


def gain_values(ctrl: Controller, gains: GainSet):
    """The base gains of a plan's gain set: its values, a built-in set's, or None (designed)."""
    if is_designed(ctrl, gains):
        return None
    return gains.values if gains.values is not None else builtin_gains(ctrl, gains.name)


def lower_space(space) -> dict:
    """The sweep's axes from a :class:`~twsbr_jax.study.plan.Space`: ``mp``, ``disturbance``, the gain
    axes and the uncertainty keywords of ``_uncertainty.parse`` (axis objects where a leaf is
    given: an axis, or a number other than its default), and the fixed leaves without a column."""
    plant, scen, hw = space.plant, space.scenario, space.hardware_
    default_plant, default_scen, default_hw = PlantParams(), Scenario(), type(hw)()
    params = {f: getattr(plant, f) for f in PlantParams._fields
              if f != "Mp" and differs(getattr(plant, f), getattr(default_plant, f))}
    given = {f: getattr(scen, f) for f in SCENARIO_AXES[1:]
             if differs(getattr(scen, f), getattr(default_scen, f))}
    pulse = {f: getattr(scen, f) for f in PULSE_AXES if is_axis(getattr(scen, f))}
    given.update(pulse)
    signal = scen.disturbance_signal
    if signal is not None:
        given["signal"] = signal
    given.update({f: getattr(hw, f) for f in HARDWARE_AXES
                  if differs(getattr(hw, f), getattr(default_hw, f))})
    for group, field in (("sensor_noise", "noise"), ("sensor_bias", "bias"), ("sensor_quantum", "quantum")):
        channels = getattr(hw, field)
        given[group] = {ch: v for ch, v in channels._asdict().items() if differs(v, 0.0)}
    traj = scen.trajectory
    ref_params = {}
    if "t" not in traj._fields:
        default_traj = type(traj)()
        ref_params = {f: getattr(traj, f) for f in traj._fields
                      if differs(getattr(traj, f), getattr(default_traj, f))}
        traj = default_traj
    base = scen._replace(trajectory=traj, disturbance=0.0, theta0=0.0, heading0=0.0, offset_x=0.0,
                         offset_y=0.0, hardware=default_hw,
                         disturbance_signal=None if signal is None else signal.template(),
                         **{f: getattr(default_scen, f) for f in pulse})
    # the default path is the reference not given (its fingerprint text "figure8", as before)
    default_path = type(traj) is Figure8 and traj == Figure8() and not ref_params
    return dict(mp=plant.Mp, disturbance=scen.disturbance, gain_axes=dict(space.gains), params=params,
                reference=None if default_path else traj, reference_params=ref_params, base=base, **given)


def range_checks(axes: list, columns: dict) -> tuple:
    """The drawn columns whose axis can draw a value out of its range (a normal axis: a mass or
    a radius can come out negative): ``(column, axis text, spec)``, a spec None for the body mass."""
    specs = {spec.column: spec for spec, _ in axes}
    out = []
    for column, ax in columns.items():
        if not ax.random:
            continue
        lo = ax.support()[0]
        if column == "Mp_kg":
            if lo <= 0:
                out.append((column, ax.text(), None))
        elif column in specs:
            spec = specs[column]
            if lo < spec.lower or (spec.strict and lo <= spec.lower):
                out.append((column, ax.text(), spec))
    return tuple(out)


def lower_plan(plan: SweepPlan, values: Any = None, requirements: tuple | None = None) -> LoweredPlan:
    """The :class:`LoweredPlan` of ``plan``, every value checked (:func:`parse_plan` returns the
    one a plan carries). ``values``, ``requirements``: the base gains and the parsed requirements
    where the caller has them (:func:`gain_values`, ``parse_requirements`` otherwise)."""
    ctrl = plan.controller
    low = lower_space(plan.space)
    base = low.pop("base")
    validate.non_negative("disturbance start", base.disturbance_start)
    validate.non_negative("disturbance duration", base.disturbance_duration)
    validate.positive("theta_fall", base.theta_fall)
    validate.positive("divergence_bound", base.divergence_bound)
    mp_ax = parse_axis("mp", low.pop("mp"), positive=True)
    d_ax = parse_axis("disturbance", low.pop("disturbance"))
    names_all = gain_axis_names(ctrl)
    gain_axes = low.pop("gain_axes")
    unknown = sorted(set(gain_axes) - set(names_all))
    if unknown:
        raise ValueError(f"unknown gain axis {', '.join(unknown)} for {ctrl.name}; "
                         f"choose from {', '.join(names_all)}")
    g_axes = {k: parse_axis(k, v) for k, v in gain_axes.items()}
    model = {f: v for f, v in plan.model._asdict().items() if v != getattr(PlantParams(), f)}
    path, path_text, axes, nominal = uncertainty.parse(model=model, **low)
    signal = uncertainty.signal_of(axes)
    if signal is not None:
        signal.check(plan.sim.T, plan.sim.dt)
    columns = {"Mp_kg": mp_ax, "disturbance_Nm": d_ax, **g_axes, **{spec.column: ax for spec, ax in axes}}
    if values is None:
        values = gain_values(ctrl, plan.gains)
    if requirements is None:
        requirements = parse_requirements(plan.requirements, plan.sim.T)
    return LoweredPlan(mp_ax, d_ax, g_axes, names_all, axes, columns, path, path_text, nominal,
                       bool(model), base, values, range_checks(axes, columns), tuple(requirements))


def parse_plan(plan: SweepPlan) -> LoweredPlan:
    """The lowered form of ``plan``: the one it carries (:func:`~twsbr_jax.plan_sweep` lowers
    its plan once), else lowered here and kept on the plan (a plan built otherwise)."""
    if plan.lowered is None:
        plan.keep_lowered(lower_plan(plan))
    return plan.lowered


def plan_axes(plan: SweepPlan) -> dict[str, Axis]:
    """Every result column of an axis of ``plan`` -> its axis (a fixed value is ``Values(x)``),
    in the table's order, without building the table."""
    return parse_plan(plan).columns
