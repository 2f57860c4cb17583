"""CARE / LQR solver against scipy, its own residual, vmap, and central-difference gradients.

Covers: twsbr_jax.control.riccati, twsbr_jax.model.params
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from helpers import eq5_matrices

from twsbr_jax.control.riccati import lqr_gain, solve_care
from twsbr_jax.model.params import PlantParams, paper_coefficients

# The reference is scipy's Schur solution polished by two Newton-Kleinman steps: the Schur method
# alone is not accurate enough to judge by (at Mp = 500 kg its own CARE residual is 5e-11 and it is
# 1e-10 off the polished solution, while this solver is 1.4e-13 off it). A forward error of a good
# solve is about cond(CARE) * eps, so the tolerance follows the problem's condition number
# (_care_condition, the Byers / Kenney-Hewer estimate), not one CPU's rounding: measured on an AMD
# EPYC (AVX2), the error is at most 0.6 cond * eps over the systems below; 10x leaves room.
_COND_FACTOR = 10.0
# Residual relative to the size of its terms: what a backward-stable solve leaves.
_RTOL_RESIDUAL = 1e-12
# Central differences with h = 1e-6 in float64: truncation ~h^2 |P'''|, rounding ~eps |P| / h.
_RTOL_GRAD = 1e-6

_gain = jax.jit(lqr_gain)
# P and K of one problem in one program (lqr_gain solves the same CARE: one compile a shape, not
# two; each is still checked against its own reference below)
_care_and_gain = jax.jit(lambda A, B, Q, R: (solve_care(A, B, Q, R), lqr_gain(A, B, Q, R)))


def _system(n, seed):
    """A random stabilisable, detectable LQR problem: n states, 1 + n//3 inputs."""
    rng = np.random.default_rng(seed)
    m = 1 + n // 3
    A = rng.normal(size=(n, n)) / np.sqrt(n)  # spectral radius ~1 for every n
    B = rng.normal(size=(n, m))
    C = rng.normal(size=(n, n))
    Q = C.T @ C / n + 0.1 * np.eye(n)  # positive definite: detectable for any A
    R = np.diag(rng.uniform(0.5, 2.0, size=m))
    return A, B, Q, R


def _paper_model(p=PlantParams()):
    return eq5_matrices(p=p)


def _residual(A, B, Q, R, P):
    G = B @ np.linalg.solve(R, B.T)
    res = A.T @ P + P @ A - P @ G @ P + Q
    scale = 2 * np.abs(A.T @ P).max() + np.abs(P @ G @ P).max() + np.abs(Q).max()
    return np.abs(res).max() / scale


def _reference(A, B, Q, R, steps=2):
    """scipy's CARE solution, polished by Newton-Kleinman steps with scipy's Lyapunov solver."""
    G = B @ np.linalg.solve(R, B.T)
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    for _ in range(steps):
        P = scipy.linalg.solve_continuous_lyapunov((A - G @ P).T, -(Q + P @ G @ P))
        P = 0.5 * (P + P.T)
    return P


def _care_condition(A, B, Q, R, P):
    """Relative condition number of the CARE at ``P`` (Byers 1985; Kenney & Hewer 1990): the
    sensitivity of ``P`` to relative changes of ``A``, ``G = B R^-1 B^T`` and ``Q``, from the
    Lyapunov operator of the closed loop in Kronecker form (fine for n <= 8)."""
    n = A.shape[0]
    eye = np.eye(n)
    G = B @ np.linalg.solve(R, B.T)
    Ac = A - G @ P
    Linv = np.linalg.inv(np.kron(Ac.T, eye) + np.kron(eye, Ac.T))  # row-major vec
    transpose = np.zeros((n * n, n * n))  # vec(Z^T) = transpose @ vec(Z)
    transpose[np.arange(n * n), (np.arange(n * n) % n) * n + np.arange(n * n) // n] = 1.0
    theta = Linv @ (np.kron(eye, P) @ transpose + np.kron(P, eye))  # Z -> Z^T P + P Z
    pi = Linv @ np.kron(P, P)  # Z -> P Z P
    norm = np.linalg.norm
    return (norm(Linv, 2) * norm(Q) + norm(theta, 2) * norm(A) + norm(pi, 2) * norm(G)) / norm(P)


def _check_solution(A, B, Q, R, residual_rtol=_RTOL_RESIDUAL):
    P, K = (np.asarray(x) for x in _care_and_gain(A, B, Q, R))
    P_ref = _reference(A, B, Q, R)
    rtol = _COND_FACTOR * _care_condition(A, B, Q, R, P_ref) * np.finfo(np.float64).eps
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=rtol * np.abs(P_ref).max())
    assert _residual(A, B, Q, R, P) < residual_rtol
    np.testing.assert_array_equal(P, P.T)
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ P_ref), rtol=0,
                               atol=rtol * np.abs(K).max())
    assert np.linalg.eigvals(A - B @ K).real.max() < 0.0


