"""The uncertainty axes of sweeps and tuning (docs/model.md §12): physical parameters, initial
conditions, actuators, sensors and delay, each an AXIS over the samples.

Each axis has a spec: the result column that records its value per sample, where the value goes
(a ``PlantParams`` field, a ``Scenario`` field, a ``Hardware`` field or one channel of the
sensors' noise, bias or quantum), the range of meaningful values and whether it needs the
hardware model. The values are checked here, on the host, before anything is compiled.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from twsbr_jax.core import validate
from twsbr_jax.model.hardware import CHANNEL_UNITS, CHANNELS, delay_capacity, noise_keys
from twsbr_jax.model.hardware import program_settings as _fixed_settings
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.reference import Figure8, path_from_name
from twsbr_jax.study.axes import Axis, LogNormal, Normal, TruncNormal, parse_axis
from twsbr_jax.study.box import ANY, Domain
from twsbr_jax.study.signals import SignalAxis

#: Result column of each physical parameter.
PARAM_COLUMNS = {"Mp": "Mp_kg", "Mw": "Mw_kg", "R": "R_m", "L": "L_m", "d": "d_m", "g": "g_m_s2"}
#: The largest command delay a program may hold [periods].
MAX_DELAY_STEPS = 1024


class Spec(NamedTuple):
    name: str  # as the user writes it: "R", "torque_limit", "sensor_noise theta", ...
    column: str  # result column
    target: tuple  # ("params", field) | ("scenario", field) | ("hardware", field) | (group, channel)
    lower: float  # smallest meaningful value ...
    strict: bool  # ... excluded (True) or allowed (False)
    hardware: bool  # needs SimConfig.hardware
    integer: bool = False
    signal: Any = None  # a signal's coordinate (target ("signal", j)): its SignalAxis

    @property
    def domain(self) -> Domain:
        """The column's physical domain (its meaningful values)."""
        return Domain(self.lower, self.strict, self.integer)


def _param_spec(field: str) -> Spec:
    # a wheel mass of 0 is a plant (massless wheels); a radius, track, height, gravity or body
    # mass of 0 is not (eq. 7 divides by each)
    return Spec(field, PARAM_COLUMNS[field], ("params", field), 0.0, field != "Mw", False)


#: The body mass, the sweeps' own ``mp`` axis (column ``Mp_kg``): its spec, the domain of its column.
MASS = _param_spec("Mp")

_SCALARS = {
    "torque_limit": Spec("torque_limit", "torque_limit_Nm", ("hardware", "torque_limit"), 0.0, True, True),
    "slew_limit": Spec("slew_limit", "slew_limit_Nm_per_s", ("hardware", "slew_limit"), 0.0, True, True),
    "motor_tau": Spec("motor_tau", "motor_tau_s", ("hardware", "motor_tau"), 0.0, False, True),
    "delay_steps": Spec("delay_steps", "delay_steps", ("hardware", "delay_steps"), 0.0, False, True, True),
    "theta0": Spec("theta0", "theta0_rad", ("scenario", "theta0"), -math.inf, False, False),
    "heading0": Spec("heading0", "heading0_rad", ("scenario", "heading0"), -math.inf, False, False),
    "offset_x": Spec("offset_x", "offset_x_m", ("scenario", "offset_x"), -math.inf, False, False),
    "offset_y": Spec("offset_y", "offset_y_m", ("scenario", "offset_y"), -math.inf, False, False),
    # the paper's pulse: its start and length as axes (a number there is no column, as before)
    "disturbance_start": Spec("disturbance_start", "disturbance_start_s",
                              ("scenario", "disturbance_start"), 0.0, False, False),
    "disturbance_duration": Spec("disturbance_duration", "disturbance_duration_s",
                                 ("scenario", "disturbance_duration"), 0.0, False, False),
}


def scalar_columns() -> dict[str, str]:
    """The result column of each scalar uncertainty axis, by the axis's name as the command line
    spells it with underscores (``torque_limit`` -> ``torque_limit_Nm``, ``theta0`` -> ...)."""
    return {k: spec.column for k, spec in _SCALARS.items()}


#: Parameters of the built-in paths (reference.py): unit and range.
_PATH_FIELDS = {"A": ("m", 0.0, True), "B": ("m", 0.0, True), "Omega": ("rad_s", -math.inf, False),
                "radius": ("m", 0.0, True), "speed": ("m_s", 0.0, True),
                "heading": ("rad", -math.inf, False)}
_GROUPS = {"sensor_noise": ("noise", 0.0), "sensor_bias": ("bias", -math.inf),
           "sensor_quantum": ("quantum", 0.0)}


