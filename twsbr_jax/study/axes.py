"""Sweep axes: the values a swept leaf takes over the samples.

Seven typed axes, each checked when built (one clear ``ValueError``):

* :class:`Values` ``(v1, v2, ...)``: the given points (one of them: a fixed value);
* :class:`Grid` ``(lo, hi, n)``: ``n`` evenly spaced points, both ends included;
* :class:`Uniform` ``(lo, hi)``, :class:`LogUniform` ``(lo, hi)`` and :class:`Normal`
  ``(mean, std)``: Monte-Carlo distributions;
* :class:`TruncNormal` ``(mean, std, lo, hi)`` (a normal restricted to ``[lo, hi]``, either end
  may be infinite) and :class:`LogNormal` ``(median, sigma)`` (``median * exp(sigma * Z)``):
  distributions for quantities that must stay in a range or positive (a mass).

The deterministic axes (values, grids) span a product over the samples; each random axis gets
one draw per sample, a function of the sweep's seed, the axis's result column (not its position
among the arguments) and the sample's index (:func:`draw`), so a sample's values do not depend
on what else the sweep holds or on how it is split into chunks.

The command line's text grammar (``VALUE``, ``V1,V2,...``, ``LO:HI:COUNT``, ``uniform:LO:HI``,
``loguniform:LO:HI``, ``normal:MEAN:STD``, ``truncnormal:MEAN:STD:LO:HI`` (``LO``, ``HI`` may be
``-inf``, ``inf``), ``lognormal:MEDIAN:SIGMA``) is read into these objects by :func:`parse_axis`, which
only the command line and study files use; :meth:`text` writes it back.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import zlib
from typing import Any, ClassVar, Union, cast

import numpy as np

from twsbr_jax.core import validate
from twsbr_jax.study.box import Dim, Domain

__all__ = ["Values", "Grid", "Uniform", "LogUniform", "Normal", "TruncNormal", "LogNormal", "AxisLike",
           "is_axis", "as_axis", "parse_axis", "axis_from_json", "Q_CLIP"]

#: A quantile function's ``q`` is taken in ``[Q_CLIP, 1 - Q_CLIP]`` where the axis's tails are
#: unbounded (a normal's inverse CDF is infinite at 0 and 1): about ``+-6.4`` standard deviations.
Q_CLIP = 1e-10


def _phi(z):
    """The standard-normal CDF, float64 (jax's ``ndtr``: exact in the lower tail)."""
    from jax.scipy.special import ndtr

    return np.asarray(ndtr(np.asarray(z, np.float64)), np.float64)


def _phi_inv(p):
    from jax.scipy.special import ndtri

    return np.asarray(ndtri(np.asarray(p, np.float64)), np.float64)


def _normal_of_unit(q):
    """``Phi^-1(q)`` of unit samples clipped to ``[Q_CLIP, 1 - Q_CLIP]`` (scipy's ``ndtri``: only a
    sensitivity analysis asks an axis for quantiles, and scipy comes with its SALib)."""
    from scipy.special import ndtri

    return ndtri(np.clip(np.asarray(q, np.float64), Q_CLIP, 1.0 - Q_CLIP))


def _shortest(x: float) -> str:
    """``x`` as an axis's text writes it (``%g``)."""
    return f"{x:g}"


def _number(what: str, x) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise ValueError(f"{what} must be a number, got {x!r}")
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {x!r}")
    return x


class _Axis:
    """What every axis has: ``random``, ``points()`` (deterministic axes), ``support()``,
    ``text()`` and ``to_json()``."""

    random: ClassVar[bool] = False
    kind: ClassVar[str] = ""

    def text(self) -> str:
        raise NotImplementedError

    def points(self) -> np.ndarray:
        raise TypeError(f"{self!r} is random: it has no grid points")

    @property
    def count(self) -> int:
        return len(self.points())

    @property
    def fixed(self) -> bool:
        """One value, the same for every sample."""
        return not self.random and self.count == 1

    def support(self) -> tuple[float, float]:
        """Smallest and largest value the axis can give."""
        p = self.points()
        return float(p.min()), float(p.max())

    def to_json(self) -> dict:
        fields = dataclasses.fields(cast(Any, self))  # each axis (a subclass) is a dataclass
        return {"axis": self.kind, **{f.name: getattr(self, f.name) for f in fields}}

    # -- what the analyses ask of an axis (twsbr_jax.analysis): one Dim, value or coordinate per
    # column the axis owns (every axis here owns one column)

    def dims(self, column: str, domain: Domain) -> tuple[Dim, ...]:
        """The worst-case search's box over the axis's column(s): here the set of its points."""
        return (Dim.over(column, "set", 0.0, 0.0, domain, tuple(float(v) for v in np.unique(self.points()))),)

    def ppf(self, q) -> np.ndarray:
        """The values at unit samples ``q`` in ``(0, 1)``: the quantile function (inverse CDF)."""
        raise ValueError(f"{self.text()!r} is not a distribution: it has no quantile function")

    def from_normal(self, z) -> np.ndarray:
        """The values at standard-normal coordinates ``z``: ``F^-1(Phi(z))``, computed in
        whichever tail keeps its digits."""
        raise ValueError(f"{self.text()!r} is not a distribution: it has no map from standard-normal space")

    def gradient_dims(self, column: str, domain: Domain) -> tuple[Dim, ...]:
        """The gradient program's coordinate(s) of the axis: here linear over its support at the
        ``Q_CLIP`` quantiles."""
        lo, hi = self.ppf(np.asarray([Q_CLIP, 1 - Q_CLIP]))
        return (Dim.over(column, "lin", float(lo), float(hi), domain),)

    #: Whether :meth:`poincare_term` is known (DGSM's bound on the total index).
    poincare: ClassVar[bool] = False

    def poincare_term(self, grad: np.ndarray, dim: Dim) -> float:
        """``C nu``: the Poincare constant times the mean squared derivative, from the derivatives
        ``grad`` in the unit coordinate of ``dim`` (:meth:`gradient_dims`)."""
        raise ValueError(f"no Poincare constant for {self.text()!r}")


@dataclasses.dataclass(frozen=True, init=False)
class Values(_Axis):
    """The given values, in order; ``Values(x)`` is the fixed value ``x``."""

    values: tuple[float, ...]
    kind: ClassVar[str] = "values"

    def __init__(self, *values):
        if len(values) == 1 and isinstance(values[0], (list, tuple, np.ndarray)):
            values = tuple(values[0])
        if not values:
            raise ValueError("Values() needs at least one value")
        object.__setattr__(self, "values", tuple(_number("Values: each value", v) for v in values))

    def points(self) -> np.ndarray:
        return np.asarray(self.values, np.float64)

    def text(self) -> str:
        return ",".join(_shortest(v) for v in self.values)

    def to_json(self) -> dict:
        return {"axis": "values", "values": list(self.values)}

    def __repr__(self) -> str:
        return f"Values({', '.join(repr(v) for v in self.values)})"


@dataclasses.dataclass(frozen=True)
class Grid(_Axis):
    """``n`` evenly spaced points from ``lo`` to ``hi``, both included."""

    lo: float
    hi: float
    n: int
    kind: ClassVar[str] = "grid"

    def __post_init__(self) -> None:
        lo, hi = _number("Grid: lo", self.lo), _number("Grid: hi", self.hi)
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 1:
            raise ValueError(f"Grid: n must be a whole number >= 1, got {self.n!r}")
        if self.n > 1 and not lo < hi:
            raise ValueError(f"Grid({lo:g}, {hi:g}, {self.n}) needs lo < hi")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "n", int(self.n))

    def points(self) -> np.ndarray:
        return np.linspace(self.lo, self.hi, self.n)

    def dims(self, column: str, domain: Domain) -> tuple[Dim, ...]:
        """``[lo, hi]``; on an integer column the set of its points."""
        return super().dims(column, domain) if domain.integer else (Dim.over(column, "lin", self.lo, self.hi, domain),)

    def text(self) -> str:
        return f"{_shortest(self.lo)}:{_shortest(self.hi)}:{self.n}"


