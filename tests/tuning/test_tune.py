"""Tests of twsbr_jax/tuning and ``twsbr tune``: short horizons and few samples (fast).

Covers: twsbr_jax.cli.tune, twsbr_jax.control.gainsets, twsbr_jax.model.hardware,
    twsbr_jax.model.params, twsbr_jax.sim.batching, twsbr_jax.sim.rollout, twsbr_jax.study.axes,
    twsbr_jax.study.plan, twsbr_jax.tuning.cost, twsbr_jax.tuning.loop,
    twsbr_jax.tuning.parametrisation, twsbr_jax.tuning.plan, twsbr_jax.tuning.samples
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twsbr_jax as tj
from twsbr_jax import cli
from twsbr_jax import tuning as tu
from twsbr_jax.control.gainsets import load_gains, named_gains
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import cast_tree
from twsbr_jax.sim.rollout import make_config
from twsbr_jax.study.axes import Grid, Uniform
from twsbr_jax.tuning import loop as tu_loop
from twsbr_jax.tuning import parametrisation as tu_par
from twsbr_jax.tuning import plan as tu_plan

# Central differences in the log-gains with step H: truncation O(H^2 f''') ~ 1e-10 and round-off
# ~ eps |f| / H ~ 1e-11 relative, far below this; what is left is the rare kink of a max or of
# |dC_theta| (chattering) falling inside +-H, which moves a derivative by much less than 1e-6.
_FD_STEP = 1e-5
_FD_RTOL = 1e-6
# Mp = 0.3 kg diverges within ~10 steps under Table 2's SMC (its 1 kHz loop is unstable there):
# it loses ~98 % of the 0.5 s horizon, so the fall term alone, halved by the 2-sample mean, is ~5;
# a survivor's cost over 0.5 s is far below it (the 3 kg sample's: 0.06)
_FALL_FLOOR = 4.0
# the horizon of the gradient tests: 500 steps (5 rematerialised blocks of 100 in reverse mode),
# the pulse starting at 0.2 s inside it; the properties checked do not need a longer one
_T_GRAD = 0.5


def _loss(mp, ud, T, checkpoint_every=0, controller="smc", objective=("mean", 1.0)):
    ctrl = tj.get_controller(controller)
    init = named_gains(controller, tu_plan.DEFAULT_INITIAL.get(controller, "paper"))
    par = tu.make_parametrisation(controller, init, tu_par.DEFAULT_FIELDS[controller])
    params, scen = tu.sample_batch(np.asarray(mp, float), np.asarray(ud, float), jnp.float64)
    # the pulse starts inside the short horizon, so the tilt loop is excited
    scen = scen._replace(disturbance_start=jnp.full(len(mp), 0.2))
    config = make_config(T, 1e-3, checkpoint_every=checkpoint_every)
    f = tu.make_loss(ctrl, config, par, len(mp), T, tu.CostWeights(), objective, jnp.float64)
    model = cast_tree(PlantParams(), jnp.float64)
    return f, par.initial_z(), (params, model, scen)


#: the jitted value-and-gradient functions of _value_and_grad, by (batch size, horizon,
#: checkpoints, mode): the loss depends on nothing else (the batch is its argument)
_VG = {}


def _value_and_grad(mp, ud, T, checkpoint_every, mode):
    """One compiled program for the loss's value and gradient: ``vg(z) -> ((value, aux), grads)``
    (the batch as arguments, not constants, and one jitted function per batch size, horizon,
    checkpoints and mode: the same shapes are one program, traced and compiled once in this
    module), and the initial ``z``."""
    f, z0, args = _loss(mp, ud, T, checkpoint_every=checkpoint_every)
    key = (len(mp), T, checkpoint_every, mode)
    if key not in _VG:
        _VG[key] = jax.jit(tu.loss_and_grad(f, mode))
    vg = _VG[key]
    return lambda z: vg(z, *args), z0


@pytest.mark.parametrize("mode, checkpoint_every", [("forward", 0), ("reverse", 100)])
def test_gradient_matches_central_differences(mode, checkpoint_every):
    # 500 steps: 5 rematerialised blocks in reverse mode
    vg, z0 = _value_and_grad([3.0, 20.0], [0.5, -0.3], _T_GRAD, checkpoint_every, mode)
    (_, _), g = vg(z0)
    loss = lambda z: vg(z)[0][0]  # the gradient's program: no second compile for the values
    # entries far below the largest (the heading loop is barely excited in 0.5 s) are compared
    # in absolute terms, against the round-off of the loss divided by H
    atol = _FD_RTOL * max(float(jnp.max(jnp.abs(x))) for x in g.values())
    for field in z0:
        for i in range(z0[field].shape[0]):
            def at(h):
                return float(loss({**z0, field: z0[field].at[i].add(h)}))

            fd = (at(_FD_STEP) - at(-_FD_STEP)) / (2 * _FD_STEP)
            np.testing.assert_allclose(float(g[field][i]), fd, rtol=_FD_RTOL, atol=atol,
                                       err_msg=f"{field}[{i}]")


@pytest.mark.parametrize("mode", tu.GRAD_MODES)
def test_fallen_samples_give_finite_gradients(mode):
    # checkpoints only change what reverse mode stores: each mode with the tuning's default
    # (prepare_tuning: none in forward mode, 100 here in reverse), as in
    # test_gradient_matches_central_differences, whose programs these are
    vg, z0 = _value_and_grad([3.0, 0.3], [0.0, 0.0], _T_GRAD, 100 if mode == "reverse" else 0, mode)
    (value, (costs, metrics)), g = vg(z0)
    assert bool(metrics.fell[1]) and not bool(metrics.fell[0])
    assert np.isfinite(value) and value > _FALL_FLOOR
    leaves = jax.tree_util.tree_leaves(g)
    assert all(np.all(np.isfinite(x)) for x in leaves)
    assert any(np.any(x != 0) for x in leaves)


def test_guard_zeroes_and_counts_nonfinite():
    g, n = tu_loop._guard({"c": jnp.asarray([1.0, jnp.nan, jnp.inf]), "eta": jnp.asarray([2.0])})
    assert int(n) == 2
    np.testing.assert_array_equal(g["c"], [1.0, 0.0, 0.0])


def test_cvar_is_mean_of_worst_tail():
    c = jnp.asarray([1.0, 5.0, 2.0, 4.0])
    assert float(tu.aggregate(c, tu.parse_objective("cvar:0.5"))) == pytest.approx(4.5)
    assert float(tu.aggregate(c, tu.parse_objective("cvar:0.1"))) == pytest.approx(5.0)
    assert float(tu.aggregate(c, tu.parse_objective("mean"))) == pytest.approx(3.0)


def test_pid_parametrisation_keeps_signs_and_zeros():
    init = named_gains("pid", "search")
    par = tu.make_parametrisation("pid", init, tu_par.PID_FIELDS)
    z = jax.tree_util.tree_map(lambda x: x + 0.7, par.initial_z())
    g = par.to_gains(z)
    for f in tu_par.PID_FIELDS:
        a, b = np.asarray(getattr(init, f)), np.asarray(getattr(g, f))
        np.testing.assert_array_equal(np.sign(a), np.sign(b))
        np.testing.assert_allclose(np.abs(b[a != 0]), np.abs(a[a != 0]) * np.exp(0.7), rtol=1e-12)
    np.testing.assert_allclose(par.to_gains(par.initial_z()).kp, init.kp, rtol=1e-12)


def test_few_steps_reduce_loss_and_outputs_round_trip(tmp_path):
    plan = tj.plan_tuning("smc", tj.Space(plant=tj.PlantParams(Mp=Grid(3.0, 10.0, 2))),
                          optimizer=tj.Adam(lr=0.05), steps=3, evaluation=tj.Evaluation(samples=2, T=0.5),
                          sim=tj.SimOptions(T=1.0), samples=2)
    r = tj.tune(plan, out=tmp_path)
    loss = r.history["loss"].to_numpy()
    assert loss[-1] < loss[0]
    assert r.history["nonfinite_grads"].sum() == 0
    for f in ("tuned_gains.json", "tuning.csv", "tuning.png", "tuning_eval.csv"):
        assert (tmp_path / f).is_file()
    for f in ("tuning.csv", "tuning_eval.csv"):  # their provenance (tests/io/test_provenance.py)
        rec = json.loads((tmp_path / f"{f}.meta.json").read_text())
        assert rec["kind"] == "tune" and rec["settings"]["tuned_gains"]["c"] == np.asarray(r.gains.c).tolist()
        assert rec["settings"]["initial_gains"]["eta"] == np.asarray(r.initial.eta).tolist()
    name, g = load_gains(tmp_path / "tuned_gains.json", "smc")
    assert name == "tuned"
    for f in g._fields:
        np.testing.assert_allclose(np.asarray(getattr(g, f)), np.asarray(getattr(r.gains, f)), rtol=1e-15)
    assert float(g.sigma) == 1.0
    doc = json.loads((tmp_path / "tuned_gains.json").read_text())
    assert doc["controller"] == "smc" and doc["best_step"] == r.best_step
    import pandas as pd

    h = pd.read_csv(tmp_path / "tuning.csv")
    assert {"step", "loss", "grad_norm", "nonfinite_grads", "c1", "eta3"} <= set(h.columns)
    ev = pd.read_csv(tmp_path / "tuning_eval.csv")
    assert set(ev["split"]) == {"heldout", "paper_case"}
    assert set(ev["gains"]) == {"paper", "tuned"}
    assert len(ev) == 2 * (2 + 5)


def test_two_devices_tune_as_one(monkeypatch):
    """The tuning's step program split over two devices (its default on a two-core machine, where
    ``TWSBR_DEVICES`` is not set; this session's default is one) descends as on one device: the
    same losses and gains to round-off (1e-12 relative: each device sums its share of the batch)."""
    plan = tj.plan_tuning("smc", tj.Space(plant=tj.PlantParams(Mp=Grid(3.0, 10.0, 2))),
                          optimizer=tj.Adam(lr=0.05), steps=2, evaluation=None, sim=tj.SimOptions(T=1.0),
                          samples=2)  # on one device: test_few_steps_reduce_loss_and_outputs_round_trip's program
    runs = []
    for k in ("1", "2"):
        monkeypatch.setenv("TWSBR_DEVICES", k)
        runs.append(tj.tune(plan))
    one, two = runs
    np.testing.assert_allclose(two.history["loss"], one.history["loss"], rtol=1e-12)
    for f in one.gains._fields:
        np.testing.assert_allclose(np.asarray(getattr(two.gains, f)), np.asarray(getattr(one.gains, f)), rtol=1e-12)
    assert one.history["loss"].iloc[-1] != one.history["loss"].iloc[0]  # it moved: a comparison of something


@pytest.mark.parametrize("bad, needle", [
    (["--objective", "median"], "objective must be 'mean' or 'cvar:ALPHA', got 'median'"),
    (["--objective", "cvar:1.5"], "ALPHA in 'cvar:1.5' must be a number in (0, 1]"),
    (["--steps", "0"], "steps must be at least 1, got '0'"),
    (["--grad", "sideways"], "grad must be forward or reverse, got 'sideways'"),
    (["--fields", "c,sigma"],
     "tuned fields for smc must be some of c, eta, k_v, k_w, eps, got c, sigma"),
    (["--controller", "mpc"], "unknown controller 'mpc'"),
    (["--mp", "uniform:5:1"], "mp: 'uniform:5:1' needs LO < HI"),
])
def test_cli_errors_are_one_line_exit_2(bad, needle, tmp_path, capsys):
    argv = ["tune", "--controller", "smc", "--out", str(tmp_path), "--T", "1"]
    rc = cli.main(argv + bad)
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twsbr: error:"), lines
    assert needle.lower() in lines[0].lower(), lines


def test_tune_under_uncertainty_draws_every_axis_and_holds_out_seeds(tmp_path):
    # noisy, saturated, delayed, parameter-uncertain training plants; the held-out plants come
    # from eval_seed: other masses, other noise realisations (a 0.5 s training horizon, as the
    # evaluation's: none of this depends on its length, and the three tunings run it)
    space = tj.Space(plant=tj.PlantParams(Mp=Uniform(3.0, 10.0), R=Uniform(0.09, 0.11)),
                     hardware=tj.Hardware(torque_limit=4.0, delay_steps=1.0,
                                          noise=tj.Channels(theta=0.002, phi_dot=0.01),
                                          bias=tj.Channels(theta=0.005)))
    kw = dict(optimizer=tj.Adam(lr=0.05), steps=2, sim=tj.SimOptions(T=0.5), samples=2)
    r = tj.tune(tj.plan_tuning("smc", space, evaluation=tj.Evaluation(samples=3, T=0.5), **kw), out=tmp_path)
    assert np.all(np.isfinite(r.history["loss"]))
    ev = r.evaluation
    held = ev[ev["split"] == "heldout"]
    assert {"R_m", "torque_limit_Nm", "delay_steps", "noise_theta_rad", "bias_theta_rad"} <= set(ev.columns)
    assert held["R_m"].between(0.09, 0.11).all() and held["R_m"].nunique() == 3
    doc = json.loads((tmp_path / "tuned_gains.json").read_text())
    assert doc["uncertainty"]["axes"]["torque_limit_Nm"] == "4"
    # the same tuning again is the same (noise from the seed); another seed is another draw
    again = tj.tune(tj.plan_tuning("smc", space, evaluation=None, **kw))
    assert again.evaluation is None
    np.testing.assert_array_equal(again.history["loss"], r.history["loss"])
    other = tj.tune(tj.plan_tuning("smc", space, evaluation=None, seed=5, **kw))
    assert other.history["loss"].iloc[0] != r.history["loss"].iloc[0]
