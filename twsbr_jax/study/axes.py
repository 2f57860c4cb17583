"""Sweep axes: the values a swept leaf takes over the samples.

Five typed axes, each checked when built (one clear ``ValueError``):

* :class:`Values` ``(v1, v2, ...)``: the given points (one of them: a fixed value);
* :class:`Grid` ``(lo, hi, n)``: ``n`` evenly spaced points, both ends included;
* :class:`Uniform` ``(lo, hi)``, :class:`LogUniform` ``(lo, hi)`` and :class:`Normal`
  ``(mean, std)``: Monte-Carlo distributions.

The deterministic axes (values, grids) span a product over the samples; each random axis gets
one draw per sample, a function of the sweep's seed, the axis's result column (not its position
among the arguments) and the sample's index (:func:`draw`), so a sample's values do not depend
on what else the sweep holds or on how it is split into chunks.

The command line's text grammar (``VALUE``, ``V1,V2,...``, ``LO:HI:COUNT``, ``uniform:LO:HI``,
``loguniform:LO:HI``, ``normal:MEAN:STD``) is read into these objects by :func:`parse_axis`, which
only the command line and study files use; :meth:`text` writes it back.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from typing import Any, ClassVar, Union, cast

import numpy as np

from twsbr_jax.core import validate

__all__ = ["Values", "Grid", "Uniform", "LogUniform", "Normal", "AxisLike", "is_axis", "as_axis",
           "parse_axis", "axis_from_json"]


def _g(x: float) -> str:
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
        return ",".join(_g(v) for v in self.values)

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

    def text(self) -> str:
        return f"{_g(self.lo)}:{_g(self.hi)}:{self.n}"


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
        return f"{self.kind}:{_g(self.lo)}:{_g(self.hi)}"


@dataclasses.dataclass(frozen=True)
class Uniform(_Range):
    """Uniform on ``[lo, hi)``."""

    kind: ClassVar[str] = "uniform"


@dataclasses.dataclass(frozen=True)
class LogUniform(_Range):
    """``exp(U)`` with ``U`` uniform on ``[log lo, log hi)``; ``0 < lo < hi``."""

    kind: ClassVar[str] = "loguniform"
    positive: ClassVar[bool] = True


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
        return f"normal:{_g(self.mean)}:{_g(self.std)}"


Axis = Union[Values, Grid, Uniform, LogUniform, Normal]
#: A swept leaf: a plain number (a fixed value) or an axis.
AxisLike = Union[float, Axis]
_KINDS: dict[str, type] = {"values": Values, "grid": Grid, "uniform": Uniform,
                           "loguniform": LogUniform, "normal": Normal}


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


_DRAW: list[Any] = []


def draw(axis: Axis, seed: int, column: str, index) -> np.ndarray:
    """The values of a random ``axis`` for the samples ``index`` (integers), float64: each a
    function of ``seed``, the axis's result ``column`` and the sample's index only. Needs JAX's
    64-bit mode (the command line sets it)."""
    if not validate.x64_enabled():
        raise ValueError("drawing Monte-Carlo axes needs JAX's 64-bit mode: "
                           "jax.config.update('jax_enable_x64', True) before computing anything")
    if not _DRAW:
        _DRAW.append(_draw_program())
    index = np.asarray(index, np.int64)
    if index.size and (index.min() < 0 or index.max() >= 2**32):
        raise ValueError(f"sample indices must lie in [0, 2**32), got {index.min()}..{index.max()}")
    if isinstance(axis, Normal):
        kind, a, b = 2, axis.mean, axis.std
    else:
        r = cast(_Range, axis)  # a random axis: Uniform or LogUniform
        kind, a, b = (0 if isinstance(r, Uniform) else 1), r.lo, r.hi
    # every index is drawn at lane (i mod _BLOCK) of its own block of _BLOCK indices: XLA:CPU's
    # vectorised normal (erfinv) rounds by the lane an element sits in, so a value must not
    # depend on where its index sits in the array asked for (a part of a table is the whole's rows)
    blocks, where = np.unique(index // _BLOCK, return_inverse=True)
    lanes = (blocks[:, None] * _BLOCK + np.arange(_BLOCK)).astype(np.uint32)
    values = np.asarray(_DRAW[0](_column_key(seed, column), lanes.ravel(), kind, a, b), np.float64)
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
    if positive and not isinstance(ax, Normal) and ax.support()[0] <= 0:
        raise ValueError(f"{name}: values must be > 0, got {t!r}")
    return ax


def _parse_text(name: str, t: str) -> Axis:
    parts = t.split(":")
    if len(parts) == 1 and "," in t:
        return Values(*(validate.text_number(name, p, t) for p in t.split(",")))
    if len(parts) == 1:
        return Values(validate.text_number(name, parts[0], t))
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
                     "uniform:LO:HI, loguniform:LO:HI or normal:MEAN:STD")


def check_positive(name: str, values: np.ndarray, text: str) -> None:
    if np.any(values <= 0):
        raise ValueError(f"{name}: {text!r} drew {int(np.sum(values <= 0))} non-positive value(s); "
                         "use loguniform or a smaller spread")