@dataclasses.dataclass(frozen=True)
class _Range(_Axis):
    """A random axis over ``[lo, hi)`` (``positive``: ``0 < lo`` too)."""

    lo: float
    hi: float
    random: ClassVar[bool] = True
    positive: ClassVar[bool] = False

    def __post_init__(self) -> None:
        name = type(self).__name__
        lo, hi = _number(f"{name}: lo", self.lo), _number(f"{name}: hi", self.hi)
        if not (lo < hi and (lo > 0 or not self.positive)):
            raise ValueError(f"{name}({lo:g}, {hi:g}) needs {'0 < lo < hi' if self.positive else 'lo < hi'}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    def support(self) -> tuple[float, float]:
        return self.lo, self.hi

    def text(self) -> str:
        return f"{self.kind}:{_shortest(self.lo)}:{_shortest(self.hi)}"

    #: the box's coordinate: ``lin`` or ``log``
    coordinate: ClassVar[str] = "lin"
    poincare: ClassVar[bool] = True

    def dims(self, column: str, domain: Domain) -> tuple[Dim, ...]:
        """``[lo, hi]`` (log-uniform: in log space)."""
        return (Dim.over(column, self.coordinate, self.lo, self.hi, domain),)

    def gradient_dims(self, column: str, domain: Domain) -> tuple[Dim, ...]:
        return self.dims(column, domain)

    def poincare_term(self, grad: np.ndarray, dim: Dim) -> float:
        """Uniform in the unit coordinate: the Poincare constant of ``[0, 1]`` is ``1 / pi^2``."""
        return float(np.mean(grad ** 2)) / math.pi ** 2


@dataclasses.dataclass(frozen=True)
class Uniform(_Range):
    """Uniform on ``[lo, hi)``."""

    kind: ClassVar[str] = "uniform"

    def ppf(self, q) -> np.ndarray:
        return np.asarray(self.lo + np.asarray(q, np.float64) * (self.hi - self.lo), np.float64)

    def from_normal(self, z) -> np.ndarray:
        return self.lo + (self.hi - self.lo) * _phi(z)


@dataclasses.dataclass(frozen=True)
class LogUniform(_Range):
    """``exp(U)`` with ``U`` uniform on ``[log lo, log hi)``; ``0 < lo < hi``."""

    kind: ClassVar[str] = "loguniform"
    positive: ClassVar[bool] = True
    coordinate: ClassVar[str] = "log"

    def ppf(self, q) -> np.ndarray:
        q = np.asarray(q, np.float64)
        return np.asarray(np.exp(math.log(self.lo) + q * (math.log(self.hi) - math.log(self.lo))), np.float64)

    def from_normal(self, z) -> np.ndarray:
        return np.exp(math.log(self.lo) + (math.log(self.hi) - math.log(self.lo)) * _phi(z))


@dataclasses.dataclass(frozen=True)
class Normal(_Axis):
    """Normal with ``mean`` and standard deviation ``std >= 0`` (unbounded: a positive quantity
    is checked once drawn)."""

    mean: float
    std: float
    random: ClassVar[bool] = True
    kind: ClassVar[str] = "normal"

    def __post_init__(self) -> None:
        mean, std = _number("Normal: mean", self.mean), _number("Normal: std", self.std)
        if std < 0:
            raise ValueError(f"Normal({mean:g}, {std:g}) needs std >= 0")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "std", std)

    def support(self) -> tuple[float, float]:
        return (self.mean, self.mean) if self.std == 0 else (-math.inf, math.inf)

    def text(self) -> str:
        return f"normal:{_shortest(self.mean)}:{_shortest(self.std)}"

    def ppf(self, q) -> np.ndarray:
        return np.asarray(self.mean + self.std * _normal_of_unit(q), np.float64)

    def from_normal(self, z) -> np.ndarray:
        return self.mean + self.std * np.asarray(z, np.float64)

    def dims(self, column: str, domain: Domain) -> tuple[Dim, ...]:
        """``mean +- 3 std``, clipped to the domain."""
        return (Dim.over(column, "lin", self.mean - 3 * self.std, self.mean + 3 * self.std, domain).clipped(),)

    def gradient_dims(self, column: str, domain: Domain) -> tuple[Dim, ...]:
        """``mean +- 3 std``, not clipped (the map's tails lie outside ``[0, 1]``)."""
        if self.std == 0:
            raise ValueError(f"{column}: {self.text()!r} has no spread")
        return (Dim.over(column, "lin", self.mean - 3 * self.std, self.mean + 3 * self.std, domain),)

    poincare: ClassVar[bool] = True

    def poincare_term(self, grad: np.ndarray, dim: Dim) -> float:
        """``std^2 nu``, ``nu`` the mean squared derivative in ``x``."""
        return self.std ** 2 * float(np.mean((grad / (dim.hi - dim.lo)) ** 2))


