"""Rare-event fall probabilities (twsbr_jax.analysis.rare, ``twsbr fall-probability``): the
three estimators against the closed form of a case where a fall is a known function of one
parameter, the standard-normal map against scipy's inverse CDFs, a run that cannot progress stops
with a bound, and the command line's output and bad input.

The case: LQR with a 1 N m torque limit and an initial tilt theta0; over T = 1 s the robot falls
exactly when theta0 exceeds a threshold theta* (found here by bisection with the deterministic
simulator: no sensor noise). With theta0 ~ Normal(mu, s), P(fall) = Phi(-(theta* - mu) / s); the
lower tail (theta0 below about -theta*) is more than 7 s below the mean in every case here, a
probability under 1e-12, far below the intervals' widths.

Covers: twsbr_jax.analysis.estimators.options, twsbr_jax.analysis.rare, twsbr_jax.cli.rare,
    twsbr_jax.model.hardware, twsbr_jax.sim.rollout, twsbr_jax.study.axes, twsbr_jax.study.plan,
    twsbr_jax.study.planning, twsbr_jax.study.stats, twsbr_jax.study.sweep
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import tilt_threshold

import twsbr_jax as tj
from twsbr_jax.analysis.rare import RareSearch, fall_probability, needed_mc
from twsbr_jax.cli import main
from twsbr_jax.study.axes import LogNormal, LogUniform, Normal, TruncNormal, Uniform
from twsbr_jax.study.maps import wilson_interval

stats = pytest.importorskip("scipy.stats")  # scipy is in the test extra
T = 1.0
SIM = tj.SimOptions(T=T)
HW = tj.Hardware(torque_limit=1.0)


def _plan(theta0, **kw):
    return tj.plan_sweep("lqr", tj.Space(scenario=tj.Scenario(theta0=theta0), hardware=HW), sim=SIM, **kw)


@pytest.fixture(scope="module")
def theta_star():
    """The fall threshold theta* [rad] (helpers.tilt_threshold)."""
    return tilt_threshold(_plan)


def _truth(theta_star, mu, s):
    return float(stats.norm.sf((theta_star - mu) / s))


def test_plain_monte_carlo_against_the_closed_form_with_a_wilson_interval(theta_star):
    mu, s = 0.2, theta_star / 5.0  # P ~ 0.03 (beta = (theta* - mu) / s ~ 1.9)
    r = fall_probability(_plan(Normal(mu, s)),
                         RareSearch(method="mc", budget=2000, batch=500, target_rel_width=None))
    assert r.method == "mc" and r.simulations == 2000 and r.converged
    k = round(r.p * r.simulations)
    assert r.ci95 == wilson_interval(k, r.simulations)  # exactly the Wilson interval of k in n
    truth = _truth(theta_star, mu, s)
    assert r.ci95[0] < truth < r.ci95[1]  # a 95 % interval (fixed seed: not flaky)


def test_cross_entropy_resolves_a_rare_fall_with_far_fewer_simulations(theta_star):
    mu, s = 0.2, (theta_star - 0.2) / 3.09  # P ~ 1e-3
    truth = _truth(theta_star, mu, s)
    r = fall_probability(_plan(Normal(mu, s)),
                         RareSearch(method="ce", budget=4000, batch=500, target_rel_width=0.3))
    assert r.method == "ce" and r.converged
    assert r.ci95[0] < truth < r.ci95[1]  # the central-limit 95 % interval
    assert r.rel_width <= 0.3 and r.simulations <= 4000
    assert r.simulations < needed_mc(truth, 0.3) / 10  # plain MC would need ~5e4
    # the proposal moved into the failure region: its mean about beta standard deviations out
    assert r.proposal["mean"][0] > 2.5


def test_subset_simulation_on_a_truncated_normal_against_the_closed_form(theta_star):
    mu, s = 0.2, (theta_star - 0.2) / 3.0
    ax = TruncNormal(mu, s, 0.0, math.inf)  # P(theta0 > theta* | theta0 > 0)
    truth = float(stats.norm.sf((theta_star - mu) / s) / stats.norm.cdf(mu / s))
    r = fall_probability(_plan(ax),
                         RareSearch(method="subset", budget=3000, batch=500, target_rel_width=None))
    assert r.method == "subset" and r.converged
    levels = r.levels
    assert list(levels["level"]) == list(range(len(levels))) and len(levels) >= 3
    assert np.all(np.diff(levels["threshold"]) < 0) and levels["threshold"].iloc[-1] == 0.0
    # Au & Beck's c.o.v. as a log-normal 95 % interval; a bias of subset simulation at N = 500
    # is well inside it (it is O(1/N))
    assert r.ci95[0] < truth < r.ci95[1]
    assert 0.05 < r.cov < 0.6  # the c.o.v. of ~3 levels of 500 with correlated chains


@pytest.mark.parametrize("axis, ref", [
    (Normal(1.0, 2.0), lambda: stats.norm(1.0, 2.0)),
    (LogNormal(2.0, 0.3), lambda: stats.lognorm(s=0.3, scale=2.0)),
    (Uniform(-1.0, 3.0), lambda: stats.uniform(-1.0, 4.0)),
    (LogUniform(0.1, 10.0), lambda: stats.loguniform(0.1, 10.0)),
    (TruncNormal(2.0, 0.5, 0.0, math.inf), lambda: stats.truncnorm(-4.0, math.inf, loc=2.0, scale=0.5)),
    (TruncNormal(0.0, 1.0, 3.0, math.inf), lambda: stats.truncnorm(3.0, math.inf)),
    (TruncNormal(0.0, 1.0, -2.0, 1.0), lambda: stats.truncnorm(-2.0, 1.0)),
])
def test_the_standard_normal_map_is_each_axis_inverse_cdf(axis, ref):
    d = ref()
    z = np.array([-6.0, -2.0, -0.3, 0.0, 0.7, 2.5, 6.0])
    # scipy in the tail each z lies in (ppf of the cdf below 0, isf of the sf above): where it
    # keeps its digits; agreement to 1e-8 relative allows the far tails' rounding
    want = np.where(z < 0, d.ppf(stats.norm.cdf(z)), d.isf(stats.norm.sf(z)))
    np.testing.assert_allclose(axis.from_normal(z), want, rtol=1e-8, atol=1e-12)


def test_a_run_that_cannot_reach_the_failure_region_stops_with_a_bound():
    # the disturbance pulse starts after the horizon: its amplitude changes nothing, every
    # sample's robustness is the same and no level can lower the threshold
    plan = tj.plan_sweep("lqr", tj.Space(scenario=tj.Scenario(disturbance=Normal(0.0, 1.0), disturbance_start=5.0),
                                         hardware=HW), sim=SIM)
    for method in ("subset", "ce"):
        r = fall_probability(plan, RareSearch(method=method, budget=20000, batch=500))
        assert not r.converged and r.p == 0.0
        assert "no progress" in r.statement and "its threshold stopped falling" in r.statement
        # every level ties: the bound is the first level's, Wilson's upper end for 0 of 500
        assert r.ci95[1] == pytest.approx(wilson_interval(0, 500)[1], rel=1e-12)
        assert r.simulations < 2000  # it stopped after its first levels, not at the budget


def test_auto_picks_monte_carlo_for_a_common_fall_and_ce_for_a_rare_one(theta_star):
    common = fall_probability(_plan(Normal(0.2, theta_star / 3.0)),
                              RareSearch(budget=4000, batch=500, target_rel_width=0.5))
    assert common.method == "mc"
    rare = fall_probability(_plan(Normal(0.2, (theta_star - 0.2) / 3.09)),
                            RareSearch(budget=4000, batch=500, target_rel_width=0.5))
    assert rare.method == "ce" and "auto: a pilot of 500" in rare.statement


def _cli(capsys, *argv):
    capsys.readouterr()
    status = main(["fall-probability", "--controller", "lqr", "--torque-limit", "1", "--T", str(T), *argv])
    out = capsys.readouterr()
    return status, out.out, out.err


def test_command_line_json_and_files(capsys, tmp_path, theta_star):
    status, out, err = _cli(capsys, "--theta0", f"normal:0.2:{theta_star / 3.0}", "--method", "mc",
                            "--budget", "500", "--batch", "500", "--json", "--out", str(tmp_path / "fp"))
    assert status == 0, err
    rec = json.loads(out.strip().splitlines()[-1])
    assert {"p", "ci95", "simulations", "method"} <= set(rec)
    assert rec["method"] == "mc" and rec["simulations"] == 500 and len(rec["ci95"]) == 2
    assert rec["ci95"][0] <= rec["p"] <= rec["ci95"][1]
    # p ~ 0.03 in 500 simulations: a width near 1, so the default target of 0.3 is said to be missed
    assert "the target width 0.3 was not reached within the budget" in rec["statement"]
    assert (tmp_path / "fp" / "fall_probability.png").stat().st_size > 0
    saved = json.loads((tmp_path / "fp" / "fall_probability.json").read_text())
    assert saved["p"] == rec["p"] and saved["requirements"] == ["no-fall"]


@pytest.mark.parametrize("argv, needle", [
    (["--theta0", "0.1"], "no random axis"),
    (["--theta0", "normal:0:0.1", "--mp", "1:3:3"], "run one estimate per grid point"),
    (["--theta0", "normal:0:0.1", "--require", "nonesuch<=1"], "nonesuch"),
    (["--theta0", "normal:0:0.1", "--method", "subset", "--budget", "100"], "too small for one level"),
    (["--theta0", "normal:0:0.1", "--method", "ce", "--budget", "100"], "too small for one level"),
    (["--theta0", "normal:0:0.1", "--method", "bogus"], "method must be one of"),
    (["--theta0", "normal:0:0.1", "--target-rel-width", "-1"], "target_rel_width must be positive"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, argv, needle):
    status, out, err = _cli(capsys, *argv)
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twsbr: error: ") and needle in lines[0], err
