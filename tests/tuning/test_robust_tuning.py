"""Tests of the robust tuning (a scenario set grown by the worst-case search) on a tiny case: the
SMC on T = 2 s, a tilt bound of 0.9 deg that Table 2's gains break at the heavy end of the box
Mp in [0.5, 50] kg (the training plants drawn from it too), a CEM search of 32 simulations; the
run itself through ``twsbr tune --robust``.

Covers: twsbr_jax.tuning.rounds, twsbr_jax.tuning.robust, twsbr_jax.tuning.plan,
    twsbr_jax.viz.analysis, twsbr_jax.cli.tune
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import twsbr_jax as tj
from twsbr_jax import cli
from twsbr_jax.cli import build_parser
from twsbr_jax.cli.options import ArgValues
from twsbr_jax.control.gainsets import load_gains
from twsbr_jax.sim.batching import cast_tree
from twsbr_jax.study.axes import Uniform
from twsbr_jax.study.batch import batch_from_rows
from twsbr_jax.tuning import rounds as tr
from twsbr_jax.tuning.loop import loss_and_grad, prepare_tuning
from twsbr_jax.tuning.robust import check_robust

jax.config.update("jax_enable_x64", True)

REQ = "max_abs_theta_deg<=0.9"
BOX = tj.Space(plant=tj.PlantParams(Mp=Uniform(0.5, 50.0)))
SEARCH = tj.Search(method="cem", budget=32, population=16)
TRAIN = BOX
SIM = tj.SimOptions(T=2.0)


def robust_plan(**kw):
    r = tj.Robust(BOX, requirements=(REQ,), **{**dict(rounds=3, round_steps=5, search=SEARCH), **kw})
    return tj.plan_tuning("smc", TRAIN, objective=r, sim=SIM, samples=4, evaluation=None)


ARGV = ["tune", "--controller", "smc", "--robust", "--mp", "uniform:0.5:50", "--require", REQ, "--rounds", "3",
        "--round-steps", "5", "--method", "cem", "--budget", "32", "--population", "16", "--samples", "4",
        "--T", "2", "--no-eval"]


def cli_plan(out):
    """The plan ``twsbr tune`` builds from ``ARGV``."""
    args = build_parser().parse_args([*ARGV, "--out", str(out)])
    declared = build_parser().commands.declared["tune"]
    return declared.build(ArgValues(args, declared.options)).plan


@pytest.fixture(scope="module")
def robust_run(tmp_path_factory):
    """The robust tuning run by the command line: its rounds.csv and gains, and the directory."""
    out = tmp_path_factory.mktemp("robust")
    assert cli.main([*ARGV, "--out", str(out)]) == 0
    _, gains = load_gains(out / "tuned_gains.json", tj.get_controller("smc"))
    return pd.read_csv(out / "rounds.csv"), gains, out


def _box_worst(gains):
    plan = tj.plan_sweep("smc", BOX, gains=gains, sim=SIM, requirements=(REQ,))
    return tj.worst_case(plan, SEARCH)


def test_the_robust_tuning_meets_the_box_where_the_mean_tuning_does_not(robust_run):
    rounds, gains, out = robust_run
    assert rounds["search_robustness"].iloc[0] < 0  # Table 2's gains break the bound on the box
    assert rounds["converged"].iloc[-1] and rounds["search_robustness"].iloc[-1] >= 0
    assert not rounds["violated"].iloc[-1]
    assert _box_worst(gains).robustness >= 0  # the final search's seed is not this one's
    mean = tj.tune(tj.plan_tuning("smc", TRAIN, steps=10, sim=SIM, samples=4, evaluation=None))
    assert _box_worst(mean.gains).robustness < 0
    # the documented files: rounds.csv's columns, the figure, the gains file
    assert list(rounds.columns[:len(tr.ROUND_COLUMNS)]) == list(tr.ROUND_COLUMNS)
    assert {"c1", "eta3"} <= set(rounds.columns) and (out / "rounds.png").stat().st_size > 0
    assert json.loads((out / "tuned_gains.json").read_text())["converged"]
    assert (rounds["set_size"].diff().dropna() >= 0).all()
    assert (rounds["simulations"] == rounds["search_simulations"] + rounds["tuning_simulations"]).all()


def test_the_penalised_loss_has_the_gradient_of_central_differences():
    plan = robust_plan(penalty=3.0)
    prep = prepare_tuning(plan)
    box = check_robust(plan, build=True)
    s = tr.Scenarios(box, 1, 3, prep.dtype)
    s.add(pd.DataFrame({"Mp_kg": [50.0, 30.0]}))
    params, scen = batch_from_rows(prep.table, prep.scenario, prep.dtype, prep.axes, plan.seed)
    args = (jnp.asarray(3.0), params, cast_tree(prep.nominal, prep.dtype), scen, *s.batch())
    loss = tr.make_robust_loss(plan, prep, box)
    z = prep.par.initial_z()
    vg = jax.jit(lambda z_: loss_and_grad(loss, "forward")(z_, *args))  # one program for both
    (_, (_, worst, _)), grad = vg(z)
    f = lambda z_: float(vg(z_)[0][0])
    assert float(worst) < 0  # the set is violated: the penalty acts
    h = 1e-5
    for field in ("c", "eta"):
        for i in range(3):
            e = jnp.zeros(3).at[i].set(h)
            up, dn = dict(z, **{field: z[field] + e}), dict(z, **{field: z[field] - e})
            fd = (f(up) - f(dn)) / (2 * h)
            assert abs(float(grad[field][i]) - fd) <= 1e-5 * max(1.0, abs(fd)), (field, i)


class Interrupted(Exception):
    pass


def test_a_resumed_run_is_the_uninterrupted_one_and_another_plan_is_refused(robust_run, tmp_path):
    rounds, gains, _ = robust_run
    plan = cli_plan(tmp_path)

    def stop(line):
        if line["round"] == 0:
            raise Interrupted

    with pytest.raises(Interrupted):
        tj.tune_robust(plan, out=tmp_path, each=stop)
    assert len(json.loads((tmp_path / tr.STATE).read_text())["rounds"]) == 1
    again = tj.tune_robust(plan, out=tmp_path)
    cols = [c for c in rounds.columns if c != "wall_s"]
    pd.testing.assert_frame_equal(again.rounds[cols], rounds[cols], check_exact=False, rtol=1e-8, check_dtype=False)
    np.testing.assert_allclose(np.asarray(again.gains.eta), np.asarray(gains.eta), rtol=1e-12)
    with pytest.raises(ValueError, match="another plan"):
        tj.tune_robust(robust_plan(tolerance=0.5), out=tmp_path)


@pytest.mark.parametrize("make, match", [
    (lambda: tj.Robust(BOX, rounds=0), "rounds must be at least 1"),
    (lambda: tj.Robust(BOX, round_steps=0), "round_steps must be at least 1"),
    (lambda: tj.Robust(BOX, requirements=("max_tilt<<3",)), "requirement"),
    (lambda: robust_plan(mass=80.0), "outside the box's mass axis"),
    (lambda: tj.plan_tuning("smc", TRAIN, objective=tj.Robust(tj.Space(plant=tj.PlantParams(Mp=5.0)))),
     "the box is empty"),
    (lambda: tj.plan_tuning("smc", TRAIN, gains=tj.Tunable(fields=()), objective=tj.Robust(BOX)),
     "tuned fields"),
])
def test_bad_robust_input_is_one_line(make, match):
    with pytest.raises(ValueError, match=match) as e:
        make()
    assert "\n" not in str(e.value)


def test_a_robust_plan_runs_by_tune_robust_only():
    with pytest.raises(ValueError, match="tune_robust"):
        tj.tune(robust_plan())


@pytest.mark.parametrize("extra, match", [
    (["--mp", "5"], "the box is empty"),
    (["--mp", "uniform:5:1"], "LO < HI"),
    (["--mass", "80"], "outside the box's mass axis"),
    (["--require", "max_tilt<<3"], "requirement"),
    (["--rounds", "0"], "rounds must be at least 1"),
    (["--budget", "0"], "budget must be at least 1"),
    (["--robust-truncation", "-1"], "truncation"),
    (["--fields", ","], "tuned fields"),
])
def test_bad_robust_command_lines_are_one_line_exit_2(extra, match, tmp_path, capsys):
    assert cli.main([*ARGV, *extra, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("twsbr: error:") and match in err[0], err


def test_fall_slope_reaches_the_set_programs_and_the_fingerprint(tmp_path):
    """``--fall-slope`` is ``Robust(fall_slope=True)``: recorded (a rerun without it in the same
    directory is another plan) and left out of the record when off, so the plans made before
    the option existed keep their fingerprint."""
    args = build_parser().parse_args([*ARGV, "--fall-slope", "--out", str(tmp_path)])
    declared = build_parser().commands.declared["tune"]
    plan = declared.build(ArgValues(args, declared.options)).plan
    assert plan.robust.fall_slope
    assert plan.robust.to_dict()["fall_slope"] is True
    off = cli_plan(tmp_path)
    assert "fall_slope" not in off.robust.to_dict()
    assert tr.fingerprint(plan) != tr.fingerprint(off)