@pytest.mark.parametrize("n", range(2, 9))
def test_random_systems_match_scipy(n):
    for seed in range(3):
        _check_solution(*_system(n, seed))


def test_open_loop_unstable_system():
    # Shift the spectrum right so every open-loop mode is unstable: the sign iteration must still
    # pick the stable subspace of the Hamiltonian. This problem is worse conditioned (|P| ~ 4e4,
    # cond ~ 9e4): this solver's residual is 4e-13 to 7.5e-13 by CPU and the polished reference's
    # own 3e-13, so the residual is asked 1e-11 here.
    A, B, Q, R = _system(5, 7)
    _check_solution(A + 2.0 * np.eye(5), B, Q, R, residual_rtol=1e-11)


@pytest.mark.parametrize(
    "q, r",
    [
        (np.ones(6), np.ones(2)),
        (np.array([100.0, 10.0, 1000.0, 1.0, 100.0, 1.0]), np.array([0.1, 1.0])),
    ],
)
def test_paper_model(q, r):
    A, B = _paper_model()
    _check_solution(A, B, np.diag(q), np.diag(r))


def test_paper_model_over_mp():
    # An LQR may be designed on any mass of the robustness sweep (docs/model.md §5-7), 1 to 500 kg.
    for Mp in (1.0, 10.0, 50.0, 500.0):
        A, B = _paper_model(PlantParams(Mp=Mp))
        _check_solution(A, B, np.eye(6), np.eye(2))


def test_vmap_equals_loop():
    systems = [_system(4, seed) for seed in range(6)]
    A = np.stack([s[0] for s in systems])
    B = np.stack([s[1] for s in systems])
    Q, R = systems[0][2], systems[0][3]
    batched = jax.jit(jax.vmap(lqr_gain, in_axes=(0, 0, None, None)))(A, B, Q, R)
    looped = np.stack([np.asarray(_gain(a, b, Q, R)) for a, b in zip(A, B)])
    # Same arithmetic, batched: equal up to the reordering of a few floating-point operations.
    np.testing.assert_allclose(np.asarray(batched), looped, rtol=1e-12, atol=1e-12)


def test_gradient_matches_central_differences():
    A, B, Q, R = _system(4, 11)
    W = np.random.default_rng(3).normal(size=(B.shape[1], A.shape[0]))

    def loss(A, B, Q, R):
        return jnp.sum(W * lqr_gain(A, B, Q, R)) + jnp.trace(solve_care(A, B, Q, R))

    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(A, B, Q, R)
    f = jax.jit(loss)
    rng = np.random.default_rng(5)
    h = 1e-6
    args = [A, B, Q, R]
    for i, g in enumerate(grads):
        g = np.asarray(g)
        assert np.all(np.isfinite(g))
        for _ in range(3):
            # Q and R enter through their symmetric parts, so probe them with symmetric moves.
            D = rng.normal(size=args[i].shape)
            if i >= 2:
                D = D + D.T
            plus = list(args)
            minus = list(args)
            plus[i] = args[i] + h * D
            minus[i] = args[i] - h * D
            fd = (float(f(*plus)) - float(f(*minus))) / (2 * h)
            ad = float(np.sum(g * D))
            assert abs(ad - fd) <= _RTOL_GRAD * max(1.0, abs(fd)), (i, ad, fd)


def test_gradient_through_paper_model():
    # d K / d Mp through paper_coefficients: what a gradient-based robust design would use.
    def k00(Mp):
        k = paper_coefficients(PlantParams(Mp=Mp))
        z = jnp.zeros_like(Mp)
        one = jnp.ones_like(Mp)
        A = jnp.array([[z, one, z, z, z, z], [z, z, k.A23, z, z, z], [z, z, z, one, z, z],
                       [z, z, k.A43, z, z, z], [z, z, z, z, z, one], [z, z, z, z, z, z]])
        B = jnp.array([[z, z], [k.B2, z], [z, z], [k.B4, z], [z, z], [z, k.B6]])
        return lqr_gain(A, B, jnp.eye(6), jnp.eye(2))[0, 2]

    Mp, h = 3.0, 1e-5
    ad = float(jax.jit(jax.grad(k00))(Mp))
    fd = (float(k00(Mp + h)) - float(k00(Mp - h))) / (2 * h)
    assert np.isfinite(ad)
    assert abs(ad - fd) <= _RTOL_GRAD * max(1.0, abs(fd))
