"""Requirements with a robustness value (docs/model.md §13): positive where met, negative where
violated, accumulated inside the scan in constant memory.

A requirement is one of

* ``no-fall``: the tilt margin ``(theta_fall - max|theta|) / theta_fall``;
* a bound on a metric, ``METRIC<=VALUE`` or ``METRIC>=VALUE`` (any column of
  :class:`~twsbr_jax.sim.metrics.Metrics` but ``fell`` and ``fell_at_s``): ``(VALUE - METRIC) / |VALUE|``
  (or its negative for ``>=``); the peaks (``max_abs_theta_deg``, ``peak_torque_Nm``,
  ``peak_c_theta_Nm``) are accumulated as the ``always`` form of their signal, which equals them;
* ``always[T0,T1] SIGNAL<=VALUE`` (or ``>=``; ``T1`` may be ``end``), signal temporal logic's
  quantitative semantics: the smallest margin ``(VALUE - SIGNAL(t)) / |VALUE|`` over the periods
  whose time lies in ``[T0, T1]``;
* ``settle[T1] SIGNAL<=VALUE``: the signal within the bound from ``T1`` to the end
  (``eventually[0,T1] always[t,end]``, whose value is that of ``always[T1,end]``).

A bound of 0 is divided by 1 (in the signal's unit) instead of by ``|VALUE|``. Signals
(:data:`SIGNALS`): the state ones (``theta_deg``, ``abs_theta_deg``, ``speed_m_s``,
``abs_speed_m_s``) at the end of each period, ``t_{k+1}``; the tracking error and the torques at
its start, ``t_k``, as the metrics take them. A sample that falls or diverges meets no
requirement: each value is capped by the no-fall value, which is negative there (-1 for a
non-finite state), and the conjunction (:func:`Robustness.value`) is the minimum of the no-fall
value and every requirement's.

For gradients, ``temperature > 0`` adds a smooth value: each minimum over time and the
conjunction become soft minima ``-tau log sum exp(-x / tau)`` (in the normalised units), below
the exact one by at most ``tau log(n)``. Reported values are always the exact ones.

The no-fall value of a fallen sample is that of the period it fell in, about zero whatever the
gains: past the fall it has no slope. ``fall_slope`` (with a temperature) gives the smooth value
one: a fallen sample's soft no-fall value is lowered by the share of the horizon it lost,
``(T - t_fall) / T``, with ``t_fall`` the crossing of ``|theta| = theta_fall`` interpolated
linearly inside the period (``t_k + dt (theta_fall - |theta_k|) / (|theta_k+1| - |theta_k|)``),
which moves smoothly with the state and so with the gains (a step that leaves the bounds falls at
``t_k``, without slope). A sample that falls later is then less violated, and one that falls at the
very end about as violated as one that just stands.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from typing import NamedTuple, Union

import jax.numpy as jnp

from twsbr_jax.core import validate
from twsbr_jax.sim.metrics import METRIC_NAMES

#: The signals of the temporal forms: name -> what it is.
SIGNALS = {
    "theta_deg": "body tilt [deg], at the end of each period",
    "abs_theta_deg": "|body tilt| [deg], at the end of each period",
    "speed_m_s": "forward speed v [m/s], at the end of each period",
    "abs_speed_m_s": "|v| [m/s], at the end of each period",
    "tracking_error_m": "distance of the tracked point from the reference [m], at t_k",
    "torque_Nm": "max(|C_l|, |C_r|), the wheel torques applied over the period [N m]",
    "c_theta_Nm": "the commanded C_theta [N m]",
    "abs_c_theta_Nm": "|C_theta| [N m]",
}
_PEAKS = {"max_abs_theta_deg": "abs_theta_deg", "peak_torque_Nm": "torque_Nm",
          "peak_c_theta_Nm": "abs_c_theta_Nm"}
_NO_BOUND = ("fell", "fell_at_s")
_BIG = 1e30  # "no period in the window yet": finite, so no inf reaches a gradient


class Requirement(NamedTuple):
    """One parsed requirement (static: a program is compiled per set of requirements)."""

    text: str  # as given, normalised (the column is ``rob_`` + a slug of it)
    kind: str  # "nofall" | "always" | "metric"
    name: str  # the signal (always) or the metric (metric); "" for nofall
    op: str  # "<=" | ">="
    bound: float
    t0: float = 0.0  # window [s] (always)
    t1: float = math.inf

    @property
    def scale(self) -> float:
        return abs(self.bound) if self.bound != 0 else 1.0

    @property
    def column(self) -> str:
        t = self.text.replace("<=", " le ").replace(">=", " ge ")
        t = re.sub(r"-(?=[0-9.])", " minus ", t)
        return "rob_" + re.sub(r"_+", "_", re.sub(r"[^0-9A-Za-z.]+", "_", t)).strip("_")


#: What the entry points take as requirements: one text or :class:`Requirement`, or several.
Requirements = Union[str, Requirement, Iterable[Union[str, Requirement]]]

NO_FALL = Requirement("no-fall", "nofall", "", "<=", 0.0)

_BOUND = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=)\s*([^\s]+)\s*$")
_ALWAYS = re.compile(r"^\s*always\s*\[\s*([^,\]]+)\s*,\s*([^\]]+)\s*\]\s*(.+)$")
_SETTLE = re.compile(r"^\s*settle\s*\[\s*([^\]]+)\s*\]\s*(.+)$")




def parse_requirement(text: str | Requirement, T: float | None = None) -> Requirement:
    """A :class:`Requirement` from its text (module docstring), or one checked again; ``T``: the
    horizon [s] that the windows must lie in. Raises ``ValueError`` with one line saying what is wrong."""
    if isinstance(text, Requirement):
        req = text
    else:
        s = str(text).strip()
        if s in ("no-fall", "nofall", "no_fall"):
            return NO_FALL
        m = _ALWAYS.match(s) or _SETTLE.match(s)
        if m:
            if m.re is _ALWAYS:
                t0 = validate.text_number(f"requirement {s!r}: window start", m.group(1))
                t1s = m.group(2).strip()
                t1 = math.inf if t1s == "end" else validate.text_number(f"requirement {s!r}: window end", t1s)
                rest = m.group(3)
            else:
                t0, t1, rest = validate.text_number(f"requirement {s!r}: settling time", m.group(1)), math.inf, \
                    m.group(2)
            b = _BOUND.match(rest)
            if not b:
                raise ValueError(f"requirement {s!r}: expected SIGNAL<=VALUE or SIGNAL>=VALUE after the window")
            sig, op, val = b.groups()
            if sig not in SIGNALS:
                raise ValueError(f"requirement {s!r}: unknown signal {sig!r}; choose from {', '.join(SIGNALS)}")
            if not t0 < t1:
                raise ValueError(f"requirement {s!r}: the window [{t0:g}, {t1:g}] is empty or reversed")
            req = Requirement(s, "always", sig, op, validate.text_number(f"requirement {s!r}", val), t0, t1)
        else:
            b = _BOUND.match(s)
            if not b:
                raise ValueError(f"requirement {s!r}: expected no-fall, METRIC<=VALUE, "
                                 "always[T0,T1] SIGNAL<=VALUE or settle[T1] SIGNAL<=VALUE")
            name, op, val = b.groups()
            if name in _NO_BOUND or name not in METRIC_NAMES:
                ok = [n for n in METRIC_NAMES if n not in _NO_BOUND]
                raise ValueError(f"requirement {s!r}: unknown metric {name!r}; choose from {', '.join(ok)}")
            bound = validate.text_number(f"requirement {s!r}", val)
            if name in _PEAKS and op == "<=":
                req = Requirement(s, "always", _PEAKS[name], op, bound)
            else:
                req = Requirement(s, "metric", name, op, bound)
    if T is not None and req.kind == "always":
        if req.t0 < 0 or (math.isfinite(req.t1) and req.t1 > T + 1e-9) or req.t0 >= T:
            raise ValueError(f"requirement {req.text!r}: the window [{req.t0:g}, {req.t1:g}] is "
                             f"outside the horizon [0, {T:g}]")
    return req


def parse_requirements(texts: Requirements, T: float | None = None) -> tuple[Requirement, ...]:
    """Each text parsed (:func:`parse_requirement`), duplicates dropped, the order kept."""
    out: list[Requirement] = []
    for t in ([texts] if isinstance(texts, (str, Requirement)) else list(texts)):
        r = parse_requirement(t, T)
        if r not in out:
            out.append(r)
    return tuple(out)


class ReqAcc(NamedTuple):
    """In the carry: per ``always`` form (no-fall first) the exact and the soft running minimum."""

    low: tuple  # exact min of the normalised margin so far (_BIG before the window)
    lse: tuple  # log sum exp(-margin / tau) so far (-_BIG before the window; () without tau)
    t_fall: tuple = ()  # (the interpolated fall time [s], _BIG until a fall) with fall_slope, else ()


def _always(reqs) -> list[Requirement]:
    return [NO_FALL] + [r for r in reqs if r.kind == "always"]


def init_req(reqs, temperature: float, dtype, fall_slope: bool = False) -> ReqAcc:
    n = len(_always(reqs))
    hi, lo = jnp.full((), _BIG, dtype), jnp.full((), -_BIG, dtype)
    return ReqAcc(low=(hi,) * n, lse=(lo,) * n if temperature > 0 else (),
                  t_fall=(hi,) if fall_slope and temperature > 0 else ())


class Signals(NamedTuple):
    """One period's signals: ``theta, v`` at its end, the rest at its start."""

    theta: jnp.ndarray
    v: jnp.ndarray
    e: jnp.ndarray
    c_l: jnp.ndarray
    c_r: jnp.ndarray
    c_theta: jnp.ndarray