def _channel_spec(group: str, channel: str) -> Spec:
    field, lower = _GROUPS[group]
    return Spec(f"{group} {channel}", f"{field}_{channel}_{CHANNEL_UNITS[channel]}",
                (field, channel), lower, False, True)


def _parse(spec: Spec, text) -> Axis:
    ax = parse_axis(spec.name, text)
    if spec.integer and (ax.random or any(float(v) != int(v) for v in ax.points())):
        raise ValueError(f"{spec.name}: {ax.text()!r} must be a whole number of periods "
                         "(a value or a grid of integers)")
    if not isinstance(ax, (Normal, LogNormal)):  # those are checked once drawn (check_drawn)
        # a truncated normal draws inside (lo, hi) but for rounding: lo itself may be the bound
        check_lower(spec._replace(strict=spec.strict and not isinstance(ax, TruncNormal)),
                    np.asarray([ax.support()[0]]), ax.text())
    if spec.integer and max(ax.points()) > MAX_DELAY_STEPS:
        raise ValueError(f"{spec.name}: {ax.text()!r} is beyond the maximum of {MAX_DELAY_STEPS} "
                         "periods")
    return ax


def check_lower(spec: Spec, values: np.ndarray, text: str) -> None:
    bad = spec.domain.outside(values)
    if np.any(bad):
        raise ValueError(f"{spec.name}: {text!r} gives {int(np.sum(bad))} value(s) not {spec.domain.relation} "
                         f"{spec.lower:g}")


def column_domains(axes) -> dict[str, Domain]:
    """The physical domain of each column of a sweep with the uncertainty ``axes`` that declares
    one (the body mass's and each axis's spec); :func:`domain_of` reads it."""
    return {MASS.column: MASS.domain, **{spec.column: spec.domain for spec, _ in axes}}


def domain_of(domains: dict[str, Domain], column: str) -> Domain:
    """``column``'s domain in :func:`column_domains`'s table (every value where none is declared:
    the disturbance, the gains)."""
    return domains.get(column, ANY)


def _named(what: str, mapping, allowed) -> dict:
    mapping = dict(mapping or {})
    unknown = sorted(set(mapping) - set(allowed))
    if unknown:
        raise ValueError(f"unknown {what} {', '.join(unknown)}; choose from {', '.join(allowed)}")
    return mapping


def parse_axes(axes: dict, *, reference=None) -> list[tuple[Spec, Axis]]:
    """The given uncertainty axes (``{keyword: value}``, the keywords of :func:`_parse_axes`),
    parsed and range-checked, in a fixed order (the result columns' order); ``reference``: the
    path object whose fields ``reference_params`` names."""
    unknown = sorted(set(axes) - set(_AXIS_KEYWORDS))
    if unknown:
        raise ValueError(f"unknown uncertainty keyword {unknown[0]!r}; choose from {', '.join(_AXIS_KEYWORDS)}")
    return _parse_axes(reference=reference, **axes)


_AXIS_KEYWORDS = ("params", "reference_params", "torque_limit", "slew_limit", "motor_tau", "delay_steps",
                  "theta0", "heading0", "offset_x", "offset_y", "sensor_noise", "sensor_bias", "sensor_quantum",
                  "disturbance_start", "disturbance_duration", "signal")


def signal_specs(signal: SignalAxis) -> list[tuple[Spec, Axis]]:
    """The coordinates of a signal axis as uncertainty axes: one column each (target
    ``("signal", j)``), every value meaningful."""
    return [(Spec(f"signal u_d {column}", column, ("signal", j), -math.inf, False, False, signal=signal), ax)
            for j, (column, ax) in enumerate(signal.coordinates())]


