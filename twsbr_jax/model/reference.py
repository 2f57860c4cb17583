"""Reference paths: the paper's figure-eight (docs/model.md §3) and others (§12.5).

* :class:`Figure8` (default): the lemniscate of Gerono, ``x_d = A sin(Omega t)``,
  ``y_d = B sin(2 Omega t)``;
* :class:`Circle`: ``x_d = r sin(Omega t)``, ``y_d = r (1 - cos(Omega t))``, from the origin
  heading along +x, counter-clockwise for ``Omega > 0``;
* :class:`Line`: ``x_d = u t cos(psi)``, ``y_d = u t sin(psi)``;
* :class:`Waypoints`: a path from the user, a natural cubic spline through ``(t_i, x_i, y_i)``
  (:func:`waypoints`); the position is held at the ends outside ``[t_0, t_last]``.

Every parameter is a traced leaf (sweepable); the kind of path is the pytree's type, a static
choice. Derivatives are those of smooth functions (the spline is twice continuously
differentiable), so one forward-mode derivative of :func:`reference` gives the accelerations the
rates of eq. 9 need.
"""

from __future__ import annotations

import math
import pathlib
from typing import Generic, NamedTuple, Union

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.core.types import ArrayLeaf, LeafT


class Figure8(NamedTuple, Generic[LeafT]):
    A: float | LeafT = 2.0  # x amplitude [m]
    B: float | LeafT = 1.0  # y amplitude [m]
    Omega: float | LeafT = 2.0 * 3.141592653589793 / 75.0  # [rad/s]: two loops in 150 s


class Circle(NamedTuple, Generic[LeafT]):
    radius: float | LeafT = 1.0  # [m]
    Omega: float | LeafT = 2.0 * math.pi / 75.0  # [rad/s]: two laps in 150 s


class Line(NamedTuple, Generic[LeafT]):
    speed: float | LeafT = 0.1  # [m/s]
    heading: float | LeafT = 0.0  # [rad], from +x


class Waypoints(NamedTuple):
    """A natural cubic spline: on ``[t_i, t_i+1]``, ``x = sum_j cx[i, j] (t - t_i)^j``."""

    t: ArrayLeaf  # (M,) knot times [s], increasing
    cx: ArrayLeaf  # (M - 1, 4) polynomial coefficients of x [m, m/s, m/s^2, m/s^3]
    cy: ArrayLeaf  # (M - 1, 4) of y


#: A reference path: a built-in one (its leaves floats or ``LeafT``, as in ``PlantParams``) or
#: a user's waypoints.
Path = Union[Figure8[LeafT], Circle[LeafT], Line[LeafT], Waypoints]


class RefPoint(NamedTuple):
    x: jax.Array  # [m]
    y: jax.Array  # [m]
    xdot: jax.Array  # [m/s]
    ydot: jax.Array  # [m/s]


#: The built-in paths by name (``--reference``); a ``.csv`` file gives :class:`Waypoints`.
PATHS: dict[str, type[Figure8] | type[Circle] | type[Line]] = {"figure8": Figure8, "circle": Circle,
                                                            "line": Line}


def _spline_eval(t_knots, c, t):
    """The spline at ``t``: the knot interval by binary search (``jnp.searchsorted``'s
    ``"scan"``: ``ceil(log2(M + 1))`` halvings, each one compare and one gather, 20 at
    ``M = 10^6``), then Horner's rule on that interval's four coefficients: ``O(log M)`` per call,
    one call per coordinate per evaluation of :func:`reference`, whatever the path's length."""
    # held at the ends (zero velocity outside); inside [t_0, t_last], ends included, the spline and
    # its one-sided derivatives (jnp.clip's derivative is 1/2 where t is at a bound: the velocity
    # at t = t_0, where a path usually starts, was half the path's)
    tc = jnp.where(t < t_knots[0], t_knots[0], jnp.where(t > t_knots[-1], t_knots[-1], t))
    i = jnp.searchsorted(t_knots, tc, side="right", method="scan")
    i = jnp.clip(i - 1, 0, t_knots.shape[0] - 2)
    h = tc - t_knots[i]
    ci = c[i]
    return ci[0] + h * (ci[1] + h * (ci[2] + h * ci[3]))