@dataclasses.dataclass(frozen=True)
class TruncNormal(_Axis):
    """A normal of ``mean`` and ``std > 0`` restricted to ``[lo, hi]`` (its density renormalised):
    ``lo`` may be ``-inf``, ``hi`` ``inf``, not both (that is :class:`Normal`). ``mean`` need not
    lie in ``[lo, hi]``. Drawn by the inverse CDF of a uniform draw (the upper tail by symmetry,
    so a truncation far in either tail keeps its precision): scipy's
    ``truncnorm((lo - mean) / std, (hi - mean) / std, loc=mean, scale=std)``."""

    mean: float
    std: float
    lo: float
    hi: float
    random: ClassVar[bool] = True
    kind: ClassVar[str] = "truncnormal"

    def __post_init__(self) -> None:
        mean, std = _number("TruncNormal: mean", self.mean), _number("TruncNormal: std", self.std)
        lo, hi = (_bound(f"TruncNormal: {w}", v) for w, v in (("lo", self.lo), ("hi", self.hi)))
        if not std > 0:
            raise ValueError(f"TruncNormal({mean:g}, {std:g}, {lo:g}, {hi:g}) needs std > 0")
        if not lo < hi or (lo == -math.inf and hi == math.inf):
            raise ValueError(f"TruncNormal({mean:g}, {std:g}, {lo:g}, {hi:g}) needs lo < hi, at "
                             "least one of them finite (else use Normal)")
        a, b = (lo - mean) / std, (hi - mean) / std
        if min(abs(a), abs(b)) > 30 and a * b > 0:  # Phi of both ends rounds to the same number
            raise ValueError(f"TruncNormal({mean:g}, {std:g}, {lo:g}, {hi:g}): [lo, hi] lies more "
                             "than 30 standard deviations from the mean")
        for f, v in (("mean", mean), ("std", std), ("lo", lo), ("hi", hi)):
            object.__setattr__(self, f, v)

    def support(self) -> tuple[float, float]:
        return self.lo, self.hi

    def quantile(self, q: float) -> float:
        """The ``q``-quantile (``0 <= q <= 1``), by the same inverse CDF as the draws."""
        nd = statistics.NormalDist()
        a, b = (self.lo - self.mean) / self.std, (self.hi - self.mean) / self.std
        flip = a > 0
        lo, hi = (-b, -a) if flip else (a, b)
        plo, phi = (0.5 * math.erfc(-x / math.sqrt(2.0)) for x in (lo, hi))  # exact in the lower tail
        p = plo + ((1 - q) if flip else q) * (phi - plo)
        t = nd.inv_cdf(min(max(p, 1e-300), 1 - 1e-16))
        return self.mean + self.std * min(max(-t if flip else t, a), b)

    def text(self) -> str:
        return f"truncnormal:{_shortest(self.mean)}:{_shortest(self.std)}:{_shortest(self.lo)}:{_shortest(self.hi)}"

    def from_normal(self, z) -> np.ndarray:
        z = np.asarray(z, np.float64)
        a, b = (self.lo - self.mean) / self.std, (self.hi - self.mean) / self.std
        pa, pb, qa, qb = _phi([a, b, -a, -b])
        mass = qa - qb if a > 0 else pb - pa  # Phi(b) - Phi(a), from the tail it is small in
        lower = _phi_inv(pa + _phi(z) * mass)  # from below: exact as z -> -inf
        upper = -_phi_inv(qb + _phi(-z) * mass)  # from above: exact as z -> inf
        t = np.where(z < 0, lower, upper)
        return self.mean + self.std * np.clip(t, a, b)

    def ppf(self, q) -> np.ndarray:
        return np.asarray(self.from_normal(_normal_of_unit(q)), np.float64)

    def dims(self, column: str, domain: Domain) -> tuple[Dim, ...]:
        """Its truncation clipped to ``mean +- 3 std`` (where the two do not overlap, its 0.135 %
        to 99.865 % quantiles), clipped to the domain."""
        lo, hi = max(self.lo, self.mean - 3 * self.std), min(self.hi, self.mean + 3 * self.std)
        if not lo < hi:  # the truncation lies beyond 3 std of the mean
            lo, hi = self.quantile(0.00135), self.quantile(0.99865)
        return (Dim.over(column, "lin", lo, hi, domain).clipped(),)

    def to_json(self) -> dict:
        """Infinite bounds as the strings ``"-inf"``, ``"inf"`` (strict JSON has no infinity)."""
        def b(x: float):
            return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")

        return {"axis": "truncnormal", "mean": self.mean, "std": self.std, "lo": b(self.lo),
                "hi": b(self.hi)}


