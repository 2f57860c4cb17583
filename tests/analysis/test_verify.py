"""A design verified apart from its tuning (twsbr_jax.analysis.verify, `twsbr verify`) and the
first-fall's batched corners: on a short horizon and a small box the batched corners value each
corner as its own sweep does, the verification's record keeps each method's first falling mass
and the lowest, its worst point replays falling and its last safe point standing, bad input is
one line with exit status 2.

Covers: twsbr_jax.analysis.verify, twsbr_jax.cli.verify, twsbr_jax.analysis.first_fall
"""

import json

import pandas as pd
import pytest
from helpers import twsbr_here

import twsbr_jax as tj
from twsbr_jax.analysis import first_fall as ff
from twsbr_jax.analysis import verify as vf
from twsbr_jax.study.axes import Uniform, Values

T = 3.0
# the first-fall tests' box (LQR, Table 2: torque limit 4-6 N m, tilt bias of either sign, noisy
# tilt sensing; 8 corners): at T = 3 s its first falling mass in 5-60 kg is near 25 kg
HW = tj.Hardware(torque_limit=Uniform(4.0, 6.0), noise=tj.Channels(theta=Uniform(0.0005, 0.002)),
                 bias=tj.Channels(theta=Uniform(-0.0087, 0.0087)))
# 8 simulations a mass for each method: the gradient's first generation (7) and its re-run, no
# step (its steps are the gradient search's tests'); 3 masses (60, 5, 32.5 kg) to 28 kg
# a one-point sweep of 4 realisations (a sample's bits do not depend on it), on one device: its
# slot programs compile once each, not once per device (the corners' batch runs on both)
CHUNK4 = tj.Execution(chunk=4, devices=1)
OPTIONS = vf.VerifyOptions(budget=4, budget_factor=2, population=8, valuation=ff.Valuation(4, 0.5))


def _plan(hardware=HW, T=T):
    return tj.plan_sweep("lqr", tj.Space(hardware=hardware), sim=tj.SimOptions(T=T))


def test_batched_corners_value_each_corner_as_its_own_sweep():
    """One batch of every corner (a delay set among the axes) gives each corner's own sweep's
    quantile bit for bit, and the verdict a pass corner by corner stopping at the first fall gave."""
    hw = tj.Hardware(torque_limit=Uniform(4.0, 6.0), delay_steps=Values(0, 1, 2),
                     noise=tj.Channels(theta=0.002), bias=tj.Channels(theta=Uniform(-0.0087, 0.0087)))
    plan, reqs = ff.plan_requirements(_plan(hw))
    corners, total = ff.corner_points(plan)
    assert total == len(corners) == 8 and {c["delay_steps"] for c in corners} == {0, 2}
    val = ff.Valuation(4, 0.5)
    mass = 30.0  # some corners fall there (the delay of 0 with the lower torque limit), some not
    # in calls of 16 rows, the search's below (population x realisations): its compiled program,
    # not one padded to the default 1024 rows for these 32
    batched = ff.corner_values(plan, mass, corners, val, chunk=16)
    alone = [ff.quantile_value(tj.sweep(ff.point_plan(plan, mass, c, reqs, 4), execution=CHUNK4), 0.5) for c in corners]
    assert batched.tolist() == alone and min(alone) < 0 <= max(alone)
    search = tj.Search(method="cem", budget=16, population=4, realisations=4, quantile=0.5,
                       stop_at_violation=True)
    for order in (corners, corners[::-1]):
        step = ff.mass_step(plan, mass, search, order)
        values = [alone[corners.index(c)] for c in order]
        i = next(k for k, v in enumerate(values) if v < 0)  # the first falling corner, in order
        assert step.falls and (step.point, step.robustness, step.found_by) == (order[i], values[i], "corner")
        assert (step.corners, step.simulations, step.search_robustness) == (8, 32, None)


@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify")
    r = tj.verify_design(_plan(), (5.0, 60.0), tol=28.0, options=OPTIONS, stated_kg=40.0)
    return r, vf.save_verification(r, _plan(), out), out


