"""The command line's text (and a study file's values) made into the library's typed objects:
axes from the AXIS grammar (:func:`twsbr_jax.study.axes.parse_axis`), a :class:`~twsbr_jax.Space` of
the model's pytrees, :class:`~twsbr_jax.SimOptions` and a :class:`~twsbr_jax.SweepPlan`.

The command line and study files are its only users: the text grammar of sweeps is read here
and nowhere else; the rest of the library takes objects.

It is built of one converter per flag (:data:`CONVERTERS`, and :func:`gain_axis`,
:func:`model_value` for the entries of ``--gain`` and ``--model``), each of one value, and of
:func:`assemble_space`, which puts converted values together. The flags' path
(:func:`plan_from_text`) runs them all at once; a study file runs each on its own, so that an
error is that key's (``twsbr_jax.cli.study``).
"""

from __future__ import annotations

from typing import Any

from twsbr_jax.control import resolve_controller
from twsbr_jax.core import validate
from twsbr_jax.model.hardware import Channels, Hardware
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.plant import check_plant
from twsbr_jax.sim.rollout import Scenario
from twsbr_jax.study import uncertainty
from twsbr_jax.study.axes import parse_axis
from twsbr_jax.study.lowering import gain_axis_names
from twsbr_jax.study.plan import SimOptions, Space, SweepPlan, check_samples, check_seed
from twsbr_jax.study.planning import plan_sweep
from twsbr_jax.study.signals import CHANNELS, SignalAxis, parse_signal

_SCENARIO_FLAGS = ("theta0", "heading0", "offset_x", "offset_y")
_HARDWARE_FLAGS = ("torque_limit", "slew_limit", "motor_tau", "delay_steps")
#: The sensor flags and the :class:`Hardware` field of each.
GROUPS = (("sensor_noise", "noise"), ("sensor_bias", "bias"), ("sensor_quantum", "quantum"))


def uncertainty_axis(keyword: str, text, *, name: str | None = None, reference=None):
    """One uncertainty axis (``keyword`` of ``_uncertainty.parse_axes``: ``torque_limit``,
    ``theta0``, ...; with ``name`` an entry of a table keyword: ``params``, ``sensor_noise``,
    ``reference_params`` of the path ``reference``), parsed and range-checked as the sweep
    checks it; an unknown ``name`` is an error."""
    value = text if name is None else {name: text}
    (_, axis), = uncertainty.parse_axes({keyword: value}, reference=reference)
    return axis


def gain_axis(controller, name: str, text):
    """The axis of gain ``name`` of ``controller`` (an unknown name is an error)."""
    ctrl = resolve_controller(controller)
    names = gain_axis_names(ctrl)
    if name not in names:
        raise ValueError(f"unknown gain axis {name} for {ctrl.name}; choose from {', '.join(names)}")
    return parse_axis(name, text)


def model_value(field: str, text) -> float:
    """Parameter ``field`` of the controllers' nominal model, checked with the text as given."""
    return getattr(uncertainty.parse_model({field: text}), field)


def pulse_timing(keyword: str, text):
    """The pulse's start or length: a number (no column, as it always was) or, where the text
    is an AXIS other than one value (``5:15:3``, ``uniform:5:15``), that axis (a column)."""
    t = str(text).strip()
    if ":" not in t and "," not in t:
        return validate.non_negative(keyword.replace("_", " "), t)
    return uncertainty_axis(keyword, t)


def signal_axis(channel: str, text) -> SignalAxis:
    """The signal axis of ``--signal CHANNEL=SIGNAL`` (:func:`~twsbr_jax.study.signals.parse_signal`)."""
    if channel not in CHANNELS:
        raise ValueError(f"--signal: unknown channel {channel!r}; choose from {', '.join(CHANNELS)}")
    return parse_signal(f"signal {channel}", text)


#: One converter per single-valued flag of a sweep (its ``dest``): text -> its typed value.
CONVERTERS = {
    "mp": lambda t: parse_axis("mp", t, positive=True),
    "disturbance": lambda t: parse_axis("disturbance", t),
    "disturbance_start": lambda t: pulse_timing("disturbance_start", t),
    "disturbance_duration": lambda t: pulse_timing("disturbance_duration", t),
    "samples": check_samples,
    "seed": check_seed,
    "T": lambda t: validate.positive("T", t),
    "dt": lambda t: validate.positive("dt", t),
    "dtype": lambda t: validate.dtype_name(validate.dtype(t)),
    "plant": check_plant,
    "reference": lambda t: uncertainty.resolve_reference(t)[0],
    **{k: (lambda k: lambda t: uncertainty_axis(k, t))(k)
       for k in _HARDWARE_FLAGS + _SCENARIO_FLAGS},
}


