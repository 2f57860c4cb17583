"""``lqr-design``, the LQR tuned by its weights: ``K`` from the weights on the nominal
linearisation (against the plain LQR's ``nominal`` design and scipy's CARE), the same sweep as
``lqr --gains nominal``, exact gradients in log q, log r, tuning and the command line's round trip.

Covers: twsbr_jax.control.lqr_weights, twsbr_jax.control.gainsets, twsbr_jax.control.linear,
    twsbr_jax.sim.rollout, twsbr_jax.tuning.parametrisation, twsbr_jax.tuning.plan,
    twsbr_jax.cli.tune, twsbr_jax.cli.sweep, twsbr_jax.study.replay
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
import scipy.linalg
from helpers import twsbr_here

import twsbr_jax as tj
from twsbr_jax import tuning as tu
from twsbr_jax.control import LQR_DESIGN, LQRWeights, Observation
from twsbr_jax.control.design import bryson_weights, nominal_gains
from twsbr_jax.control.gainsets import load_gains, named_gains, save_gains
from twsbr_jax.control.linear import linear_stability
from twsbr_jax.control.lqr_weights import weights_gain
from twsbr_jax.control.riccati import gauss_solve
from twsbr_jax.model.nonlinear import linearise
from twsbr_jax.model.params import PlantParams, as_params, paper_coefficients
from twsbr_jax.model.plant import RobotState, get_plant
from twsbr_jax.sim.batching import cast_tree
from twsbr_jax.sim.rollout import make_config
from twsbr_jax.tuning import parametrisation as tu_par

_PLANTS = ("paper", "nonlinear")
# The same CARE solver on the same (A, B), Q, R, once jitted apart and once inside the
# controller's init: only the order of XLA's floating-point operations differs, amplified by the
# CARE's conditioning (tests/control/test_design.py measures 5e-12 for such reorderings).
_RTOL_SAME = 1e-10
# Against scipy's CARE: both backward stable, cond * eps ~ 4e-13 at Bryson's weights; the random
# weights below span 4 decades, so allow more (relative to max |K|).
_RTOL_SCIPY = 1e-8
# Metrics of a 1 s rollout under K and K': a 1e-12 relative difference in K moves the metrics by
# about as much times the loop's growth over the horizon; measured 4e-13 on 5 s (paper plant).
# (1 s, the horizon of the tuning test too: its sweeps then reuse the programs compiled here.)
_RTOL_SWEEP = 1e-8
# Central differences in log q, log r with step H (as tests/tuning/test_tune.py): truncation
# O(H^2) and round-off eps |f| / H both far below this.
_FD_STEP = 1e-5
_FD_RTOL = 1e-6


def _obs(plant, model=None, dtype=jnp.float64):
    model = as_params(dtype) if model is None else model
    z = jnp.zeros((), dtype)
    return Observation(RobotState(*([z] * 8)), z, z, z, z, z, z, paper_coefficients(model),
                       linearise(get_plant(plant), model))


@pytest.mark.parametrize("plant", _PLANTS)
def test_bryson_weights_give_the_nominal_design(plant):
    w = named_gains("lqr-design", "nominal")
    assert isinstance(w, LQRWeights)
    jax.tree_util.tree_map(np.testing.assert_array_equal, w, LQR_DESIGN.default_gains())
    Q, R = bryson_weights()
    np.testing.assert_array_equal(jnp.diag(w.q), Q)
    np.testing.assert_array_equal(jnp.diag(w.r), R)
    K = np.asarray(jax.jit(LQR_DESIGN.init)(w, _obs(plant)).K)
    K_ref = np.asarray(nominal_gains(plant).K)
    np.testing.assert_allclose(K, K_ref, rtol=0, atol=_RTOL_SAME * np.abs(K_ref).max())


@pytest.mark.parametrize("plant", _PLANTS)
def test_other_weights_against_scipy(plant):
    rng = np.random.default_rng(7)
    model = as_params(jnp.float64, Mp=7.5)  # a nominal model other than Table 1's
    obs = _obs(plant, model)
    A, B = (np.asarray(m) for m in obs.linear)
    for _ in range(3):
        q = np.asarray(LQR_DESIGN.default_gains().q) * 10.0 ** rng.uniform(-2, 2, 6)
        r = np.asarray(LQR_DESIGN.default_gains().r) * 10.0 ** rng.uniform(-1, 1, 2)
        K = np.asarray(LQR_DESIGN.init(LQRWeights(jnp.asarray(q), jnp.asarray(r)), obs).K)
        P = scipy.linalg.solve_continuous_are(A, B, np.diag(q), np.diag(r))
        K_ref = np.linalg.solve(np.diag(r), B.T @ P)
        np.testing.assert_allclose(K, K_ref, rtol=0, atol=_RTOL_SCIPY * np.abs(K_ref).max())


def test_gauss_solve_and_no_lapack_in_the_design():
    rng = np.random.default_rng(3)
    M, C = rng.normal(size=(36, 36)), rng.normal(size=(36, 5))
    X, logdet = gauss_solve(jnp.asarray(M), jnp.asarray(C))
    np.testing.assert_allclose(np.asarray(X), np.linalg.solve(M, C), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(float(logdet), np.linalg.slogdet(M)[1], rtol=1e-12)
    x, _ = gauss_solve(jnp.asarray(M), jnp.asarray(C[:, 0]))
    np.testing.assert_allclose(np.asarray(x), np.linalg.solve(M, C[:, 0]), rtol=1e-9, atol=1e-11)
    # the design runs inside the simulation program that two host devices run at once, where a
    # LAPACK kernel stalls (a first-fall search hung): its program calls none, value or gradient
    w = LQR_DESIGN.default_gains()
    for f in (LQR_DESIGN.init, lambda g, o: jax.jacfwd(lambda q: LQR_DESIGN.init(g._replace(q=q), o).K)(g.q),
              lambda g, o: jax.grad(lambda q: LQR_DESIGN.init(g._replace(q=q), o).K.sum())(g.q)):
        text = jax.jit(f).lower(w, _obs("nonlinear")).as_text()
        assert "lapack" not in text.lower()


def test_linear_stability_counts_k_as_neutral():
    ls = linear_stability(LQR_DESIGN, LQR_DESIGN.default_gains(), as_params(jnp.float64),
                          as_params(jnp.float64), 1e-3, "nonlinear")
    assert bool(ls.stable_linear) and bool(ls.stable_digital)
    assert int(ls.n_neutral) == 12  # K's entries: internal state with zero rates


def test_sweep_equals_lqr_nominal(tmp_path):
    # one device: each sweep compiles its slot program once, not once per device (the sharded
    # paths are the sweep tests'); chunks of two samples: the replay's rerun (two samples on one
    # device) runs this program too, as do the tuning test's sweep and the sweeps of
    # test_weights_gain_stores_a_design_on_another_model_as_the_plain_lqr, and no chunk is padded
    # to the default 1024 samples
    common = ["--mp", "2:30:3", "--T", "1", "--model", "Mp=5", "--no-linear", "--devices", "1", "--chunk", "2",
              "-q"]
    a, b = tmp_path / "w.csv", tmp_path / "k.csv"
    r = twsbr_here(["sweep", "--controller", "lqr-design", "--gains", "nominal", *common, "--out", a])
    assert r.returncode == 0, r.stderr
    r = twsbr_here(["sweep", "--controller", "lqr", "--gains", "nominal", *common, "--out", b])
    assert r.returncode == 0, r.stderr
    wa, kb = pd.read_csv(a), pd.read_csv(b)
    assert (wa["controller"] == "lqr-design").all()
    metrics = ["rms_tracking_error_m", "max_abs_theta_deg", "peak_torque_Nm", "chattering_Nm_per_s"]
    np.testing.assert_array_equal(wa["fell"], kb["fell"])
    np.testing.assert_allclose(wa[metrics], kb[metrics], rtol=_RTOL_SWEEP)
    # and a sample of it replays from the file's provenance
    r = twsbr_here(["replay", a, "--sample", "1", "--out", tmp_path / "replay"])
    assert r.returncode == 0, r.stderr + r.stdout


def test_nonlinear_plant_equals_lqr_nominal():
    # the nonlinear plant's own linearisation, on a nominal model other than Table 1's
    model = as_params(jnp.float64, Mp=5.0)
    params, scen = tu.sample_batch(np.asarray([3.0, 12.0]), np.asarray([0.5, -0.3]), jnp.float64)
    config = make_config(2.0, 1e-3, plant="nonlinear")
    w = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (2,) + x.shape), LQR_DESIGN.default_gains())
    K = jnp.broadcast_to(nominal_gains("nonlinear", nominal=PlantParams(Mp=5.0)).K, (2, 2, 6))
    mw, _ = tj.simulate_batch(LQR_DESIGN, config, w, params, model, scen)
    mk, _ = tj.simulate_batch(tj.LQR, config, tj.LQRGains(K=K), params, model, scen)
    for f in ("rms_tracking_error_m", "max_abs_theta_deg", "peak_torque_Nm", "alive_s"):
        np.testing.assert_allclose(getattr(mw, f), getattr(mk, f), rtol=_RTOL_SWEEP, err_msg=f)


def _loss(T=0.5):
    """The tuning's loss of the weights over ``T`` (0.5 s: the pulse at 0.2 s excites the tilt loop
    inside it; central differences against the gradient do not need a longer horizon)."""
    ctrl = LQR_DESIGN
    par = tu.make_parametrisation("lqr-design", named_gains(ctrl, "nominal"), ("q", "r"))
    mp, ud = np.asarray([3.0, 20.0]), np.asarray([0.5, -0.3])
    params, scen = tu.sample_batch(mp, ud, jnp.float64)
    scen = scen._replace(disturbance_start=jnp.full(len(mp), 0.2))  # excite the tilt loop
    config = make_config(T, 1e-3)
    f = tu.make_loss(ctrl, config, par, len(mp), T, tu.CostWeights(), ("mean", 1.0), jnp.float64)
    model = cast_tree(PlantParams(), jnp.float64)
    return lambda z: f(z, params, model, scen), par.initial_z()


def test_gradient_in_log_weights_matches_central_differences():
    """Forward and reverse mode, each against the same central differences (computed once: their
    16 evaluations are shared by the two modes). The loss values differenced are the primal
    values of the reverse-mode program (its forward pass; the gradient does not enter them):
    a plain loss program would be a third compiled program of the same loop."""
    f, z0 = _loss()
    programs = {mode: jax.jit(tu.loss_and_grad(f, mode)) for mode in ("forward", "reverse")}

    def at(field, i, h):
        (value, _), _ = programs["reverse"]({**z0, field: z0[field].at[i].add(h)})
        return float(value)

    fields = (("q", 6), ("r", 2))
    fd = {field: [(at(field, i, _FD_STEP) - at(field, i, -_FD_STEP)) / (2 * _FD_STEP) for i in range(n)]
          for field, n in fields}
    for mode in ("forward", "reverse"):
        (_, _), g = programs[mode](z0)
        atol = _FD_RTOL * max(float(jnp.max(jnp.abs(x))) for x in g.values())
        for field, n in fields:
            for i in range(n):
                np.testing.assert_allclose(float(g[field][i]), fd[field][i], rtol=_FD_RTOL, atol=atol,
                                           err_msg=f"{mode} d loss / d log {field}[{i}]")


def test_tune_lowers_the_cost_and_its_file_sweeps(tmp_path):
    out = tmp_path / "tune"
    r = twsbr_here(["tune", "--controller", "lqr-design", "--mp", "3:20:2", "--samples", "2",
                    "--steps", "4", "--lr", "0.2", "--T", "1", "--no-eval", "--out", out, "-q"])
    assert r.returncode == 0, r.stderr
    hist = pd.read_csv(out / "tuning.csv")
    assert hist["loss"].min() < hist["loss"].iloc[0]  # the weights' gradient is a descent direction
    doc = json.loads((out / "tuned_gains.json").read_text())
    assert doc["controller"] == "lqr-design" and set(doc["gains"]) == {"q", "r"}
    name, g = load_gains(out / "tuned_gains.json", "lqr-design")
    assert np.all(np.asarray(g.q) > 0) and np.all(np.asarray(g.r) > 0)
    assert not np.allclose(np.asarray(g.q), np.asarray(LQR_DESIGN.default_gains().q))
    sweep = tmp_path / "s.csv"
    # (--no-linear, --chunk 2: the sweep program of test_sweep_equals_lqr_nominal; the weights'
    # linear analysis is test_linear_stability_counts_k_as_neutral's)
    r = twsbr_here(["sweep", "--controller", "lqr-design", "--gains", out / "tuned_gains.json",
                    "--mp", "3:20:3", "--T", "1", "--no-linear", "--devices", "1", "--chunk", "2", "--out", sweep,
                    "-q"])
    assert r.returncode == 0, r.stderr
    assert pd.read_csv(sweep)["gains"].iloc[0] == name
    # the plain LQR refuses the weights' file
    r = twsbr_here(["sweep", "--controller", "lqr", "--gains", out / "tuned_gains.json",
                    "--mp", "3", "--T", "1", "--out", tmp_path / "x.csv", "-q"])
    assert r.returncode == 2 and "lqr-design" in r.stderr


@pytest.mark.parametrize("fields", ["K", "q,c"])
def test_tune_refuses_fields_it_does_not_have(tmp_path, fields):
    r = twsbr_here(["tune", "--controller", "lqr-design", "--fields", fields, "--steps", "1",
                    "--T", "0.1", "--out", tmp_path / "o", "-q"])
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "q, r" in r.stderr, r.stderr


def test_tune_refuses_nonpositive_weights(tmp_path):
    f = tmp_path / "w.json"
    f.write_text(json.dumps({"controller": "lqr-design", "gains": {"r": [0.04, 0.0]}}))
    r = twsbr_here(["tune", "--controller", "lqr-design", "--init", f, "--steps", "1",
                    "--T", "0.1", "--out", tmp_path / "o", "-q"])
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "positive" in r.stderr, r.stderr
    with pytest.raises(ValueError, match="positive"):
        tu.make_parametrisation("lqr-design", tj.LQRWeights(q=jnp.ones(6), r=jnp.asarray([1.0, -1.0])),
                                tu_par.DEFAULT_FIELDS["lqr-design"])


def test_weights_gain_stores_a_design_on_another_model_as_the_plain_lqr(tmp_path):
    # lqr-design on a heavy nominal model against the plain lqr of weights_gain's K read back from
    # its gains file: the same loop, K once from the rollout's init and once jitted apart
    # (_RTOL_SWEEP); the model matters, so the K of Table 1's model must not give the same rows
    w = LQRWeights(q=jnp.asarray([90.0, 100.0, 95.0, 18.0, 130.0, 0.4]), r=jnp.asarray([0.18, 2.9]))
    model = PlantParams(Mp=40.0)
    space = tj.Space(plant=tj.PlantParams(Mp=tj.Grid(2.0, 30.0, 3)))
    sim = tj.SimOptions(T=1.0)
    path = tmp_path / "K.json"
    save_gains(path, "lqr", "tuned", weights_gain(w, "paper", model), model_Mp_kg=40.0)
    assert json.loads(path.read_text())["controller"] == "lqr"
    two = tj.Execution(chunk=2)  # test_sweep_equals_lqr_nominal's programs
    designed = tj.sweep(tj.plan_sweep("lqr-design", space, gains=w, model=model, sim=sim, linear=False), execution=two)
    stored = tj.sweep(tj.plan_sweep("lqr", space, gains=str(path), sim=sim, linear=False), execution=two)
    other = tj.sweep(tj.plan_sweep("lqr", space, gains=weights_gain(w), sim=sim, linear=False), execution=two)
    metrics = ["rms_tracking_error_m", "max_abs_theta_deg", "peak_torque_Nm"]
    np.testing.assert_array_equal(designed["fell"], stored["fell"])
    np.testing.assert_allclose(designed[metrics], stored[metrics], rtol=_RTOL_SWEEP)
    assert np.abs(designed["max_abs_theta_deg"] - other["max_abs_theta_deg"]).max() > 1e-3