def test_the_record_keeps_each_method_and_the_lowest(verified):
    r, rec, _ = verified
    by = {m.method: m.first_falling_mass_kg for m in r.methods}
    assert set(by) == {"cem", "gradient"} and all(v is not None for v in by.values())
    assert r.verified_first_fall_kg == min(by.values()) and by[r.by] == r.verified_first_fall_kg
    assert [m.seed for m in r.methods] == [vf.VERIFY_SEEDS] * 2  # kept apart from the tuning's seed 0
    assert all(m.budget == 8 for m in r.methods)
    # every corner at every mass, each candidate the median of 4 realisations
    for m in r.methods:
        assert m.result.corners_tried == m.result.corners_total == 8
        assert all(s.corners == 8 for s in m.result.steps) and m.result.realisations == 4
    # a fall below the stated 40 kg: reported with both numbers, not dropped
    assert r.holds is False and r.verified_first_fall_kg <= 40.0 and "40" in r.statement
    assert rec["by_method"] == by and rec["verified_first_fall_kg"] == r.verified_first_fall_kg
    assert rec["stated_kg"] == 40.0 and rec["holds"] is False and rec["tracking"] is None
    assert r.simulations == sum(m.simulations for m in r.methods)


def test_the_methods_share_the_corners_of_a_mass(verified):
    """A mass both methods try has its corners simulated once: the second method reuses the
    first's values (the same corners and valuation), so its step costs only its search."""
    r, _, _ = verified
    cem, grad = r.methods
    first = {s.Mp_kg: s for s in cem.result.steps}
    assert any(s.Mp_kg in first for s in grad.result.steps)  # the bisections start at the same masses
    for s in grad.result.steps:
        search = 0 if s.search_robustness is None else 8 + 4  # its budget, then its worst point valued
        if s.Mp_kg in first:
            assert s.corner_robustness == first[s.Mp_kg].corner_robustness and s.simulations == search
        else:
            assert s.simulations == 8 * 4 + search


def test_the_worst_point_replays_falling_and_the_last_safe_one_standing(verified):
    r, rec, out = verified
    assert rec["at_first"]["replay_robustness"] < 0 <= rec["last_safe"]["replay_robustness"]
    assert rec["at_first"]["replay_robustness"] == r.at_first.robustness  # bit for bit
    for name, fell, said in (("at_first", True, "fell at"), ("last_safe", False, "did not fall")):
        rows = pd.read_csv(out / f"{name}.csv", comment="#")
        assert len(rows) == 4
        sample = int(rows.loc[rows["fell"] == fell, "sample"].iloc[0])
        done = twsbr_here(["replay", out / f"{name}.csv", "--sample", sample, "--out", out / name])
        assert done.returncode == 0 and said in done.stdout, done.stderr
    assert json.loads((out / "verification.json").read_text())["by_method"] == rec["by_method"]


@pytest.mark.parametrize("kwargs, message", [
    (dict(options=OPTIONS, stated_kg=80.0), "outside the mass range"),
    (dict(mass_range=(60.0, 5.0)), "empty or reversed"),
])
def test_bad_input_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        tj.verify_design(_plan(), **{"mass_range": (5.0, 60.0), **kwargs})


@pytest.mark.parametrize("kwargs, message", [
    (dict(methods=()), "methods"), (dict(methods=("cem", "cem")), "methods"),
    (dict(methods=("sobol",)), "methods"), (dict(budget_factor=0), "budget factor"),
    (dict(seed=vf.VERIFY_SEEDS), "below 1,000,000"), (dict(corners="some"), "corners"),
    (dict(valuation=ff.Valuation(4, 1.5)), "quantile"),
])
def test_bad_options_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        vf.VerifyOptions(**kwargs)


BOX = ["verify", "--controller", "lqr", "--T", "3", "--torque-limit", "uniform:4:6",
       "--sensor-bias", "theta=uniform:-0.0087:0.0087", "--mass", "5:60"]


@pytest.mark.parametrize("extra, message", [
    (["--mass", "60:5"], "empty or reversed"),
    (["--mp", "uniform:3:40"], "not --mp"),
    (["--corners", "0"], "corners"),
    (["--methods", "cem,foo"], "methods"),
    (["--budget-factor", "0"], "budget factor"),
    (["--search-seed", "1000000"], "below 1,000,000"),
    (["--stated-mass", "200"], "outside the mass range"),
    (["--stated-mass", "x"], "--stated-mass"),
    (["--quantile", "1.5"], "quantile"),
])
def test_cli_bad_input_one_line_exit_2(extra, message):
    done = twsbr_here([*BOX, *extra])
    err = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and len(err) == 1 and err[0].startswith("twsbr: error:") and message in err[0], err
