"""The shared static types: typing only, so at run time the shape aliases are plain ``jax.Array``
and the protocols are met by the objects that the layers pass (the study's axes, a
``concurrent.futures`` pool).

Covers: twsbr_jax.core.types
"""

import concurrent.futures
import typing

import jax

from twsbr_jax.core import types
from twsbr_jax.study.axes import Grid, Uniform


def test_the_shape_aliases_are_jax_arrays_at_run_time():
    for name in ("Scalar", "BoolScalar", "Batch", "Series", "BoolSeries"):
        assert getattr(types, name) is jax.Array
    assert isinstance(types.LeafT, typing.TypeVar) and types.LeafT.__covariant__
    assert set(types.__all__) <= set(dir(types))


def test_the_axes_and_a_pool_have_the_protocols_methods():
    for axis in (Grid(1.0, 3.0, 3), Uniform(0.5, 2.0)):
        lo, hi = axis.support()
        assert lo <= hi and isinstance(axis.text(), str)
        assert all(hasattr(axis, m) for m in ("support", "text"))
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        assert pool.submit(sum, [1, 2]).result() == 3  # what types.Executor asks of an executor
