"""The static types the layers share: the leaves of the model's pytrees, and the array shapes.

Typing only: nothing here takes part in a computation. The shape aliases are ``jaxtyping``
annotations for the type checker and the reader (``Float[Array, "*n"]``: a float array, a scalar
for one robot or ``(N,)`` for a batch of ``N``); at run time they are the plain ``jax.Array``, so
the package needs ``jaxtyping`` only where it is type-checked (the ``test`` extra), and checks no
shape at run time.

**Leaves.** The model's parameter pytrees (``PlantParams``, ``Hardware``, ``Channels``, the
reference paths, ``Scenario``) hold numbers: a Python float or an array. A sweep's space
(``twsbr_jax.study.plan.Space``) builds the same pytrees with sweep axes at some leaves
(``PlantParams(Mp=Uniform(3, 60))``). Each of these pytrees is generic in the type of its
non-float leaves, :data:`LeafT`: ``PlantParams`` alone (the default) is the numeric one that the
model computes with (floats and JAX arrays), ``PlantParams[ArrayLeaf]`` what an entry point
takes (NumPy arrays too), ``PlantParams[Leaf]`` what a space holds, whose leaves may be axes.
The axes live in ``study``, above the model; the layers below know them by the
:class:`SweepAxis` protocol.
"""

from __future__ import annotations

import os
from concurrent.futures import Future
from typing import TYPE_CHECKING, Any, Callable, Protocol, TypeVar, Union

import jax
import numpy as np

__all__ = ["Value", "ArrayLeaf", "SweepAxis", "Leaf", "LeafT", "Scalar", "BoolScalar", "Batch",
           "Series", "BoolSeries", "StrPath", "Executor"]

#: A number the model computes with: a Python float or a JAX array (a scalar for one robot,
#: ``(N,)`` for a batch of ``N``).
Value = Union[float, jax.Array]
#: What a caller may put at an array leaf of the entry points' pytrees: a JAX or a NumPy array
#: (the entry points make every leaf a JAX array).
ArrayLeaf = Union[jax.Array, np.ndarray]
#: A file or directory name.
StrPath = Union[str, os.PathLike[str]]


class Executor(Protocol):
    """What runs a task elsewhere: ``submit(fn, *args) -> Future`` (a Dask
    ``client.get_executor()``, a ``concurrent.futures`` pool)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        ...


class SweepAxis(Protocol):
    """A sweep axis (``twsbr_jax.study.axes``: ``Values``, ``Grid``, ``Uniform``, ``LogUniform``,
    ``Normal``) as the layers below ``study`` see it."""

    def support(self) -> tuple[float, float]:
        """Smallest and largest value the axis can give."""
        ...

    def text(self) -> str:
        """The axis in the command line's grammar."""
        ...


#: A leaf of a sweep's space: a number or an axis.
Leaf = Union[float, jax.Array, np.ndarray, SweepAxis]

if TYPE_CHECKING:
    from jaxtyping import Array, Bool, Float
    from typing_extensions import TypeVar as _TypeVarDefault

    #: The type of a parameter pytree's non-float leaves: JAX arrays by default (the pytrees the
    #: model computes with), :data:`ArrayLeaf` where an entry point takes NumPy arrays too,
    #: :data:`Leaf` in a sweep's space. Covariant: a numeric pytree is also a space's.
    LeafT = _TypeVarDefault("LeafT", covariant=True, default=jax.Array)

    #: A float per robot: a scalar for one, ``(N,)`` for a batch of ``N``.
    Scalar = Float[Array, "*n"]
    #: A bool per robot.
    BoolScalar = Bool[Array, "*n"]
    #: A float per sample of a batch of ``n``: the leaves of a batch's pytrees.
    Batch = Float[Array, "n"]
    #: A recorded series: ``(n_records,)`` for one robot, ``(N, n_records)`` for a batch.
    Series = Float[Array, "*n records"]
    #: A recorded bool series.
    BoolSeries = Bool[Array, "*n records"]
else:
    # A type variable's default (PEP 696) needs Python 3.13's typing or typing_extensions: it
    # matters to the type checker only, which reads the branch above.
    LeafT = TypeVar("LeafT", covariant=True)
    Scalar = BoolScalar = Batch = Series = BoolSeries = jax.Array