def _signal(name, x: Signals):
    theta, v, e, c_l, c_r, c_theta = x
    if name == "theta_deg":
        return jnp.degrees(theta)
    if name == "abs_theta_deg":
        return jnp.degrees(jnp.abs(theta))
    if name == "speed_m_s":
        return v
    if name == "abs_speed_m_s":
        return jnp.abs(v)
    if name == "tracking_error_m":
        return e
    if name == "torque_Nm":
        return jnp.maximum(jnp.abs(c_l), jnp.abs(c_r))
    if name == "c_theta_Nm":
        return c_theta
    return jnp.abs(c_theta)  # abs_c_theta_Nm


def update_req(acc: ReqAcc, reqs, temperature: float, alive, ok, k, dt, theta_fall,
               x: Signals, theta_prev=None) -> ReqAcc:
    """One period ``k`` (:class:`Signals`): each ``always`` form's
    margin enters its minimum if the period's time is in its window and the sample was alive at
    the period's start; a step that left the bounds (``~ok``) counts -1 everywhere. With
    ``fall_slope`` (``acc.t_fall``), ``theta_prev`` is the tilt at the period's start."""
    dtype = acc.low[0].dtype
    t_start = k.astype(dtype) * dt
    lows, lses = [], []
    for i, r in enumerate(_always(reqs)):
        if r.kind == "nofall":
            m = (theta_fall - jnp.abs(x.theta)) / theta_fall
            t = t_start + dt
        else:
            s = _signal(r.name, x)
            m = ((r.bound - s) if r.op == "<=" else (s - r.bound)) / r.scale
            t = t_start + dt if r.name in ("theta_deg", "abs_theta_deg", "speed_m_s", "abs_speed_m_s") else t_start
        m = jnp.where(ok & jnp.isfinite(m), m, -1.0).astype(dtype)
        inside = alive
        if r.kind == "always":
            inside = inside & (t >= r.t0 - 0.5 * dt)
            if math.isfinite(r.t1):
                inside = inside & (t <= r.t1 + 0.5 * dt)
        lows.append(jnp.where(inside, jnp.minimum(acc.low[i], m), acc.low[i]))
        if temperature > 0:
            lses.append(jnp.where(inside, jnp.logaddexp(acc.lse[i], -m / temperature), acc.lse[i]))
    t_fall = acc.t_fall
    if t_fall:
        t_fall = (jnp.where(alive, _crossing(ok, theta_prev, x.theta, theta_fall, t_start, dt), t_fall[0]),)
    return ReqAcc(tuple(lows), tuple(lses), t_fall)