def _parse_axes(*, params=None, reference=None, reference_params=None, torque_limit=None,
                slew_limit=None, motor_tau=None, delay_steps=None, theta0=None, heading0=None,
                offset_x=None, offset_y=None, sensor_noise=None, sensor_bias=None,
                sensor_quantum=None, disturbance_start=None, disturbance_duration=None,
                signal=None) -> list[tuple[Spec, Axis]]:
    """``params`` maps ``PlantParams`` fields except ``Mp`` (the sweeps' own ``mp`` axis) to AXIS
    strings; ``reference_params`` the fields of the path ``reference`` (a path object of
    ``twsbr_jax.model.reference``); the sensor groups map channels to AXIS strings; ``signal``: a
    :class:`~twsbr_jax.study.signals.SignalAxis` (its coordinates come last)."""
    out = []
    if reference_params:
        waypoints = not hasattr(reference, "_fields") or "t" in reference._fields
        fields = [] if waypoints else list(reference._fields)
        what = f"parameter of the {type(reference).__name__} reference"
        for field, text in _named(what, reference_params, fields).items():
            unit, lower, strict = _PATH_FIELDS[field]
            spec = Spec(f"reference {field}", f"ref_{field}_{unit}", ("trajectory", field), lower,
                        strict, False)
            out.append((spec, _parse(spec, text)))
    fields = [f for f in PlantParams._fields if f != "Mp"]
    for field, text in _named("parameter", params, fields).items():
        spec = _param_spec(field)
        out.append((spec, _parse(spec, text)))
    scalars = dict(torque_limit=torque_limit, slew_limit=slew_limit, motor_tau=motor_tau,
                   delay_steps=delay_steps, theta0=theta0, heading0=heading0, offset_x=offset_x,
                   offset_y=offset_y, disturbance_start=disturbance_start,
                   disturbance_duration=disturbance_duration)
    for key, text in scalars.items():
        if text is not None:
            out.append((_SCALARS[key], _parse(_SCALARS[key], text)))
    for group, mapping in (("sensor_noise", sensor_noise), ("sensor_bias", sensor_bias),
                           ("sensor_quantum", sensor_quantum)):
        for ch, text in _named(f"{group.replace('_', ' ')} channel", mapping, CHANNELS).items():
            spec = _channel_spec(group, ch)
            out.append((spec, _parse(spec, text)))
    if signal is not None:
        if not isinstance(signal, SignalAxis):
            raise ValueError(f"signal: expected a SignalAxis, got {type(signal).__name__}")
        out += signal_specs(signal)
    return out


def parse_model(model) -> PlantParams:
    """The controllers' nominal model: Table 1 with ``model``'s values (``{"Mp": 5.0}``)."""
    values = _named("model parameter", model, PlantParams._fields)
    out = {}
    for field, v in values.items():
        x = validate.finite(f"model {field}", v)
        spec = _param_spec(field)
        check_lower(spec._replace(name=f"model {field}"), np.asarray([x]), str(v))
        out[field] = x
    return PlantParams()._replace(**out)


def check_drawn(axes: list[tuple[Spec, Axis]], table: pd.DataFrame) -> None:
    """Range checks of the drawn values (a normal axis can draw a negative standard deviation)."""
    for spec, ax in axes:
        if ax.random:
            check_lower(spec, table[spec.column].to_numpy(), ax.text())


def needs_noise_replicates(axes) -> bool:
    """Sensor noise makes every sample a realisation: ``samples`` then replicates grid points."""
    return any(spec.target[0] == "noise" for spec, _ in axes)


def program_settings(axes, base=None) -> dict:
    """The ``SimConfig`` fields ``hardware, max_delay, noisy, quantised, motor_dynamics, biased``
    for a sweep with these axes: static, so a sweep over other values of the same axes reuses its
    program. ``base``: the base scenario's ``Hardware`` (a caller's own), whose biases, slew
    limits and lags are kept too (in a program with the hardware model)."""
    hardware = any(spec.hardware for spec, _ in axes)
    # an integer axis is a value or a grid (never random): its largest point is the table's
    delay = max((int(max(ax.points())) for spec, ax in axes if spec.integer), default=0)
    kept: dict[str, Any] = (_fixed_settings(base) if base is not None
                            else dict(biased=(), motor_dynamics=False))
    return dict(hardware=hardware, max_delay=delay_capacity(delay),
                noisy=tuple(ch for ch in CHANNELS if any(s.target == ("noise", ch) for s, _ in axes)),
                quantised=tuple(ch for ch in CHANNELS
                                if any(s.target == ("quantum", ch) for s, _ in axes)),
                motor_dynamics=kept["motor_dynamics"] or any(
                    s.target in (("hardware", "slew_limit"), ("hardware", "motor_tau"))
                    for s, _ in axes),
                biased=tuple(ch for ch in CHANNELS if ch in kept["biased"]
                             or any(s.target == ("bias", ch) for s, _ in axes)))


def _place(spec: Spec, value, params: PlantParams, scenario, groups: dict):
    """``(params, scenario)`` with ``value`` where ``spec`` puts it; a sensor group's channel goes
    into ``groups`` (noise, bias, quantum), put back by :func:`_with_groups`."""
    kind, field = spec.target
    if kind == "params":
        return params._replace(**{field: value}), scenario
    if kind == "scenario":
        return params, scenario._replace(**{field: value})
    if kind == "trajectory":
        return params, scenario._replace(trajectory=scenario.trajectory._replace(**{field: value}))
    if kind == "hardware":
        return params, scenario._replace(hardware=scenario.hardware._replace(**{field: value}))
    groups[kind] = groups[kind]._replace(**{field: value})
    return params, scenario


def _groups(scenario) -> dict:
    hw = scenario.hardware
    return {"noise": hw.noise, "bias": hw.bias, "quantum": hw.quantum}