@dataclasses.dataclass(frozen=True)
class LogNormal(_Axis):
    """``median * exp(sigma * Z)``, ``Z`` standard normal: ``log`` of the value is normal with
    mean ``log(median)`` and standard deviation ``sigma`` (``median > 0``, ``sigma >= 0``); every
    value is positive. scipy's ``lognorm(s=sigma, scale=median)``; its mean is
    ``median * exp(sigma**2 / 2)``. (A ``sigma`` of 0.1 is a spread of about 10 %.)"""

    median: float
    sigma: float
    random: ClassVar[bool] = True
    kind: ClassVar[str] = "lognormal"

    def __post_init__(self) -> None:
        m, s = _number("LogNormal: median", self.median), _number("LogNormal: sigma", self.sigma)
        if not (m > 0 and s >= 0):
            raise ValueError(f"LogNormal({m:g}, {s:g}) needs median > 0 and sigma >= 0")
        object.__setattr__(self, "median", m)
        object.__setattr__(self, "sigma", s)

    def support(self) -> tuple[float, float]:
        """``(median, median)`` for ``sigma = 0``, else ``(0, inf)`` (0 itself is never drawn)."""
        return (self.median, self.median) if self.sigma == 0 else (0.0, math.inf)

    def text(self) -> str:
        return f"lognormal:{_shortest(self.median)}:{_shortest(self.sigma)}"

    def from_normal(self, z) -> np.ndarray:
        return self.median * np.exp(self.sigma * np.asarray(z, np.float64))

    def ppf(self, q) -> np.ndarray:
        return np.asarray(self.from_normal(_normal_of_unit(q)), np.float64)

    def dims(self, column: str, domain: Domain) -> tuple[Dim, ...]:
        """The 0.135 % and 99.865 % quantiles (a normal's mean -/+ 3 std, in log space)."""
        return (Dim.over(column, "log", self.median * math.exp(-3 * self.sigma),
                         self.median * math.exp(3 * self.sigma), domain),)