def reference(traj, t) -> RefPoint:
    """Position and velocity of the reference at time ``t`` [s]."""
    if isinstance(traj, Waypoints):
        pos = lambda t_: (_spline_eval(traj.t, traj.cx, t_), _spline_eval(traj.t, traj.cy, t_))
        (x, y), (xd, yd) = jax.jvp(pos, (t,), (jnp.ones_like(jnp.asarray(t, traj.t.dtype)),))
        return RefPoint(x=x, y=y, xdot=xd, ydot=yd)
    if isinstance(traj, Circle):
        w, r = traj.Omega, traj.radius
        return RefPoint(x=r * jnp.sin(w * t), y=r * (1.0 - jnp.cos(w * t)),
                        xdot=r * w * jnp.cos(w * t), ydot=r * w * jnp.sin(w * t))
    if isinstance(traj, Line):
        c, s = jnp.cos(traj.heading), jnp.sin(traj.heading)
        return RefPoint(x=traj.speed * t * c, y=traj.speed * t * s, xdot=traj.speed * c,
                        ydot=traj.speed * s)
    w = traj.Omega
    return RefPoint(
        x=traj.A * jnp.sin(w * t),
        y=traj.B * jnp.sin(2.0 * w * t),
        xdot=traj.A * w * jnp.cos(w * t),
        ydot=2.0 * traj.B * w * jnp.cos(2.0 * w * t),
    )


def reference_and_rate(traj, t):
    """``(r, r')``: the reference at ``t`` and its exact time derivative (accelerations in
    ``r'.xdot``, ``r'.ydot``), by one forward-mode derivative of :func:`reference`."""
    return jax.jvp(lambda t_: reference(traj, t_), (t,), (jnp.ones_like(t),))


def start_heading(traj):
    """``phi0 = atan2(y_d'(0), x_d'(0))``: the start heads along the reference."""
    r = reference(traj, 0.0)
    return jnp.arctan2(r.ydot, r.xdot)


# --- a path from the user ----------------------------------------------------------------------


#: The largest waypoint coordinate, |x| and |y| [m]: a tenth of ``Scenario.divergence_bound``'s
#: default (1e6, beyond which a state counts as diverged), so that a robot following the path, its
#: tracking error and the spline's overshoot between knots stay well inside it; and float32 still
#: resolves 8 mm there. 100 km from the origin is more than a robot drives; shift the origin of
#: coordinates from a map (UTM, ...) to near the path.
MAX_COORDINATE_M = 1e5
#: The largest waypoint time, |t| [s] (31 years): a horizon reaches it only with a step over 1 s
#: (``T / dt <= 10^9`` steps).
MAX_TIME_S = 1e9
#: The least spacing of consecutive waypoint times [s] (a 1 GHz path): with the coordinate bound
#: it keeps every coefficient far from overflowing, in float32 too (below 1e33).
MIN_STEP_S = 1e-9


def _natural_splines(t: np.ndarray, *ys: np.ndarray) -> list[np.ndarray]:
    """Coefficients ``(M - 1, 4)`` of the natural cubic spline through ``(t, y)`` (second
    derivative zero at both ends), one array for each ``y`` of ``ys``, in ``O(M)`` time and memory.

    The second derivatives ``K`` at the knots solve the tridiagonal system
    ``h[i-1] K[i-1] + 2 (h[i-1] + h[i]) K[i] + h[i] K[i+1] = 6 (s[i] - s[i-1])`` (``h``: the steps of
    ``t``, ``s``: the chords' slopes) at the interior knots, ``K`` zero at the ends. It is strictly
    diagonally dominant, so Gaussian elimination without pivoting (the Thomas algorithm) is stable;
    the elimination depends on ``t`` only and is shared by every ``y``. The recurrences are
    sequential: loops over Python floats (IEEE double, rounded as NumPy's elementwise operations),
    about 2 s for x and y of 10^6 knots."""
    m = len(t)
    h = np.diff(t)
    sub, sup = h[:-1].tolist(), h[1:].tolist()  # row i's h[i-1] and h[i], i = 1 .. m-2
    d = (2.0 * (h[:-1] + h[1:])).tolist()  # the diagonal, made the pivots by the elimination
    n = m - 2
    f = [0.0] * n  # the elimination's factors
    for i in range(1, n):
        f[i] = sub[i] / d[i - 1]
        d[i] = d[i] - f[i] * sup[i - 1]
    out = []
    for y in ys:
        s = (y[1:] - y[:-1]) / h
        r = (6.0 * (s[1:] - s[:-1])).tolist()
        for i in range(1, n):
            r[i] = r[i] - f[i] * r[i - 1]
        curv = [0.0] * m
        k = 0.0
        for i in range(n - 1, -1, -1):
            k = (r[i] - sup[i] * k) / d[i]
            curv[i + 1] = k
        K = np.asarray(curv)  # second derivatives at the knots
        b = (y[1:] - y[:-1]) / h - h * (2.0 * K[:-1] + K[1:]) / 6.0
        out.append(np.stack([y[:-1], b, 0.5 * K[:-1], (K[1:] - K[:-1]) / (6.0 * h)], axis=1))
    return out


