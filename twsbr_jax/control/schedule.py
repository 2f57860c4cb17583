"""Mass scheduling (docs/model.md §6.4): a controller whose gains are a smooth function of the
body mass the robot reads. Built in: the SMC (``smc-scheduled``) and the PID (``pid-scheduled``);
:func:`scheduled` wraps any controller whose gains are a NamedTuple of arrays.

Two gain sets of the inner controller, a light one and a heavy one, each held at an anchor
mass; between the anchors every gain field blends by a smoothstep in log mass, outside them each
set is held:

    m = reading * Mp,   t = clip((log m - log a_1) / (log a_2 - log a_1), 0, 1),
    w = 3 t^2 - 2 t^3,  g(m) = (1 - w) g_light + w g_heavy     (every field)

``Mp`` is the plant's body mass (``Observation.payload``) and ``reading`` the controller's
reading error as a factor (1: a perfect reading; ``--gain reading=0.8,1.25`` sweeps it). The
inner controller then runs with ``g(m)``: below ``a_1 / reading`` it is the fixed-gain
controller of the light set, above ``a_2 / reading`` that of the heavy one (its internal state,
the PID's integrals and filters, is the inner controller's, whatever the blend). The default
gains are the inner controller's defaults at both anchors: the inner controller, to the bit.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from twsbr_jax.control.base import Controller, ControllerState, Observation
from twsbr_jax.control.pid import PID, PIDGains
from twsbr_jax.control.smc import SMC, SMCGains

#: the anchors of every built-in schedule's default gains [kg]
DEFAULT_ANCHORS = (10.0, 20.0)


class ScheduledSMCGains(NamedTuple):
    """The SMC's schedule: each SMC field stacked, row 0 the light set, row 1 the heavy one."""

    anchors: jax.Array  # (2,) the light and the heavy set's anchor masses [kg], 0 < a_1 <= a_2
    c: jax.Array  # (2, 3)
    eta: jax.Array  # (2, 3)
    k_v: jax.Array  # (2,)
    k_w: jax.Array  # (2,)
    eps: jax.Array  # (2,)
    sigma: jax.Array  # (2,)
    reading: jax.Array  # () the mass reading's factor on the true Mp (1: exact)


class ScheduledPIDGains(NamedTuple):
    """The PID's schedule: each PID field stacked, row 0 the light set, row 1 the heavy one."""

    anchors: jax.Array  # (2,) [kg]
    kp: jax.Array  # (2, 3)
    ki: jax.Array  # (2, 3)
    kd: jax.Array  # (2, 3)
    n_filter: jax.Array  # (2,)
    reading: jax.Array  # ()


def from_sets(light, heavy, anchors, reading=1.0, gains_type: type | None = None):
    """The schedule of ``light`` held up to ``anchors[0]`` kg and ``heavy`` from ``anchors[1]``
    (two gains of one controller; ``gains_type``: the schedule's NamedTuple, by default the
    built-in one of ``light``'s type)."""
    cls = gains_type if gains_type is not None else _BUILTIN_TYPES[type(light)]
    stacked = {f: jnp.stack([jnp.asarray(getattr(light, f), float), jnp.asarray(getattr(heavy, f), float)])
               for f in light._fields}
    return cls(anchors=jnp.asarray(anchors, float), reading=jnp.asarray(reading, float), **stacked)


def check(gains, source: str = "gains") -> None:
    """``ValueError`` (one line) unless the anchors are positive and in order and the reading is
    positive: concrete gains only (a gains file, a built-in set)."""
    a = [float(x) for x in jnp.ravel(gains.anchors)]
    if len(a) != 2 or not 0.0 < a[0] <= a[1]:
        raise ValueError(f"{source}: anchors must be two masses 0 < a_1 <= a_2 [kg], got {a}")
    if not float(gains.reading) > 0.0:
        raise ValueError(f"{source}: reading must be a positive factor, got {float(gains.reading)}")