def _bound(what: str, x) -> float:
    """A truncation bound: a number, ``inf`` or ``-inf`` allowed (not NaN)."""
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise ValueError(f"{what} must be a number, got {x!r}")
    x = float(x)
    if math.isnan(x):
        raise ValueError(f"{what} must not be NaN")
    return x


Axis = Union[Values, Grid, Uniform, LogUniform, Normal, TruncNormal, LogNormal]
#: A swept leaf: a plain number (a fixed value) or an axis.
AxisLike = Union[float, Axis]
_KINDS: dict[str, type] = {"values": Values, "grid": Grid, "uniform": Uniform,
                           "loguniform": LogUniform, "normal": Normal, "truncnormal": TruncNormal,
                           "lognormal": LogNormal}


def is_axis(x) -> bool:
    return isinstance(x, _Axis)


def as_axis(x, what: str = "value") -> Axis:
    """An axis as it is, a number as the fixed value ``Values(x)``."""
    if is_axis(x):
        return x
    return Values(_number(what, x))


def axis_from_json(d: dict) -> Axis:
    d = dict(d)
    cls = _KINDS.get(d.pop("axis", None))
    if cls is None:
        raise ValueError(f"unknown axis {d!r}")
    if cls is Values:
        return Values(*d["values"])
    if cls is TruncNormal:
        d = {k: (float(v) if v in ("inf", "-inf") else v) for k, v in d.items()}
    return cls(**d)


def _column_key(seed: int, column: str):
    import jax

    return jax.random.fold_in(jax.random.PRNGKey(seed), zlib.crc32(column.encode()))


def _draw_program():
    import jax
    import jax.numpy as jnp

    @jax.jit
    def draw(key, index, kind, a, b):
        def one(i):
            k = jax.random.fold_in(key, i)
            u = jax.random.uniform(k, (), jnp.float64)
            z = jax.random.normal(k, (), jnp.float64)
            return jnp.where(kind == 0, a + (b - a) * u,
                             jnp.where(kind == 1, jnp.exp(jnp.log(a) + (jnp.log(b) - jnp.log(a)) * u),
                                       a + b * z))

        return jax.vmap(one)(index)

    return draw


