"""Designed LQR gains: against scipy's CARE, stabilising over Mp on both plants, vmap vs loop,
gradients, and the three options.

Covers: twsbr_jax.control.design, twsbr_jax.control.linear, twsbr_jax.control.lqr,
    twsbr_jax.model.nonlinear, twsbr_jax.model.params, twsbr_jax.sim.batching
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from helpers import eq5_matrices

import twsbr_jax as tj
from twsbr_jax.control.design import (
    LQR_OPTIONS,
    bryson_weights,
    lqr_design,
    nominal_gains,
    option_gains,
    scheduled_gains,
)
from twsbr_jax.control.linear import linear_stability
from twsbr_jax.control.lqr import PAPER_K, LQRGains
from twsbr_jax.model.nonlinear import small_angle_coefficients
from twsbr_jax.model.params import PlantParams, as_params, paper_coefficients
from twsbr_jax.sim.batching import broadcast_tree

# Both CARE solvers are backward stable; the default weights span 1 to 400 and the plants'
# coefficients 0.4 to 33, so they differ by cond * eps: measured 4e-13 (relative to max |K|) at
# worst over Mp in {1, 3, 50, 200} on both plants.
_RTOL_SCIPY = 1e-9
# The same mathematics in another order (batched linear algebra, forward vs reverse mode), its
# round-off amplified by the CARE's conditioning: measured 5e-12 (vmap vs loop) and 3e-11
# (jacrev vs jacfwd), relative to max |K| or max |dK/dMp|.
_RTOL_ROUNDOFF = 1e-10
# Central differences, h = 1e-5 Mp: truncation ~h^2 |K'''|, rounding ~eps |K| / h.
_RTOL_GRAD = 1e-6
_PLANTS = ("paper", "nonlinear")
_COEFFS = {"paper": paper_coefficients, "nonlinear": small_angle_coefficients}

_design = jax.jit(lqr_design, static_argnames=("plant",))


def _eq5_model(k):
    return eq5_matrices(k)


def _batch(mps):
    mps = np.asarray(mps, float)
    return broadcast_tree(PlantParams(), len(mps), jnp.float64)._replace(Mp=jnp.asarray(mps))


@pytest.mark.parametrize("plant", _PLANTS)
@pytest.mark.parametrize("Mp", [1.0, 3.0, 50.0, 200.0])
def test_designed_gain_matches_scipy(plant, Mp):
    p = as_params(jnp.float64, Mp=Mp)
    A, B = _eq5_model(_COEFFS[plant](p))
    Q, R = (np.asarray(M) for M in bryson_weights())
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    K_ref = np.linalg.solve(R, B.T @ P)
    K = np.asarray(_design(plant, p).K)
    assert K.shape == (2, 6) and K.dtype == np.float64
    np.testing.assert_allclose(K, K_ref, rtol=0, atol=_RTOL_SCIPY * np.abs(K_ref).max())


def test_default_weights_are_brysons_rule():
    Q, R = bryson_weights()
    np.testing.assert_allclose(np.diag(Q), [400.0, 25.0, 400.0, 4.0, 100.0, 1.0], rtol=1e-15)
    np.testing.assert_allclose(np.diag(R), [0.04, 1.0], rtol=1e-15)
    np.testing.assert_array_equal(Q, np.diag(np.diag(Q)))


def test_nominal_gains_documented_values():
    # the numbers printed in design.py's docstring
    K = np.asarray(nominal_gains("paper").K)
    np.testing.assert_allclose(K[0, :4], [-100.0, -80.27, -85.20, 49.81], atol=6e-3)
    K = np.asarray(nominal_gains("nonlinear").K)
    np.testing.assert_allclose(K[0, :4], [100.0, 86.57, -255.7, -63.15], atol=6e-2)
    # the position gain changes sign between the plants (nonlinear.py)
    assert np.asarray(nominal_gains("paper").K)[0, 0] < 0 < K[0, 0]


@pytest.mark.parametrize("plant", _PLANTS)
def test_scheduled_gains_stabilise_over_mp(plant):
    mps = np.geomspace(1.0, 200.0, 40)
    batch = _batch(mps)
    gains = scheduled_gains(plant, batch)
    assert gains.K.shape == (len(mps), 2, 6)

    def stab(g, p):
        return linear_stability(tj.LQR, g, p, PlantParams(), 1e-3, plant)

    st = jax.jit(jax.vmap(stab))(gains, batch)
    assert bool(jnp.all(st.stable_linear)), mps[~np.asarray(st.stable_linear)]
    assert bool(jnp.all(st.stable_digital)), mps[~np.asarray(st.stable_digital)]
    assert int(jnp.max(st.n_neutral)) == 0


@pytest.mark.parametrize("plant", _PLANTS)
def test_scheduled_vmap_equals_loop(plant):
    mps = [1.0, 3.0, 17.0, 200.0]
    K = np.asarray(scheduled_gains(plant, _batch(mps)).K)
    for i, mp in enumerate(mps):
        Ki = np.asarray(_design(plant, as_params(jnp.float64, Mp=mp)).K)
        np.testing.assert_allclose(K[i], Ki, rtol=0, atol=_RTOL_ROUNDOFF * np.abs(Ki).max())


@pytest.mark.parametrize("plant", _PLANTS)
def test_gradient_in_mp_matches_central_differences(plant):
    def k_of(mp):
        return lqr_design(plant, as_params(jnp.float64, Mp=mp)).K

    mp, h = 3.0, 3e-5
    dK = np.asarray(jax.jit(jax.jacfwd(k_of))(jnp.asarray(mp)))
    k_jit = jax.jit(k_of)
    fd = (np.asarray(k_jit(mp + h)) - np.asarray(k_jit(mp - h))) / (2 * h)
    np.testing.assert_allclose(dK, fd, rtol=0, atol=_RTOL_GRAD * np.abs(fd).max())
    dK_rev = np.asarray(jax.jit(jax.jacrev(k_of))(jnp.asarray(mp)))
    np.testing.assert_allclose(dK_rev, dK, rtol=0, atol=_RTOL_ROUNDOFF * np.abs(dK).max())


@pytest.mark.parametrize("plant", _PLANTS)
def test_options(plant):
    mps = [1.0, 3.0, 10.0]
    batch = _batch(mps)
    g = {o: option_gains(o, plant, batch) for o in LQR_OPTIONS}
    for o in LQR_OPTIONS:
        assert isinstance(g[o], LQRGains) and g[o].K.shape == (3, 2, 6)
    np.testing.assert_array_equal(np.asarray(g["paper"].K), np.broadcast_to(PAPER_K, (3, 2, 6)))
    nom = np.asarray(nominal_gains(plant).K)
    np.testing.assert_array_equal(np.asarray(g["nominal"].K), np.broadcast_to(nom, (3, 2, 6)))
    # at the nominal mass the schedule is the nominal design
    np.testing.assert_allclose(np.asarray(g["scheduled"].K[1]), nom, rtol=0,
                               atol=_RTOL_ROUNDOFF * np.abs(nom).max())
    with pytest.raises(ValueError, match="unknown LQR option"):
        option_gains("best", plant, batch)


def test_custom_weights_are_used():
    p = as_params(jnp.float64)
    Q, R = bryson_weights(u_max=(50.0, 1.0))
    K_loose = np.asarray(_design("nonlinear", p, Q, R).K)
    K_default = np.asarray(_design("nonlinear", p).K)
    # a cheaper torque (larger u_max) buys larger gains
    assert np.abs(K_loose[0]).max() > 5 * np.abs(K_default[0]).max()