def blend_weight(gains, payload):
    """The heavy set's weight ``w`` in [0, 1] at the true body mass ``payload`` [kg]."""
    la = jnp.log(gains.anchors)
    lm = jnp.log(jnp.maximum(gains.reading * payload, jnp.finfo(jnp.result_type(payload)).tiny))
    span = la[1] - la[0]
    # equal anchors: a step at the anchor (the span's floor keeps the division finite)
    t = jnp.clip((lm - la[0]) / jnp.maximum(span, 1e-12), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def gains_at(gains, payload, inner_type: type | None = None):
    """The inner controller's gains the schedule gives at the true body mass ``payload`` [kg]
    (``inner_type``: their NamedTuple, by default the built-in one of the schedule's type)."""
    cls: Any = inner_type if inner_type is not None else _INNER_TYPES[type(gains)]
    w = blend_weight(gains, payload)
    out = {}
    for f in cls._fields:
        g = getattr(gains, f)
        # (1 - w) g_light + w g_heavy: each set exactly where its weight is 1 (g_light + w (g_heavy
        # - g_light) would round the heavy set's gains at w = 1)
        out[f] = (1.0 - w) * g[0] + w * g[1]
    return cls(**out)


_MADE: dict[tuple[Any, ...], Controller] = {}  # scheduled()'s controllers: one static object each


def scheduled(inner: Controller, gains_type: type | None = None, name: str | None = None) -> Controller:
    """``inner`` with mass scheduling (module docstring), named ``name`` (default
    ``INNER-scheduled``); ``gains_type``: a NamedTuple with the fields ``anchors``, then every
    field of ``inner``'s gains (each stacked: a leading axis of 2), then ``reading`` (by default
    one built from ``inner``'s gains). Cached: one static object per inner controller (a new
    ``Controller`` object would compile a new program)."""
    key = (inner, gains_type, name)
    if key not in _MADE:
        _MADE[key] = _make(inner, gains_type, name)
    return _MADE[key]


def _make(inner: Controller, gains_type: type | None, name: str | None) -> Controller:
    types: dict[str, Any] = {}  # the inner gains' type and the schedule's, found at the first call

    def kinds() -> tuple[Any, Any]:
        # a built-in schedule's inner type is known; another's is read from the inner defaults,
        # not at construction (importing the package must not start JAX)
        if not types:
            it: Any = _INNER_TYPES.get(gains_type) if gains_type is not None else None
            it = type(inner.default_gains()) if it is None else it
            fields = [("anchors", Any), *((f, Any) for f in it._fields), ("reading", Any)]
            types["inner"] = it
            types["cls"] = NamedTuple(f"Scheduled{it.__name__}", fields) if gains_type is None else gains_type
        return types["inner"], types["cls"]

    def default_gains():
        d = inner.default_gains()
        return from_sets(d, d, DEFAULT_ANCHORS, 1.0, kinds()[1])

    def at(gains, obs: Observation):
        return gains_at(gains, obs.payload, kinds()[0])

    def init(gains, obs: Observation) -> ControllerState:
        return inner.init(at(gains, obs), obs)

    def output(gains, cstate, obs: Observation):
        return inner.output(at(gains, obs), cstate, obs)

    def rates(gains, cstate, obs: Observation) -> ControllerState:
        return inner.rates(at(gains, obs), cstate, obs)

    return Controller(name or f"{inner.name}-scheduled", init, output, rates, default_gains,
                      reads_linear=inner.reads_linear)


def is_schedule(gains) -> bool:
    """Whether ``gains`` are a schedule's (an ``anchors`` and a ``reading`` field)."""
    fields = getattr(type(gains), "_fields", ())
    return "anchors" in fields and "reading" in fields


_BUILTIN_TYPES: dict[type, type] = {SMCGains: ScheduledSMCGains, PIDGains: ScheduledPIDGains}
_INNER_TYPES: dict[type, type] = {v: k for k, v in _BUILTIN_TYPES.items()}

SMC_SCHEDULED: Controller[ScheduledSMCGains] = scheduled(SMC, ScheduledSMCGains)
PID_SCHEDULED: Controller[ScheduledPIDGains] = scheduled(PID, ScheduledPIDGains)
