"""The library's argument checks: numbers, integers, flags, horizons, dtypes and output
directories, each a one-line ``ValueError`` naming the argument.

Covers: twsbr_jax.core.validate
"""

import jax.numpy as jnp
import numpy as np
import pytest

from twsbr_jax.core import validate as V


def test_numbers():
    assert V.positive("Mp", "2.5") == 2.5 and V.non_negative("d", 0) == 0.0 and V.finite("x", -1) == -1.0
    for check, bad in ((V.positive, 0.0), (V.positive, float("inf")), (V.non_negative, -1e-9),
                       (V.finite, float("nan"))):
        with pytest.raises(ValueError, match="^Mp must"):
            check("Mp", bad)
    with pytest.raises(ValueError, match="Mp must be a number, got 'heavy'"):
        V.positive("Mp", "heavy")
    assert V.text_number("--mp", "3", "1:3:3") == 3.0
    with pytest.raises(ValueError, match=r"--mp: 'x' in '1:x' is not a number"):
        V.text_number("--mp", "x", "1:x")
    with pytest.raises(ValueError, match="is not finite"):
        V.text_number("--mp", "inf")


def test_integers_and_flags():
    assert V.integer("n", "3") == 3 and V.integer("n", 3.0) == 3 and V.integer("n", np.int64(4)) == 4
    for bad in (True, 2.5, "2.0", np.array([1])):
        with pytest.raises(ValueError, match="n must be an integer"):
            V.integer("n", bad)
    with pytest.raises(ValueError, match="n must be at least 1, got 0"):
        V.count("n", 0)
    assert V.flag("f", np.bool_(True)) is True
    with pytest.raises(ValueError, match="f must be True or False, got 1"):
        V.flag("f", 1)


def test_horizon_dtype_and_directories(tmp_path):
    assert V.horizon(1.0, 0.01) == (1.0, 0.01)
    with pytest.raises(ValueError, match=r"T \(0.001 s\) must be at least dt \(0.01 s\)"):
        V.horizon(0.001, 0.01)
    assert V.dtype("float32") == jnp.float32 and V.dtype_name(jnp.float32) == "float32"
    with pytest.raises(ValueError, match="dtype must be float32 or float64, got 'f16'"):
        V.dtype("f16")
    out = V.writable_dir(tmp_path / "a" / "b")
    assert out.is_dir()
    assert not V.writable_dir(tmp_path / "c", create=False).exists()  # a check only
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="cannot be created"):
        V.writable_dir(tmp_path / "file" / "sub")