def _shaped_draw_program():
    # the truncated and log-normal axes' draws: a program apart from _draw_program's, so the
    # uniform, log-uniform and normal draws stay bit-identical to what they were
    import jax
    import jax.numpy as jnp
    from jax.scipy.special import ndtr, ndtri

    @jax.jit
    def draw(key, index, kind, a, b, c, d):
        # kind 0: truncated normal (mean a, std b, bounds c, d); 1: log-normal (median a, sigma b)
        alpha, beta = (c - a) / b, (d - a) / b
        flip = alpha > 0  # the upper tail: draw its mirror image, where ndtr keeps its digits
        lo, hi = jnp.where(flip, -beta, alpha), jnp.where(flip, -alpha, beta)
        plo, phi = ndtr(lo), ndtr(hi)

        def one(i):
            k = jax.random.fold_in(key, i)
            u = jax.random.uniform(k, (), jnp.float64)
            z = jax.random.normal(k, (), jnp.float64)
            t = ndtri(plo + u * (phi - plo))
            t = jnp.clip(jnp.where(flip, -t, t), alpha, beta)
            return jnp.where(kind == 0, a + b * t, a * jnp.exp(b * z))

        return jax.vmap(one)(index)

    return draw


_DRAW: list[Any] = []
_SHAPED: list[Any] = []