def waypoints(t, x, y) -> Waypoints:
    """The natural cubic spline through the points ``(t_i, x_i, y_i)``: at least 3, every value
    finite, ``|t| <=`` :data:`MAX_TIME_S`, ``|x|, |y| <=`` :data:`MAX_COORDINATE_M`, ``t``
    increasing by at least :data:`MIN_STEP_S`; any number of points (``O(M)`` to build, ``O(log
    M)`` to evaluate). A ``ValueError`` names the first row (counted from 1) that breaks a rule."""
    t, x, y = (np.asarray(v, dtype=np.float64) for v in (t, x, y))
    if not (t.ndim == x.ndim == y.ndim == 1 and len(t) == len(x) == len(y)):
        raise ValueError("waypoints: t, x and y must be three columns of the same length")
    if len(t) < 3:
        raise ValueError(f"waypoints: need at least 3 points, got {len(t)}")
    for name, v, bound, unit in (("t", t, MAX_TIME_S, "s"), ("x", x, MAX_COORDINATE_M, "m"),
                                 ("y", y, MAX_COORDINATE_M, "m")):
        ok = np.abs(v) <= bound  # False for NaN too
        if not np.all(ok):
            i = int(np.argmin(ok))
            raise ValueError(f"waypoints: {name} must be finite and within [-{bound:g}, {bound:g}] "
                             f"{unit}; row {i + 1} has {name} = {float(v[i])!r}")
    if not np.all(np.diff(t) > 0):
        i = int(np.argmin(np.diff(t) > 0)) + 1
        raise ValueError(f"waypoints: t must increase strictly; row {i + 1} has t = {t[i]:g} after "
                         f"{t[i - 1]:g}")
    if not np.all(np.diff(t) >= MIN_STEP_S):
        i = int(np.argmin(np.diff(t) >= MIN_STEP_S)) + 1
        raise ValueError(f"waypoints: consecutive t must be at least {MIN_STEP_S:g} s apart; row "
                         f"{i + 1} has t = {float(t[i])!r} after {float(t[i - 1])!r}")
    cx, cy = _natural_splines(t, x, y)
    return Waypoints(t=t, cx=cx, cy=cy)


def read_waypoints(path) -> Waypoints:
    """A waypoint file: CSV with a header naming the columns ``t,x,y`` (SI units: s, m, m)."""
    import pandas as pd

    p = pathlib.Path(path)
    if not p.is_file():
        raise ValueError(f"waypoint file {str(p)!r} does not exist")
    try:
        df = pd.read_csv(p)
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"waypoint file {str(p)!r} is not a CSV table ({e})") from None
    missing = [c for c in ("t", "x", "y") if c not in df.columns]
    if missing:
        raise ValueError(f"waypoint file {str(p)!r} needs the columns t, x, y; missing "
                         f"{', '.join(missing)}")
    try:
        cols = [pd.to_numeric(df[c]).to_numpy(np.float64) for c in ("t", "x", "y")]
    except (ValueError, TypeError):
        raise ValueError(f"waypoint file {str(p)!r}: t, x, y must be numbers") from None
    try:
        return waypoints(*cols)
    except ValueError as e:
        raise ValueError(f"waypoint file {str(p)!r}: {str(e).removeprefix('waypoints: ')}") from None


def path_from_name(name) -> NamedTuple:
    """``figure8``, ``circle``, ``line`` (default parameters) or a waypoint ``FILE.csv``."""
    name = str(name)
    if name in PATHS:
        return PATHS[name]()
    if name.endswith(".csv"):
        return read_waypoints(name)
    raise ValueError(f"unknown reference {name!r}; choose from {', '.join(PATHS)} or a FILE.csv "
                     "of waypoints t,x,y")
