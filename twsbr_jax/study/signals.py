"""``u_d`` as a signal axis (docs/model.md §5.1): a :class:`~twsbr_jax.DisturbanceSignal` of K
control points over ``[t0, t1]`` whose points are axes, one result column each, so that a sweep,
a map, a worst case, a margin, a sensitivity analysis or a fall probability takes a signal as it
takes any axis.

Each control point ``v_j`` lies in the bounds ``[lo, hi]`` (``|v_j| <= D``: ``lo = -D``,
``hi = D``). Without a slew limit the coordinates are the points themselves (columns
``ud1_Nm .. udK_Nm``). With a slew limit ``S`` (``|v_j - v_(j-1)| <= S``) the search set stays a
box by its increments: the coordinates are the first point ``ud1_Nm`` in ``[lo, hi]`` and the
increments ``dud2_Nm .. dudK_Nm`` in ``[-S, S]``, and the points are
``v_j = clip(v_(j-1) + d_j, lo, hi)`` (every signal within the bounds and the slew limit is one
point of the box: ``d_j = v_j - v_(j-1)``; clipping never makes an increment larger).

Each coordinate is uniform over its range (a Monte-Carlo axis: a fall probability, Sobol'
indices and the searches' box), or with ``points=N`` a grid of N values (a sweep, a map: N**K
rows). The text grammar of the command line and study files (:func:`parse_signal`)::

    pwc:T0:T1:K:D[:slew=S][:n=N]      piecewise constant ("constant")
    pwl:T0:T1:K:D[:slew=S][:n=N]      piecewise linear ("linear", K >= 2)

with ``D`` either a bound ``D > 0`` (``[-D, D]``) or ``LO,HI`` (``LO < HI``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from twsbr_jax.core import validate
from twsbr_jax.model.disturbance import KINDS, DisturbanceSignal, check_window
from twsbr_jax.study.axes import Axis, Grid, Uniform, axis_from_json

__all__ = ["SignalAxis", "parse_signal", "signal_from_json", "PREFIXES", "CHANNELS"]

#: The grammar's prefix of each signal kind.
PREFIXES = {"pwc": "constant", "pwl": "linear"}
#: The channels a signal may drive (the command line's ``--signal CHANNEL=SIGNAL``).
CHANNELS = ("u_d",)


def _finite(what: str, x) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise ValueError(f"signal axis: {what} must be a number, got {x!r}")
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"signal axis: {what} must be finite, got {x!r}")
    return x


def _bounds(bound) -> tuple[float, float]:
    if isinstance(bound, (tuple, list)):
        if len(bound) != 2:
            raise ValueError(f"signal axis: bounds are D or (LO, HI), got {bound!r}")
        lo, hi = (_finite("a bound", b) for b in bound)
        if not lo < hi:
            raise ValueError(f"signal axis: the bounds ({lo:g}, {hi:g}) are reversed or empty: need LO < HI")
        return lo, hi
    d = _finite("the bound D", bound)
    if not d > 0:
        raise ValueError(f"signal axis: the bound D must be > 0 (|u_d| <= D), got {d:g}")
    return -d, d


@dataclasses.dataclass(frozen=True)
class SignalAxis:
    """``u_d(t)`` of ``K`` control points over ``[t0, t1]`` [s], ``kind`` ``"constant"`` or
    ``"linear"``, each point within ``bound`` (``D``: ``|v| <= D``, or ``(lo, hi)``) [N m],
    ``slew``: the largest step between neighbouring points [N m] (None: none), ``points``: each
    coordinate a grid of that many values (None: uniform). ``coords``: the coordinates' own axes
    (empty: those the fields make; the worst point of a search holds each at one value). Checked
    when built (one-line ``ValueError``); its window against the horizon by :meth:`check`."""

    t0: float
    t1: float
    K: int
    bound: Any
    kind: str = "constant"
    slew: float | None = None
    points: int | None = None
    coords: tuple = ()

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"signal axis: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        t0, t1 = _finite("t0", self.t0), _finite("t1", self.t1)
        if not t1 > t0:
            raise ValueError(f"signal axis: need t0 < t1, got t0={t0:g}, t1={t1:g}")
        if t0 < 0:
            raise ValueError(f"signal axis: its window starts before t = 0 (t0={t0:g})")
        K = self.K
        if isinstance(K, bool) or not isinstance(K, (int, np.integer)):
            raise ValueError(f"signal axis: K must be a whole number, got {K!r}")
        least = 2 if self.kind == "linear" else 1
        if K < least:
            raise ValueError(f"signal axis: a {self.kind} signal needs K >= {least} control points, got {K}")
        lo, hi = _bounds(self.bound)
        slew = None if self.slew is None else _finite("the slew limit", self.slew)
        if slew is not None and not slew > 0:
            raise ValueError(f"signal axis: the slew limit must be > 0, got {slew:g}")
        pts = self.points
        if pts is not None and (isinstance(pts, bool) or not isinstance(pts, (int, np.integer)) or pts < 1):
            raise ValueError(f"signal axis: points (n=) must be a whole number >= 1, got {pts!r}")
        coords = tuple(self.coords)
        if coords and len(coords) != K:
            raise ValueError(f"signal axis: {len(coords)} coordinate axes for K = {K} control points")
        bound = (lo, hi) if isinstance(self.bound, (tuple, list)) else hi
        for f, v in (("t0", t0), ("t1", t1), ("K", int(K)), ("bound", bound), ("slew", slew),
                     ("points", None if pts is None else int(pts)), ("coords", coords)):
            object.__setattr__(self, f, v)

    @property
    def lo(self) -> float:
        return _bounds(self.bound)[0]

    @property
    def hi(self) -> float:
        return _bounds(self.bound)[1]

    def columns(self) -> tuple[str, ...]:
        """The result column of each coordinate (module docstring)."""
        if self.slew is None:
            return tuple(f"ud{j + 1}_Nm" for j in range(self.K))
        return ("ud1_Nm",) + tuple(f"dud{j + 1}_Nm" for j in range(1, self.K))

    def _default(self, lo: float, hi: float) -> Axis:
        return Uniform(lo, hi) if self.points is None else Grid(lo, hi, self.points) if self.points > 1 \
            else Grid(0.5 * (lo + hi), 0.5 * (lo + hi), 1)

    def coordinates(self) -> tuple[tuple[str, Axis], ...]:
        """``(column, axis)`` of each coordinate, in order."""
        if self.coords:
            return tuple(zip(self.columns(), self.coords))
        axes = [self._default(self.lo, self.hi)]
        S = self.slew
        axes += [self._default(self.lo, self.hi) if S is None else self._default(-S, S)
                 for _ in range(1, self.K)]
        return tuple(zip(self.columns(), axes))

    def with_coordinate(self, j: int, axis: Axis) -> SignalAxis:
        """The signal with coordinate ``j`` (0-based) on ``axis`` (the worst point: a value)."""
        axes = [a for _, a in self.coordinates()]
        axes[j] = axis
        return dataclasses.replace(self, coords=tuple(axes))

    def values_of(self, coords, xp: Any = np):
        """The control points ``(..., K)`` of coordinates ``(..., K)`` (``xp``: numpy or
        ``jax.numpy``, traced too)."""
        if self.slew is None:
            return coords
        lo, hi = self.lo, self.hi
        v = [xp.clip(coords[..., 0], lo, hi)]
        for j in range(1, self.K):
            v.append(xp.clip(v[-1] + coords[..., j], lo, hi))
        return xp.stack(v, axis=-1)

    def template(self) -> DisturbanceSignal:
        """The signal's structure (window, kind, K) with its points at zero: what the program is
        built from; each sample's points come from its columns."""
        return DisturbanceSignal(self.t0, self.t1, np.zeros(self.K), self.kind)

    def check(self, T: float, dt: float) -> None:
        """A one-line ``ValueError`` unless the window lies inside ``[0, T]`` and holds at least
        K time steps of ``dt``."""
        check_window(self.template(), int(round(T / dt)), dt)

    def text(self) -> str:
        """The grammar's text (:func:`parse_signal`; coordinates of their own are not text)."""
        prefix = next(p for p, k in PREFIXES.items() if k == self.kind)
        b = self.bound
        bound = f"{b[0]:g},{b[1]:g}" if isinstance(b, tuple) else f"{b:g}"
        out = f"{prefix}:{self.t0:g}:{self.t1:g}:{self.K}:{bound}"
        if self.slew is not None:
            out += f":slew={self.slew:g}"
        if self.points is not None:
            out += f":n={self.points}"
        return out

    def to_json(self) -> dict:
        d: dict[str, Any] = {"signal": self.kind, "t0": self.t0, "t1": self.t1, "K": self.K,
                             "bound": list(self.bound) if isinstance(self.bound, tuple) else self.bound}
        if self.slew is not None:
            d["slew"] = self.slew
        if self.points is not None:
            d["points"] = self.points
        if self.coords:
            d["coords"] = [a.to_json() for a in self.coords]
        return d


