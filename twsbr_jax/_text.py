"""The command line's text (and a study file's values) made into the library's typed objects:
axes from the AXIS grammar (:func:`twsbr_jax.axes.parse_axis`), a :class:`~twsbr_jax.Space` of
the model's pytrees, :class:`~twsbr_jax.SimOptions` and a :class:`~twsbr_jax.SweepPlan`.

The command line and study files are its only users: the text grammar of sweeps is read here
and nowhere else; the rest of the library takes objects.
"""

from __future__ import annotations

from . import _uncertainty as uncertainty
from . import _validate as validate
from .axes import parse_axis
from .hardware import CHANNELS, Channels, Hardware
from .params import PlantParams
from .plan import SimOptions, Space, SweepPlan, plan_sweep
from .rollout import Scenario

_SCENARIO_FLAGS = ("theta0", "heading0", "offset_x", "offset_y")
_HARDWARE_FLAGS = ("torque_limit", "slew_limit", "motor_tau", "delay_steps")
_GROUPS = (("sensor_noise", "noise"), ("sensor_bias", "bias"), ("sensor_quantum", "quantum"))


def space_from_text(*, mp="3", disturbance="0", gain_axes=None, disturbance_start="10",
                    disturbance_duration="1", params=None, reference=None, reference_params=None,
                    sensor_noise=None, sensor_bias=None, sensor_quantum=None, **scalars) -> Space:
    """A :class:`Space` from the sweep flags' texts (``scalars``: ``theta0, heading0, offset_x,
    offset_y, torque_limit, slew_limit, motor_tau, delay_steps``, None where not given). Every
    given value becomes an axis, so it is a result column, as the flags always made it."""
    unknown = sorted(set(scalars) - set(_SCENARIO_FLAGS) - set(_HARDWARE_FLAGS))
    if unknown:
        raise TypeError(f"unknown keyword(s) {', '.join(unknown)}")
    fields = [f for f in PlantParams._fields if f != "Mp"]
    plant = {f: parse_axis(f, v) for f, v in uncertainty._named("parameter", params, fields).items()}
    plant = PlantParams(Mp=parse_axis("mp", mp, positive=True), **plant)
    path, _ = uncertainty.resolve_reference(reference)
    waypoints = "t" in path._fields
    what = f"parameter of the {type(path).__name__} reference"
    ref = uncertainty._named(what, reference_params, [] if waypoints else list(path._fields))
    path = path._replace(**{f: parse_axis(f"reference {f}", v) for f, v in ref.items()})
    groups = {}
    for group, field in _GROUPS:
        given = uncertainty._named(f"{group.replace('_', ' ')} channel", locals()[group], CHANNELS)
        groups[field] = Channels(**{ch: parse_axis(f"{group} {ch}", v) for ch, v in given.items()})
    hardware = Hardware(**{k: parse_axis(k, scalars[k]) for k in _HARDWARE_FLAGS
                           if scalars.get(k) is not None}, **groups)
    scenario = Scenario(
        trajectory=path, disturbance=parse_axis("disturbance", disturbance),
        disturbance_start=validate.non_negative("disturbance start", disturbance_start),
        disturbance_duration=validate.non_negative("disturbance duration", disturbance_duration),
        **{k: parse_axis(k, scalars[k]) for k in _SCENARIO_FLAGS if scalars.get(k) is not None})
    return Space(plant=plant, scenario=scenario, hardware=hardware,
                 gains={k: parse_axis(k, v) for k, v in dict(gain_axes or {}).items()})


def model_from_text(model) -> PlantParams:
    """The controllers' nominal plant from ``{"Mp": "5"}`` (Table 1 elsewhere)."""
    return uncertainty.parse_model(model)  # checked with the text as given


def plan_from_text(controller, *, gains=None, samples="1", seed="0", T="150", dt="0.001",
                   dtype="float64", plant="paper", model=None, **space) -> SweepPlan:
    """A :class:`SweepPlan` from a sweep's texts as the flags give them (``space``: the keywords
    of :func:`space_from_text`)."""
    sim = SimOptions(T=T, dt=dt, dtype=dtype, plant=plant)
    return plan_sweep(controller, space_from_text(**space), gains=gains, model=model_from_text(model),
                      samples=validate.count("samples", samples),
                      seed=validate.integer("seed", seed, minimum=0), sim=sim)
