"""Vectorisable ``sin``/``cos`` in plain ``jnp`` arithmetic, for the hot loop of the rollout.

XLA:CPU lowers ``jnp.sin``/``jnp.cos`` to scalar libm calls (``sincos``/``sincosf``), one element
at a time; these were most of the time of a step. The same functions written as Cody-Waite range
reduction and the fdlibm / Cephes minimax polynomials are plain multiply-adds that XLA fuses and
vectorises with the rest of the step.

Accuracy (``tests/fast/test_fastpath.py`` checks it for ``|x|`` up to 1e5 rad): within 1 eps
(absolute) of the exact values in float64 and 1.5 eps in float32, i.e. round-off. The reduction
is exact by construction for ``|x| < 1.6e6`` (float64) and ``|x| < 1.2e4`` (float32); beyond,
its error stays of the order of the rounding of ``x`` itself.

The derivative is defined (``custom_jvp``) as ``d sin = cos dx``, ``d cos = -sin dx`` with these
same functions, so forward- and reverse-mode derivatives are those of the exact functions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# pi/2 in three parts of 33 bits (fdlibm): q * _P1 and q * _P2 are exact for |q| < 2^20
_P1 = 1.57079632673412561417e00
_P2 = 6.07710050630396597660e-11
_P3 = 2.02226624871116645580e-21
_TWO_OVER_PI = 6.36619772367581382433e-01
# pi/2 in three float32 parts, the first two of 11 bits: q * part is exact for the first two when
# |q| < 2^13 and the third is rounded, so the float32 reduction is exact to far below float32's
# round-off for |x| < 1.2e4 rad; beyond, its error stays of the order of the rounding of x itself
_P1_32 = 1.5703125
_P2_32 = 4.837512969970703e-04
_P3_32 = 7.549790126404332e-08

# fdlibm __kernel_sin / __kernel_cos minimax coefficients on [-pi/4, pi/4] (float64)
_S64 = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
        2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C64 = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
        -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)
# Cephes sinf / cosf coefficients on [-pi/4, pi/4] (float32)
_S32 = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_C32 = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)


def _horner(z, coeffs):
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = c + z * acc
    return acc


def _reduce(x):
    """``x = q pi/2 + r`` with ``q`` an integer (as a float) and ``|r| <= pi/4``."""
    if x.dtype == jnp.float64:
        q = jnp.round(x * _TWO_OVER_PI)
        r = ((x - q * _P1) - q * _P2) - q * _P3
    else:
        q = jnp.round(x * jnp.float32(_TWO_OVER_PI))
        r = ((x - q * _P1_32) - q * _P2_32) - q * _P3_32
    return r, q


def kernels(r):
    z = r * r
    if r.dtype == jnp.float64:
        s = r + (z * r) * (_S64[0] + z * _horner(z, _S64[1:]))
        hz = 0.5 * z
        w = 1.0 - hz
        c = w + (((1.0 - w) - hz) + (z * z) * _horner(z, _C64))
    else:
        s = r + (z * r) * _horner(z, _S32)
        c = (1.0 - 0.5 * z) + (z * z) * _horner(z, _C32)
    return s, c


def _sincos_impl(x):
    r, q = _reduce(x)
    s, c = kernels(r)
    # rotate by q quarter turns: j = q mod 4 from the integer q; odd j swaps sin and cos, bit 1 of
    # j (of j + 1) negates the sine (the cosine). Six integer/select operations instead of the
    # fifteen of an all-float rotation (benchmarks/README.md: +5-10 %). The integer is int32 for
    # float32 and int64 for float64: it overflows only where ulp(x) is already larger than 2 pi
    # (|x| > 3e9 and 1e19), where no sin(x) is meaningful. A NaN or infinite x gives NaN
    # through r whatever j is.
    j = q.astype(jnp.int32 if x.dtype == jnp.float32 else jnp.int64)
    swap = (j & 1) == 1
    sn, cs = jnp.where(swap, c, s), jnp.where(swap, s, c)
    return jnp.where((j & 2) == 2, -sn, sn), jnp.where(((j + 1) & 2) == 2, -cs, cs)


@jax.custom_jvp
def sincos(x):
    """``(sin x, cos x)`` elementwise, for a floating array ``x`` (float32 or float64)."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating) or x.dtype not in (jnp.float32, jnp.float64):
        return jnp.sin(x), jnp.cos(x)
    return _sincos_impl(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)
