"""The fast forms of ``twsbr_jax.fast`` against the readable model functions they replace:
vectorisable sin/cos, the reference with them, gain splitting, the written-out RK4 and LQR
product; and the XLA:CPU options that ``configure_cpu`` sets.

Covers: twsbr_jax.control.base, twsbr_jax.control.lqr, twsbr_jax.core.integrators,
    twsbr_jax.core.trig, twsbr_jax.fast.loop, twsbr_jax.fast.rk4, twsbr_jax.model.params,
    twsbr_jax.model.plant, twsbr_jax.model.reference, twsbr_jax.model.state,
    twsbr_jax.runtime.config
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from twsbr_jax.core.trig import sincos
from twsbr_jax.fast import loop as fast
from twsbr_jax.fast.rk4 import paper_rk4
from twsbr_jax.model.reference import Figure8, reference_and_rate
from twsbr_jax.runtime import config as _config

# max error of sincos in units of the dtype's eps (absolute, |sin|, |cos| <= 1): round-off
_ABS_EPS = {np.float64: 1.0, np.float32: 1.5}


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("lim", [1.0, 10.0, 1e3, 1e5])
def test_sincos_matches_libm(dtype, lim):
    x = np.random.default_rng(int(lim)).uniform(-lim, lim, 20000).astype(dtype)
    x[:4] = [0.0, np.pi / 4, -np.pi / 2, 3 * np.pi / 4]
    s, c = jax.jit(sincos)(jnp.asarray(x))
    xs = x.astype(np.float64)
    for got, ref in ((s, np.sin(xs)), (c, np.cos(xs))):
        err = np.max(np.abs(np.asarray(got, np.float64) - ref)) / np.finfo(dtype).eps
        assert err <= _ABS_EPS[dtype], err


def test_sincos_non_finite_and_derivative():
    s, c = sincos(jnp.array([np.inf, -np.inf, np.nan]))
    assert np.all(np.isnan(s)) and np.all(np.isnan(c))
    for x in (0.3, -2.0, 40.0):
        ds = jax.grad(lambda t: sincos(t)[0])(x)
        dc = jax.grad(lambda t: sincos(t)[1])(x)
        assert float(ds) == pytest.approx(np.cos(x), abs=1e-15)
        assert float(dc) == pytest.approx(-np.sin(x), abs=1e-15)
    # second order through the custom jvp
    assert float(jax.grad(jax.grad(lambda t: sincos(t)[0]))(0.7)) == pytest.approx(-np.sin(0.7))


def test_fast_reference_equals_reference():
    rng = np.random.default_rng(1)
    for traj in (Figure8(), Figure8(A=3.0, B=0.5, Omega=0.3)):
        t = jnp.asarray(rng.uniform(0.0, 400.0, 500))
        ref = jax.vmap(lambda t_: reference_and_rate(traj, t_))(t)
        quick = jax.vmap(lambda t_: fast.reference_and_rate(traj, t_))(t)
        for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(quick)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=0, atol=1e-14)


def test_split_leaves_round_trip():
    tree = {"K": jnp.arange(12.0).reshape(2, 6), "c": jnp.arange(3.0), "s": jnp.asarray(2.0)}
    parts, join = fast.split_leaves(tree)
    back = join(parts)
    for k in tree:
        np.testing.assert_array_equal(np.asarray(back[k]), np.asarray(tree[k]))
        assert back[k].shape == tree[k].shape


@pytest.mark.parametrize("dtype, k0", [(jnp.float32, 2 ** 12), (jnp.float64, 2 ** 31)])
def test_sincos_quadrant_beyond_int32(dtype, k0):
    # x = k pi/2 + 0.3 for four consecutive k: each quadrant once; for float64 k passes 2^31,
    # where an int32 quadrant index would overflow (sincos uses int64 there). The tolerance is
    # the reduction's, x's own rounding (ulp(3.4e9) = 4.8e-7; float32: ulp(6434) = 4.9e-4)
    k = np.arange(k0, k0 + 4, dtype=np.float64)
    x = np.asarray(k * (np.pi / 2) + 0.3, dtype=dtype)
    s, c = sincos(jnp.asarray(x))
    xe = x.astype(np.float64)
    tol = 4 * np.spacing(np.abs(xe)).max() + (1e-6 if dtype == jnp.float32 else 1e-15)
    np.testing.assert_allclose(np.asarray(s, np.float64), np.sin(xe), atol=tol, rtol=0)
    np.testing.assert_allclose(np.asarray(c, np.float64), np.cos(xe), atol=tol, rtol=0)
    # and the four quadrants really differ: (sin, cos) of 0.3 rotated by k quarter turns
    assert np.allclose(np.sign(np.asarray(s, np.float64)), np.sign(np.sin(xe)))


def test_configure_cpu_sets_the_options_in_force_here():
    # conftest.py calls configure_cpu(devices=2) before JAX starts: the options must be in
    # force in this process, unless the environment opted out (then none may be there)
    flags = os.environ.get("XLA_FLAGS", "")
    tuned = os.environ.get("TWSBR_XLA_CPU_TUNING", "1") != "0"
    assert ("xla_cpu_use_multi_output_fusion" in flags) == tuned
    assert ("--xla_cpu_prefer_vector_width=512" in flags) == tuned
    assert len(jax.local_devices()) == 2


@pytest.mark.parametrize("before, opt_out, expect_in, expect_not_in", [
    ("", None, ["xla_cpu_use_multi_output_fusion,xla_cpu_disable_tiled_emitter",
                "--xla_cpu_prefer_vector_width=512", "--xla_force_host_platform_device_count=3"],
     []),
    # the user's backend options win (XLA reads one list), the vector width is still added
    ("--xla_backend_extra_options=foo", None, ["--xla_backend_extra_options=foo",
                                               "--xla_cpu_prefer_vector_width=512"],
     ["xla_cpu_disable_tiled_emitter"]),
    # a flag the user sets is not overridden, nor their device count
    ("--xla_cpu_prefer_vector_width=256 --xla_force_host_platform_device_count=7", None,
     ["--xla_cpu_prefer_vector_width=256", "xla_cpu_use_multi_output_fusion"], ["=512", "=3"]),
    ("--xla_force_host_platform_device_count=2", "0",
     ["--xla_force_host_platform_device_count=2"], ["xla_cpu", "extra_options"]),
])
def test_xla_flags_respect_the_users_flags(monkeypatch, before, opt_out, expect_in,
                                           expect_not_in):
    if opt_out is None:
        monkeypatch.delenv("TWSBR_XLA_CPU_TUNING", raising=False)
    else:
        monkeypatch.setenv("TWSBR_XLA_CPU_TUNING", opt_out)
    after = _config.xla_flags_with_options(before, devices=3)
    assert after.startswith(before)
    for x in expect_in:
        assert x in after
    for x in expect_not_in:
        assert x not in after
    assert _config.xla_flags_with_options(after, devices=3) == after  # idempotent


def test_configure_cpu_refuses_once_jax_has_started(monkeypatch):
    # this process's backend is running: a setting that would change XLA_FLAGS cannot take
    # effect any more, which must be an error, not a silent no-op
    jax.devices()  # start it, whatever ran before this test
    monkeypatch.setenv("XLA_FLAGS", "")
    with pytest.raises(RuntimeError, match="before JAX starts"):
        _config.configure_cpu(devices=2)
    assert os.environ["XLA_FLAGS"] == ""


def test_lqr_fast_output_equals_readable_output():
    from twsbr_jax.control import lqr
    from twsbr_jax.control.base import Observation
    from twsbr_jax.model.params import PlantParams, paper_coefficients
    from twsbr_jax.model.plant import RobotState

    rng = np.random.default_rng(5)
    n = 256
    x = RobotState(*(jnp.asarray(rng.normal(0, 1, n)) for _ in range(8)))
    obs = Observation(x, *(jnp.asarray(rng.normal(0, 1, n)) for _ in range(6)),
                      paper_coefficients(PlantParams()))
    K = jnp.asarray(rng.normal(0, 100, (2, 6)))
    g = lqr.LQRGains(K=K)
    a = jax.vmap(lambda o: lqr.output(g, (), o), in_axes=(Observation(0, 0, 0, 0, 0, 0, 0, None),))(obs)
    b = fast.lqr_output(g, (), obs)
    for u, v in zip(a, b):
        # round-off of a six-term sum of O(100) terms
        np.testing.assert_allclose(np.asarray(v), np.asarray(u), rtol=1e-12, atol=1e-11)
    assert lqr.LQR.output is fast.lqr_output


def test_paper_rk4_equals_generic_rk4():
    from twsbr_jax.core.integrators import rk4
    from twsbr_jax.model.params import PlantParams
    from twsbr_jax.model.plant import Inputs, RobotState, paper_dynamics

    rng = np.random.default_rng(2)
    n = 64
    x = RobotState(*(jnp.asarray(rng.normal(0, s, n)) for s in (1, 1, 1, 0.5, 0.3, 0.5, 3, 2)))
    u = Inputs(*(jnp.asarray(rng.normal(0, s, n)) for s in (5, 1, 0.5)))
    p = PlantParams(Mp=jnp.asarray(rng.uniform(1, 50, n)))
    for dt in (1e-3, 0.05):
        a, b = rk4(paper_dynamics, dt)(x, u, p), paper_rk4(dt)(x, u, p)
        for fa, fb in zip(a, b):
            np.testing.assert_allclose(np.asarray(fb), np.asarray(fa), rtol=1e-15, atol=1e-15)
    # and its reverse-mode derivative
    loss = lambda step, th: jnp.sum(step(x._replace(theta=th), u, p).X ** 2)
    ga = jax.grad(lambda th: loss(rk4(paper_dynamics, 0.01), th))(x.theta)
    gb = jax.grad(lambda th: loss(paper_rk4(0.01), th))(x.theta)
    np.testing.assert_allclose(np.asarray(gb), np.asarray(ga), rtol=1e-12, atol=1e-15)