def draw(axis: Axis, seed: int, column: str, index) -> np.ndarray:
    """The values of a random ``axis`` for the samples ``index`` (integers), float64: each a
    function of ``seed``, the axis's result ``column`` and the sample's index only. Needs JAX's
    64-bit mode (the command line sets it)."""
    if not validate.x64_enabled():
        raise ValueError("drawing Monte-Carlo axes needs JAX's 64-bit mode: "
                           "jax.config.update('jax_enable_x64', True) before computing anything")
    if not _DRAW:
        _DRAW.append(_draw_program())
    if not _SHAPED:
        _SHAPED.append(_shaped_draw_program())
    index = np.asarray(index, np.int64)
    if index.size and (index.min() < 0 or index.max() >= 2**32):
        raise ValueError(f"sample indices must lie in [0, 2**32), got {index.min()}..{index.max()}")
    # every index is drawn at lane (i mod _BLOCK) of its own block of _BLOCK indices: XLA:CPU's
    # vectorised normal (erfinv) rounds by the lane an element sits in, so a value must not
    # depend on where its index sits in the array asked for (a part of a table is the whole's rows)
    blocks, where = np.unique(index // _BLOCK, return_inverse=True)
    lanes = (blocks[:, None] * _BLOCK + np.arange(_BLOCK)).astype(np.uint32)
    key = _column_key(seed, column)
    if isinstance(axis, TruncNormal):
        values = _SHAPED[0](key, lanes.ravel(), 0, axis.mean, axis.std, axis.lo, axis.hi)
    elif isinstance(axis, LogNormal):
        values = _SHAPED[0](key, lanes.ravel(), 1, axis.median, axis.sigma, 0.0, 1.0)
    else:
        if isinstance(axis, Normal):
            kind, a, b = 2, axis.mean, axis.std
        else:
            r = cast(_Range, axis)  # a random axis: Uniform or LogUniform
            kind, a, b = (0 if isinstance(r, Uniform) else 1), r.lo, r.hi
        values = _DRAW[0](key, lanes.ravel(), kind, a, b)
    values = np.asarray(values, np.float64)
    return values.reshape(len(blocks), _BLOCK)[where.reshape(index.shape), index % _BLOCK]


_BLOCK = 1024


# -- the text grammar (the command line and study files only) ---------------------------------




def parse_axis(name: str, text, *, positive: bool = False) -> Axis:
    """An axis from its text (or an axis object, checked as text is); ``positive`` demands every
    value be > 0 (masses). Errors name ``name``."""
    if is_axis(text):
        ax = text
        t = ax.text()
    else:
        if isinstance(text, (int, float)) and not isinstance(text, bool):
            text = repr(float(text))
        t = str(text).strip()
        ax = _parse_text(name, t)
    # a normal and a log-normal axis are checked once drawn; a truncated normal's draws lie
    # inside (lo, hi) but for rounding, so lo = 0 is a positive axis too
    lowest = ax.support()[0]
    if positive and not isinstance(ax, (Normal, LogNormal)) and (
            lowest < 0 if isinstance(ax, TruncNormal) else lowest <= 0):
        raise ValueError(f"{name}: values must be > 0, got {t!r}")
    return ax


def _parse_text(name: str, t: str) -> Axis:
    parts = t.split(":")
    if len(parts) == 1 and "," in t:
        return Values(*(validate.text_number(name, p, t) for p in t.split(",")))
    if len(parts) == 1:
        return Values(validate.text_number(name, parts[0], t))
    if parts[0] in ("truncnormal", "lognormal"):
        return _parse_shaped(name, t, parts)
    if len(parts) == 3 and parts[0] in ("uniform", "loguniform", "normal"):
        lo, hi = validate.text_number(name, parts[1], t), validate.text_number(name, parts[2], t)
        kind = parts[0]
        if kind == "normal":
            if hi < 0:
                raise ValueError(f"{name}: the standard deviation in {t!r} must be >= 0")
            return Normal(lo, hi)
        if not lo < hi:
            raise ValueError(f"{name}: {t!r} needs LO < HI")
        if kind == "loguniform" and lo <= 0:
            raise ValueError(f"{name}: loguniform needs LO > 0, got {t!r}")
        return Uniform(lo, hi) if kind == "uniform" else LogUniform(lo, hi)
    if len(parts) == 3:
        lo, hi = validate.text_number(name, parts[0], t), validate.text_number(name, parts[1], t)
        try:
            n = int(parts[2])
        except ValueError:
            raise ValueError(f"{name}: COUNT {parts[2]!r} in {t!r} is not an integer") from None
        if n < 1:
            raise ValueError(f"{name}: COUNT in {t!r} must be >= 1")
        if n > 1 and not lo < hi:
            raise ValueError(f"{name}: grid {t!r} needs LO < HI")
        return Grid(lo, hi, n)
    raise ValueError(f"{name}: cannot read {t!r}; expected VALUE, V1,V2,..., LO:HI:COUNT, "
                     "uniform:LO:HI, loguniform:LO:HI, normal:MEAN:STD, "
                     "truncnormal:MEAN:STD:LO:HI or lognormal:MEDIAN:SIGMA")


def _parse_shaped(name: str, t: str, parts: list[str]) -> Axis:
    """``truncnormal:MEAN:STD:LO:HI`` (``LO``, ``HI`` may be ``-inf``, ``inf``) or
    ``lognormal:MEDIAN:SIGMA``."""
    if parts[0] == "lognormal":
        if len(parts) != 3:
            raise ValueError(f"{name}: cannot read {t!r}; expected lognormal:MEDIAN:SIGMA")
        m, s = validate.text_number(name, parts[1], t), validate.text_number(name, parts[2], t)
        if not m > 0:
            raise ValueError(f"{name}: the median in {t!r} must be > 0")
        if s < 0:
            raise ValueError(f"{name}: sigma in {t!r} must be >= 0")
        return LogNormal(m, s)
    if len(parts) != 5:
        raise ValueError(f"{name}: cannot read {t!r}; expected truncnormal:MEAN:STD:LO:HI")
    mean, std = validate.text_number(name, parts[1], t), validate.text_number(name, parts[2], t)
    lo, hi = (float(p) if p.strip().lower() in ("inf", "+inf", "-inf")
              else validate.text_number(name, p, t) for p in parts[3:])
    if not std > 0:
        raise ValueError(f"{name}: the standard deviation in {t!r} must be > 0")
    if not lo < hi or (lo == -math.inf and hi == math.inf):
        raise ValueError(f"{name}: {t!r} needs LO < HI, at least one of them finite "
                         "(else use normal:MEAN:STD)")
    try:
        return TruncNormal(mean, std, lo, hi)
    except ValueError as e:
        raise ValueError(f"{name}: {e}") from None


def check_positive(name: str, values: np.ndarray, text: str) -> None:
    if np.any(values <= 0):
        raise ValueError(f"{name}: {text!r} drew {int(np.sum(values <= 0))} non-positive value(s); "
                         "use loguniform or a smaller spread")
