"""Checks at the boundary (API and CLI), before anything is compiled. Each raises ``ValueError``
with a message that names the input."""

from __future__ import annotations

import math
import os
import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np

DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


def _number(name: str, value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None



def text_number(what: str, part: str, text: str | None = None) -> float:
    """``part`` of a text (``text``, named in the message when given) as a finite float: a
    ``ValueError`` that names ``what`` otherwise. The command line's and study files' grammars
    (axes, requirements) read their numbers with it."""
    where = "" if text is None else f" in {text!r}"
    try:
        x = float(part)
    except ValueError:
        raise ValueError(f"{what}: {part!r}{where} is not a number") from None
    if not math.isfinite(x):
        raise ValueError(f"{what}: {part!r}{where} is not finite")
    return x

def positive(name: str, value) -> float:
    x = _number(name, value)
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return x


def non_negative(name: str, value) -> float:
    x = _number(name, value)
    if not math.isfinite(x) or x < 0.0:
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return x


def finite(name: str, value) -> float:
    x = _number(name, value)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x


def horizon(T, dt, name: str = "T") -> tuple[float, float]:
    T, dt = positive(name, T), positive("dt", dt)
    if T < dt:
        raise ValueError(f"{name} ({T} s) must be at least dt ({dt} s)")
    if round(T / dt) > 10**9:
        raise ValueError(f"T / dt = {T / dt:.3g} steps is too many")
    return T, dt


def integer(name: str, value, minimum: int | None = None) -> int:
    """An integer from an ``int``, a whole float or 0-d array (``3.0``) or decimal text
    (``"3"``); not from ``True``, ``2.5`` or ``"2.0"``."""
    if isinstance(value, str):
        if not re.fullmatch(r"\s*[+-]?\d+\s*", value):
            raise ValueError(f"{name} must be an integer, got {value!r}")
        n = int(value)
    else:
        arr = np.asarray(value) if not isinstance(value, (bool, np.bool_)) else None
        if arr is None or arr.ndim != 0 or arr.dtype.kind not in "iuf" \
                or not np.isfinite(arr) or float(arr) != int(arr):
            raise ValueError(f"{name} must be an integer, got {value!r}")
        n = int(arr)
    if minimum is not None and n < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {value!r}")
    return n


def count(name: str, value) -> int:
    """A positive integer (samples, steps, chunk sizes)."""
    return integer(name, value, minimum=1)


def flag(name: str, value) -> bool:
    """A true/false argument (a bool or numpy bool; not a number or a text)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def x64_enabled() -> bool:
    """Whether JAX's 64-bit mode is on (``jax.config.update("jax_enable_x64", True)``)."""
    # jax's Config sets its options as attributes at run time, which its types do not declare
    return bool(jax.config.jax_enable_x64)  # type: ignore[attr-defined]


def dtype(name):
    """``jnp.float32`` or ``jnp.float64`` from a name or a dtype. float64 needs JAX's 64-bit mode:
    without it JAX would silently compute in float32, so that is an error here."""
    if name in DTYPES.values():
        dt = name
    else:
        try:
            dt = DTYPES[str(name)]
        except KeyError:
            raise ValueError(f"dtype must be float32 or float64, got {name!r}") from None
    if dt == jnp.float64 and not x64_enabled():
        raise ValueError("dtype float64 needs JAX's 64-bit mode: call "
                         "jax.config.update('jax_enable_x64', True) before computing anything "
                         "(the twsbr command line does), or pass dtype='float32'")
    return dt


def dtype_name(dt) -> str:
    return "float32" if dt == jnp.float32 else "float64"



def writable_dir(path, create: bool = True) -> pathlib.Path:
    p = pathlib.Path(path)
    if not create:  # a check only: the directory could be made, nothing is made
        q = p
        while not q.exists() and q != q.parent:
            q = q.parent
        if (q.exists() and not q.is_dir()) or not os.access(q, os.W_OK):
            raise ValueError(f"output directory {str(p)!r} cannot be created or is not writable")
        return p
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"output directory {str(p)!r} cannot be created ({e.strerror})") from None
    if not p.is_dir() or not os.access(p, os.W_OK):
        raise ValueError(f"output directory {str(p)!r} is not writable")
    return p


def writable_file(path, create: bool = True) -> pathlib.Path:
    p = pathlib.Path(path)
    if p.is_dir():
        raise ValueError(f"output file {str(p)!r} is a directory")
    writable_dir(p.parent if str(p.parent) else ".", create=create)
    return p