def signal_from_json(d: dict) -> SignalAxis:
    """The signal axis of :meth:`SignalAxis.to_json`."""
    bound = d["bound"]
    return SignalAxis(d["t0"], d["t1"], int(d["K"]), tuple(bound) if isinstance(bound, list) else bound,
                      kind=d["signal"], slew=d.get("slew"), points=d.get("points"),
                      coords=tuple(axis_from_json(a) for a in d.get("coords", ())))


def parse_signal(name: str, text) -> SignalAxis:
    """A :class:`SignalAxis` from its text (module docstring; a :class:`SignalAxis` as it is);
    errors name ``name`` and are one line."""
    if isinstance(text, SignalAxis):
        return text
    t = str(text).strip()
    parts = t.split(":")
    usage = "expected pwc:T0:T1:K:D or pwl:T0:T1:K:D, then optionally :slew=S and :n=N (D may be LO,HI)"
    if parts[0] not in PREFIXES or len(parts) < 5:
        raise ValueError(f"{name}: cannot read {t!r}; {usage}")
    t0, t1 = (validate.text_number(name, p, t) for p in parts[1:3])
    try:
        K = int(parts[3])
    except ValueError:
        raise ValueError(f"{name}: K {parts[3]!r} in {t!r} is not a whole number") from None
    b = parts[4].split(",")
    if len(b) > 2:
        raise ValueError(f"{name}: the bounds {parts[4]!r} in {t!r} are D or LO,HI")
    bound: Any = tuple(validate.text_number(name, x, t) for x in b) if len(b) == 2 \
        else validate.text_number(name, b[0], t)
    opts: dict[str, Any] = {}
    for opt in parts[5:]:
        key, eq, value = opt.partition("=")
        if not eq or key not in ("slew", "n") or key in opts:
            raise ValueError(f"{name}: cannot read {opt!r} in {t!r}; {usage}")
        if key == "slew":
            opts[key] = validate.text_number(name, value, t)
        else:
            try:
                opts[key] = int(value)
            except ValueError:
                raise ValueError(f"{name}: n {value!r} in {t!r} is not a whole number") from None
    try:
        return SignalAxis(t0, t1, K, bound, kind=PREFIXES[parts[0]], slew=opts.get("slew"),
                          points=opts.get("n"))
    except ValueError as e:
        raise ValueError(f"{name}: {e} (in {t!r})") from None