def _with_groups(scenario, groups: dict):
    return scenario._replace(hardware=scenario.hardware._replace(**groups))


def column(rows, name: str):
    """Column ``name`` of ``rows``: a ``pandas.DataFrame``'s as numpy, or an array of a mapping
    of columns (the worst-case search's candidates, traced)."""
    v = rows[name]
    return v.to_numpy() if hasattr(v, "to_numpy") else v


def apply_rows(axes, rows: pd.DataFrame, params: PlantParams, scenario, dtype, seed: int):
    """``(params, scenario)`` batched over ``rows`` with each axis's column in its place, and
    the sensor-noise key of each sample (from its ``sample`` index and ``seed``)."""
    groups = _groups(scenario)
    coords: dict[int, Any] = {}
    for spec, _ in axes:
        v = jnp.asarray(column(rows, spec.column), dtype)
        if spec.target[0] == "signal":
            coords[spec.target[1]] = v
            continue
        params, scenario = _place(spec, v, params, scenario, groups)
    scenario = _with_groups(scenario, groups)
    if coords:
        scenario = _with_signal(axes, coords, scenario)
    if needs_noise_replicates(axes):
        keys = jnp.asarray(noise_keys(seed, np.asarray(column(rows, "sample"))))
        scenario = scenario._replace(hardware=scenario.hardware._replace(noise_key=keys))
    return params, scenario


def _with_signal(axes, coords: dict, scenario):
    """``scenario`` with its signal's points (``(n, K)``) from the coordinates ``coords``
    (``{j: (n,)}``) of its signal axis (``SignalAxis.values_of``: a slew limit's increments)."""
    signal = next(spec.signal for spec, _ in axes if spec.target[0] == "signal")
    values = signal.values_of(jnp.stack([coords[j] for j in range(signal.K)], axis=-1), jnp)
    template = scenario.disturbance_signal
    if template is None:
        raise ValueError("a signal axis's columns need the scenario's signal template")
    return scenario._replace(disturbance_signal=jax.tree_util.tree_map(lambda _: values, template))


def signal_of(axes) -> SignalAxis | None:
    """The signal axis of a sweep's uncertainty ``axes`` (None: none)."""
    return next((spec.signal for spec, _ in axes if spec.signal is not None), None)


def fingerprint(axes, model: PlantParams) -> dict:
    out = {"axes": {spec.column: ax.text() for spec, ax in axes},
           "model": {k: float(v) for k, v in model._asdict().items()}}
    signal = signal_of(axes)
    if signal is not None:  # its window and kind (the columns hold only its coordinates)
        out["signal"] = signal.to_json()
    return out


def fixed_values(axes, scenario, plant_params: PlantParams | None = None):
    """``(plant_params, scenario)`` with each axis's single value in its place, for runs that
    are not sweeps (``twsbr paper``): every axis must be a VALUE, not a grid or a distribution."""
    plant_params = PlantParams() if plant_params is None else plant_params
    groups = _groups(scenario)
    for spec, ax in axes:
        if spec.signal is not None:
            raise ValueError("a signal axis is not taken here (sweeps and the analyses take it)")
        if not ax.fixed:
            raise ValueError(f"{spec.name}: give one value here, not {ax.text()!r}")
        plant_params, scenario = _place(spec, float(ax.points()[0]), plant_params, scenario, groups)
    return plant_params, _with_groups(scenario, groups)


def resolve_reference(reference):
    """``(path, fingerprint text)`` of a ``reference`` argument: a path object, a built-in
    name or a waypoint ``FILE.csv`` (its fingerprint includes the file's SHA-256)."""
    import hashlib
    import pathlib

    if reference is None:
        return Figure8(), "figure8"
    if hasattr(reference, "_fields"):
        return reference, type(reference).__name__
    path = path_from_name(reference)
    text = str(reference)
    if text.endswith(".csv"):
        text += " sha256=" + hashlib.sha256(pathlib.Path(text).read_bytes()).hexdigest()
    return path, text


#: The uncertainty keywords that ``sweep`` and ``tune`` take and pass on to :func:`parse`.
KEYWORDS = ("params", "model", "reference", "reference_params", "torque_limit", "slew_limit",
            "motor_tau", "delay_steps", "sensor_noise", "sensor_bias", "sensor_quantum", "theta0",
            "heading0", "offset_x", "offset_y")


def parse(model=None, reference=None, **axes):
    """All uncertainty keywords (:data:`KEYWORDS`) checked at once: ``(path, path_text, axes,
    nominal)`` -- the reference path and its fingerprint text, the parsed axes
    (:func:`parse_axes`) and the controllers' nominal model (:func:`parse_model`)."""
    path, path_text = resolve_reference(reference)
    return path, path_text, parse_axes(axes, reference=path), parse_model(model)