def _crossing(ok, theta_prev, theta, theta_fall, t_start, dt):
    """The time ``|theta|`` crosses ``theta_fall`` in the period from ``t_start``, interpolated
    linearly (``t_start`` for a step out of the bounds; ``_BIG`` where it does not cross)."""
    a, b = jnp.abs(theta_prev), jnp.abs(theta)
    cross = ok & (b > theta_fall)
    frac = jnp.clip((theta_fall - a) / jnp.where(cross, b - a, 1.0), 0.0, 1.0)
    return jnp.where(~ok, t_start, jnp.where(cross, t_start + dt * frac, _BIG)).astype(t_start.dtype)


class Robustness(NamedTuple):
    """A sample's robustness: ``value`` the conjunction (exact), ``each`` one exact value per
    requirement (in the order given), ``soft`` the smooth conjunction (``()`` without a
    temperature)."""

    value: jnp.ndarray
    each: tuple
    soft: jnp.ndarray | tuple = ()


def _softmin(xs, tau):
    x = jnp.stack(xs)
    return -tau * jnp.logaddexp.reduce(-x / tau, axis=0) if len(xs) > 1 else xs[0]


def finalize_req(acc: ReqAcc, reqs, temperature: float, metrics, horizon=None) -> Robustness:
    """The exact values (and the soft conjunction) from the accumulators and the finished
    ``metrics`` (the ``metric`` forms read them); ``horizon`` [s] the simulated time (read with
    ``fall_slope`` only)."""
    alw = _always(reqs)
    fell = metrics.fell
    nofall = acc.low[0]
    soft_nofall = -temperature * acc.lse[0] if temperature > 0 else None
    if acc.t_fall and soft_nofall is not None:  # (t_fall is only kept with a temperature)
        lost = jnp.where(fell & (acc.t_fall[0] < _BIG), (horizon - acc.t_fall[0]) / horizon, 0.0)
        soft_nofall = soft_nofall - lost
    exact, soft = [], []
    for r in reqs:
        if r.kind == "always":
            i = alw.index(r)
            x = acc.low[i]
            s = -temperature * acc.lse[i] if temperature > 0 else None
        elif r.kind == "nofall":
            x, s = nofall, soft_nofall
        else:
            val = getattr(metrics, r.name)
            x = ((r.bound - val) if r.op == "<=" else (val - r.bound)) / r.scale
            x = jnp.where(jnp.isfinite(x), x, -1.0)
            s = x
        exact.append(jnp.where(fell, jnp.minimum(x, nofall), x))
        if temperature > 0:
            soft.append(s)
    value = nofall
    for x in exact:
        value = jnp.minimum(value, x)
    if temperature > 0:
        return Robustness(value, tuple(exact), _softmin([soft_nofall] + soft, temperature))
    return Robustness(value, tuple(exact))


def columns(reqs) -> list[str]:
    """The result columns: ``robustness`` (the conjunction) and one ``rob_...`` per requirement."""
    return ["robustness"] + [r.column for r in reqs]