def assemble_space(*, mp, disturbance, disturbance_start=10.0, disturbance_duration=1.0,
                   gain_axes=None, params=None, reference=None, reference_params=None,
                   sensor_noise=None, sensor_bias=None, sensor_quantum=None, **scalars) -> Space:
    """A :class:`Space` from converted values: axes, numbers, the reference path object (None:
    the default figure8) and tables of axes. Every given value becomes an axis, so it is a result
    column, as the flags always made it. ``signal`` (among ``scalars``): a
    :class:`~twsbr_jax.study.signals.SignalAxis`, the scenario's ``disturbance_signal``."""
    signal = scalars.pop("signal", None)
    unknown = sorted(set(scalars) - set(_SCENARIO_FLAGS) - set(_HARDWARE_FLAGS))
    if unknown:
        raise TypeError(f"unknown keyword(s) {', '.join(unknown)}")
    path = uncertainty.resolve_reference(reference)[0]
    given = {"sensor_noise": sensor_noise, "sensor_bias": sensor_bias, "sensor_quantum": sensor_quantum}
    groups: dict[str, Any] = {field: Channels(**dict(given[group] or {})) for group, field in GROUPS}
    hardware = Hardware(**{k: scalars[k] for k in _HARDWARE_FLAGS if scalars.get(k) is not None},
                        **groups)
    scenario = Scenario(
        trajectory=path._replace(**dict(reference_params or {})), disturbance=disturbance,
        disturbance_start=disturbance_start, disturbance_duration=disturbance_duration,
        disturbance_signal=signal, **{k: scalars[k] for k in _SCENARIO_FLAGS if scalars.get(k) is not None})
    return Space(plant=PlantParams(Mp=mp, **dict(params or {})), scenario=scenario,
                 hardware=hardware, gains=dict(gain_axes or {}))


def space_from_text(*, mp="3", disturbance="0", gain_axes=None, disturbance_start="10",
                    disturbance_duration="1", params=None, reference=None, reference_params=None,
                    sensor_noise=None, sensor_bias=None, sensor_quantum=None, **scalars) -> Space:
    """A :class:`Space` from the sweep flags' texts (``scalars``: ``theta0, heading0, offset_x,
    offset_y, torque_limit, slew_limit, motor_tau, delay_steps``, None where not given; ``signal``:
    the text of ``--signal u_d=``). The gain names are checked against the controller by
    :func:`plan_sweep`."""
    signal = scalars.pop("signal", None)
    unknown = sorted(set(scalars) - set(_SCENARIO_FLAGS) - set(_HARDWARE_FLAGS))
    if unknown:
        raise TypeError(f"unknown keyword(s) {', '.join(unknown)}")
    path = CONVERTERS["reference"](reference)
    tables = {group: {ch: uncertainty_axis(group, v, name=ch) for ch, v in dict(given or {}).items()}
              for group, given in (("sensor_noise", sensor_noise), ("sensor_bias", sensor_bias),
                                   ("sensor_quantum", sensor_quantum))}
    return assemble_space(
        mp=CONVERTERS["mp"](mp), disturbance=CONVERTERS["disturbance"](disturbance),
        disturbance_start=CONVERTERS["disturbance_start"](disturbance_start),
        disturbance_duration=CONVERTERS["disturbance_duration"](disturbance_duration),
        gain_axes={k: parse_axis(k, v) for k, v in dict(gain_axes or {}).items()},
        params={f: uncertainty_axis("params", v, name=f) for f, v in dict(params or {}).items()},
        reference=path,
        reference_params={f: uncertainty_axis("reference_params", v, name=f, reference=path)
                          for f, v in dict(reference_params or {}).items()},
        signal=None if signal is None else signal_axis("u_d", signal),
        **tables, **{k: CONVERTERS[k](v) for k, v in scalars.items() if v is not None})


def model_from_text(model) -> PlantParams:
    """The controllers' nominal plant from ``{"Mp": "5"}`` (Table 1 elsewhere)."""
    return uncertainty.parse_model(model)  # checked with the text as given


def plan_from_text(controller, *, gains=None, samples="1", seed="0", T="150", dt="0.001",
                   dtype="float64", plant="paper", model=None, requirements=(), rows=None,
                   **space) -> SweepPlan:
    """A :class:`SweepPlan` from a sweep's texts as the flags give them (``space``: the keywords
    of :func:`space_from_text`; ``rows``: ``{"metrics": "NAME,NAME", "linear": bool}``, the
    columns kept, ``--columns`` and ``--no-linear``)."""
    sim = SimOptions(T=T, dt=dt, dtype=dtype, plant=plant)
    rows = dict(rows or {})
    metrics = rows.pop("metrics", None)
    return plan_sweep(controller, space_from_text(**space), gains=gains, model=model_from_text(model),
                      samples=samples, seed=seed, sim=sim,
                      requirements=tuple(requirements or ()), linear=rows.pop("linear", True),
                      metrics=None if metrics is None else metric_names("--columns", metrics))


def metric_names(flag: str, text: str) -> list[str]:
    """The names of a comma-separated text (``--columns rms_tracking_error_m,fell``), each once."""
    names = [c.strip() for c in str(text).split(",")]
    if not all(names):
        raise ValueError(f"{flag} expects comma-separated metric names, got {text!r}")
    return names
