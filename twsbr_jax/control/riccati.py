"""Continuous-time algebraic Riccati equation and the LQR gain, in pure JAX (paper eqs. 21-22).

The LQR problem (eq. 21): for ``x' = A x + B u`` find the state feedback ``u = -K x`` that
minimises

    J = 1/2 ∫_0^∞ (x^T Q x + u^T R u) dt,     Q = Q^T >= 0,  R = R^T > 0.

The minimiser is ``K = R^-1 B^T P`` with ``P = P^T >= 0`` the stabilising solution of the CARE

    A^T P + P A - P B R^-1 B^T P + Q = 0.

The paper's eq. 22 is damaged in the extracted text (``PA + AT - PBR-1P + Q = 0``); the line above
is the standard equation it stands for. A solution exists and is unique when ``(A, B)`` is
stabilisable and ``(Q^1/2, A)`` detectable; then ``A - B K`` is Hurwitz.

Method (Roberts 1971; Byers 1987; Kenney & Laub 1995 for the scaling):

1. matrix sign function of the Hamiltonian ``H = [[A, -G], [-Q, -A^T]]``, ``G = B R^-1 B^T``, by
   the Newton iteration ``Z <- (mu Z + (mu Z)^-1) / 2`` with determinant scaling
   ``mu = |det Z|^(-1/2n)``, a fixed number of steps (``lax.fori_loop``): once converged,
   ``Z = sign(H)`` is a fixed point and ``mu = 1``, so extra steps cost time but not accuracy;
2. ``P`` from the stable invariant subspace ``range [I; P]`` of ``H``, on which ``sign(H) = -I``:
   ``[W12; W22 + I] P = -[W11 + I; W21]``, solved by least squares (normal equations);
3. a few Newton-Kleinman steps ``(A - G P_k)^T P + P (A - G P_k) + Q + P_k G P_k = 0`` to polish.

Lyapunov equations are solved as one ``n^2 x n^2`` linear system (Kronecker form): exact and
simple, fine for the project's ``n <= 8`` (cost ``O(n^6)``), not meant for large ``n``.

Linear algebra: LAPACK's kernels (``jnp.linalg``) by default; ``lapack=False`` uses Gaussian
elimination with partial pivoting written in plain XLA operations (``gauss_solve``), for a solve
inside a simulation program that two host devices run at once, where a LAPACK kernel was seen to
stall (the ``lqr-design`` controller designs ``K`` in its ``init``). Both are backward stable; their
results differ by round-off.

Derivatives are implicit (``jax.custom_jvp``): differentiating the CARE at its solution gives
``Acl^T dP + dP Acl + dA^T P + P dA - P dG P + dQ = 0`` with ``Acl = A - G P``, one Lyapunov
solve; reverse mode is its transpose. They do not depend on how many iterations ran. No Python
control flow touches traced values, so ``solve_care`` jits and vmaps over a batch of systems.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

SIGN_ITERS = 40  # quadratic convergence: ~10-20 steps reach float64 on well-posed problems
NEWTON_STEPS = 2  # one recovers the digits the sign step loses to conditioning; two to be safe


def _sym(M):
    return 0.5 * (M + M.T)


def gauss_solve(M, C):
    """``(X, log|det M|)`` with ``M X = C`` (``C`` (n,) or (n, k)): Gaussian elimination with
    partial pivoting in plain XLA operations (no LAPACK call), a ``fori_loop`` over the columns
    (a scan: reverse mode goes through it); rows are picked and swapped by one-hot products, not
    by dynamic indexing. Linear in ``C`` for a given ``M``. For the small ``n`` here (at most 36)."""
    n = M.shape[0]
    vec = C.ndim == 1
    Y = C[:, None] if vec else C
    rows = jnp.arange(n)

    def eliminate(k, carry):
        M, Y, logdet = carry
        ek = (rows == k).astype(M.dtype)
        col = M @ ek
        p = jnp.argmax(jnp.where(rows >= k, jnp.abs(col), -1.0))
        d = ek - (rows == p).astype(M.dtype)  # swap rows k and p: M + d (row_p - row_k)
        M = M - jnp.outer(d, d @ M)
        Y = Y - jnp.outer(d, d @ Y)
        col = M @ ek
        pivot = ek @ col
        f = jnp.where(rows > k, col / pivot, 0.0)
        return M - jnp.outer(f, ek @ M), Y - jnp.outer(f, ek @ Y), logdet + jnp.log(jnp.abs(pivot))

    M, Y, logdet = jax.lax.fori_loop(0, n, eliminate, (M, Y, jnp.zeros((), M.dtype)))
    diag = jnp.diagonal(M)

    def substitute(i, X):
        ek = (rows == n - 1 - i).astype(M.dtype)
        return X + jnp.outer(ek, (ek @ Y - (ek @ M) @ X) / (ek @ diag))

    X = jax.lax.fori_loop(0, n, substitute, jnp.zeros_like(Y))
    return (X[:, 0] if vec else X), logdet


def _solve(M, C, lapack):
    return jnp.linalg.solve(M, C) if lapack else gauss_solve(M, C)[0]


def _lyapunov(Ac, C, lapack=True):
    """``X`` with ``Ac^T X + X Ac + C = 0`` (row-major Kronecker form)."""
    n = Ac.shape[0]
    eye = jnp.eye(n, dtype=Ac.dtype)
    # Row-major vec: vec(M X N) = (M kron N^T) vec(X).
    K = jnp.kron(Ac.T, eye) + jnp.kron(eye, Ac.T)
    return _solve(K, -C.reshape(n * n), lapack).reshape(n, n)


def _matrix_sign(H, iters, lapack=True):
    """Sign of ``H`` (no eigenvalue on the imaginary axis) by scaled Newton iteration."""
    m = H.shape[0]

    def body(_, Z):
        # log|det Z| rather than det Z: det over- or underflows for badly scaled H.
        if lapack:
            _, logdet = jnp.linalg.slogdet(Z)
            inv = jnp.linalg.inv(Z)
        else:
            inv, logdet = gauss_solve(Z, jnp.eye(m, dtype=Z.dtype))
        mu = jnp.exp(-logdet / m)
        return 0.5 * (mu * Z + inv / mu)

    return jax.lax.fori_loop(0, iters, body, H)


def _gram(B, R, lapack=True):
    return B @ _solve(R, B.T, lapack)


def _care_solve(A, B, Q, R, sign_iters, newton_steps, lapack=True):
    n = A.shape[0]
    eye = jnp.eye(n, dtype=A.dtype)
    G = _sym(_gram(B, R, lapack))
    H = jnp.block([[A, -G], [-Q, -A.T]])
    W = _matrix_sign(H, sign_iters, lapack)
    M = jnp.concatenate([W[:n, n:], W[n:, n:] + eye], axis=0)
    N = jnp.concatenate([W[:n, :n] + eye, W[n:, :n]], axis=0)
    P = _sym(-_solve(M.T @ M, M.T @ N, lapack))

    def newton(_, P):
        return _sym(_lyapunov(A - G @ P, Q + P @ G @ P, lapack))

    return jax.lax.fori_loop(0, newton_steps, newton, P)


@partial(jax.custom_jvp, nondiff_argnums=(4, 5, 6))
def _care(A, B, Q, R, sign_iters, newton_steps, lapack):
    return _care_solve(A, B, Q, R, sign_iters, newton_steps, lapack)


@_care.defjvp
def _care_jvp(sign_iters, newton_steps, lapack, primals, tangents):
    A, B, Q, R = primals
    dA, dB, dQ, dR = tangents
    P = _care(A, B, Q, R, sign_iters, newton_steps, lapack)
    RinvBt = _solve(R, B.T, lapack)
    G = B @ RinvBt
    # d(B R^-1 B^T) = dB R^-1 B^T + B R^-1 dB^T - B R^-1 dR R^-1 B^T
    dG = dB @ RinvBt + RinvBt.T @ dB.T - RinvBt.T @ dR @ RinvBt
    E = dA.T @ P + P @ dA - P @ dG @ P + dQ
    dP = _lyapunov(A - G @ P, E, lapack)
    return P, dP


def solve_care(A, B, Q, R, *, sign_iters: int = SIGN_ITERS, newton_steps: int = NEWTON_STEPS,
               lapack: bool = True):
    """Stabilising solution ``P`` (n, n) of ``A^T P + P A - P B R^-1 B^T P + Q = 0``.

    ``A`` (n, n), ``B`` (n, m), ``Q`` (n, n), ``R`` (m, m); only the symmetric parts of ``Q`` and
    ``R`` are used. Requires ``(A, B)`` stabilisable and ``(Q^1/2, A)`` detectable; otherwise the
    result is not finite or not stabilising (no exception: check ``A - B K`` if in doubt).
    ``lapack=False``: no LAPACK call (module docstring).
    """
    return _care(A, B, _sym(Q), _sym(R), sign_iters, newton_steps, lapack)


def lqr_gain(A, B, Q, R, **kwargs):
    """LQR gain ``K = R^-1 B^T P`` (m, n) for ``u = -K x`` (eq. 21); kwargs go to ``solve_care``."""
    P = solve_care(A, B, Q, R, **kwargs)
    return _solve(_sym(R), B.T @ P, kwargs.get("lapack", True))
