"""Certificates (twsbr_jax.analysis.certify and .bounds, ``twsbr certify``): the exact binomial
tails against scipy at C = 0.999; the coverage of each method's verdicts on Bernoulli streams of
known p at C = 0.9 and 0.99 (pure statistics, no simulation); pass, fail and inconclusive on a
plan whose violation probability is known in closed form; the records (replayable violations);
bad input.

The closed-form case is tests/analysis/test_rare.py's: LQR with a 1 N m torque limit and an
initial tilt theta0 over T = 1 s falls exactly when theta0 exceeds a threshold theta* (found by
bisection with the deterministic simulator); with theta0 ~ Normal(mu, s), P(fall) =
Phi(-(theta* - mu) / s) (the lower tail, below about -theta*, more than 7 s from the mean).

Covers: twsbr_jax.analysis.bounds, twsbr_jax.analysis.certify, twsbr_jax.cli.certify,
    twsbr_jax.cli.replay, twsbr_jax.model.hardware, twsbr_jax.sim.rollout, twsbr_jax.study.axes,
    twsbr_jax.study.plan, twsbr_jax.study.planning, twsbr_jax.study.stats, twsbr_jax.study.sweep
"""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pandas as pd
import pytest
from helpers import tilt_threshold

import twsbr_jax as tj
from twsbr_jax.analysis import bounds
from twsbr_jax.analysis.certify import CERTIFY_TAG, certificate_plan, certificate_seed, dry_run
from twsbr_jax.cli import main
from twsbr_jax.study.axes import Normal
from twsbr_jax.study.maps import wilson_interval

stats = pytest.importorskip("scipy.stats")  # scipy is in the test extra
T = 1.0
SIM = tj.SimOptions(T=T)
HW = tj.Hardware(torque_limit=1.0)


# -- the exact tails ----------------------------------------------------------------------------

CASES = [(0, 6905), (0, 69075), (1, 10), (3, 1000), (50, 100000), (999, 1000), (7, 8192),
         (120, 8192), (5000, 10000), (10, 10**6)]


@pytest.mark.parametrize("k, n", CASES)
def test_clopper_pearson_bounds_are_scipys_beta_quantiles_at_0_999(k, n):
    a = 1e-3
    want_up = 1.0 if k == n else stats.beta.ppf(1 - a, k + 1, n - k)
    want_lo = 0.0 if k == 0 else stats.beta.ppf(a, k, n - k + 1)
    assert bounds.cp_upper(k, n, a) == pytest.approx(want_up, rel=1e-8)
    assert bounds.cp_lower(k, n, a) == pytest.approx(want_lo, rel=1e-8, abs=0.0)


@pytest.mark.parametrize("k, n", CASES)
@pytest.mark.parametrize("p", [1e-4, 1e-3, 0.02, 0.5])
def test_binomial_tails_are_binomtests_p_values(k, n, p):
    less = stats.binomtest(k, n, p, alternative="less").pvalue  # P(X <= k)
    greater = stats.binomtest(k, n, p, alternative="greater").pvalue  # P(X >= k)
    assert bounds.binom_cdf(k, n, p) == pytest.approx(less, rel=1e-9, abs=1e-300)
    assert bounds.binom_sf(k, n, p) == pytest.approx(greater, rel=1e-9, abs=1e-300)


@pytest.mark.parametrize("eps", [1e-3, 1e-2, 0.05])
def test_one_look_verdicts_are_exact_binomial_tests_at_0_999(eps):
    n = 20000
    rule = bounds.make_rule("cp", eps, 0.999, n, n)  # one look: all of beta
    assert rule.alphas == (pytest.approx(1e-3),)
    for k in range(0, int(3 * eps * n)):
        less = stats.binomtest(k, n, eps, alternative="less").pvalue
        greater = stats.binomtest(k, n, eps, alternative="greater").pvalue
        want = "pass" if less <= 1e-3 else "fail" if greater <= 1e-3 else None
        assert rule.verdict(0, k) == want, k


def test_zero_failure_needs():
    assert bounds.zero_failure_need(1e-3, 1e-3) == 6905  # the numbers
    assert bounds.zero_failure_need(1e-4, 1e-3) == 69075
    rule = bounds.make_rule("cp", 1e-4, 0.999, 69075, 69075)
    assert rule.need == 69075 and rule.looks == (69075,)
    # several looks: beta / 2 at the last
    assert bounds.budget_need(bounds.make_rule("cp", 1e-4, 0.999, 1, 8192), 8192) == 76006
    rule = bounds.make_rule("cp", 1e-4, 0.999, 76006, 8192)
    assert rule.need == 76006 and len(rule.looks) == 10
    assert math.fsum(rule.alphas) == pytest.approx(1e-3, rel=1e-12)
    assert bounds.make_rule("cp", 1e-4, 0.999, 76005, 8192).need is None
    sprt = bounds.make_rule("sprt", 1e-4, 0.999, 200000, 8192, 4.0)
    need = bounds.budget_need(sprt, 8192)
    assert need == math.ceil(math.log(1e3) / (math.log1p(-2.5e-5) - math.log1p(-1e-4)))
    assert sprt.need == -(-need // 8192) * 8192  # the first look after it


# -- coverage -----------------------------------------------------------------------------------


def _wrong_share(method, eps, conf, p, delta=4.0, reps=2000, budget=3000, batch=100, seed=0):
    """The share of wrong verdicts over ``reps`` Bernoulli(p) streams of 0/1 outcomes: a pass
    where p > eps; a fail where p <= eps (cp) or p <= eps / delta (sprt's guarantee)."""
    rule = bounds.make_rule(method, eps, conf, budget, batch, delta)
    rng = np.random.default_rng(seed)
    out = bounds.run_streams(rule, lambda m: (rng.random((reps, m)) < p).sum(axis=1))
    floor = eps if method == "cp" else eps / delta
    wrong = sum((o.verdict == "pass" and p > eps) or (o.verdict == "fail" and p <= floor) for o in out)
    return wrong, reps, out


@pytest.mark.parametrize("conf", [0.9, 0.99])
@pytest.mark.parametrize("method, p", [
    ("cp", 0.05),  # at epsilon: a fail is wrong
    ("cp", 0.0505),  # just above: a pass is wrong
    ("sprt", 0.0505),  # above epsilon: a pass is wrong
    ("sprt", 0.0125),  # at epsilon / delta: a fail is wrong
])
def test_wrong_verdicts_stay_within_one_minus_c(method, p, conf):
    wrong, reps, _ = _wrong_share(method, 0.05, conf, p)
    lo, hi = wilson_interval(wrong, reps)
    # the share and its own 95 % Monte-Carlo (Wilson) interval lie within 1 - C: the guarantee
    # holds at the boundary, where a wrong verdict is most likely (the shares: docs/certify.md)
    assert wrong / reps <= 1 - conf and hi <= 1 - conf, f"{wrong}/{reps} wrong, 95 % [{lo:.4f}, {hi:.4f}]"


@pytest.mark.parametrize("method", ["cp", "sprt"])
def test_clear_cases_are_decided_correctly(method):
    for p, want in ((0.005, "pass"), (0.15, "fail")):
        wrong, reps, out = _wrong_share(method, 0.05, 0.99, p, reps=500)
        assert wrong == 0 and sum(o.verdict == want for o in out) >= 0.99 * reps


# -- the closed-form plan -----------------------------------------------------------------------


def _plan(theta0, **kw):
    return tj.plan_sweep("lqr", tj.Space(scenario=tj.Scenario(theta0=theta0), hardware=HW), sim=SIM, **kw)


@pytest.fixture(scope="module")
def theta_star():
    """The fall threshold theta* [rad] (helpers.tilt_threshold)."""
    return tilt_threshold(_plan)


def _normal_with(theta_star, p, s=0.05):
    """theta0 ~ Normal(mu, s) with P(theta0 > theta*) = p."""
    return Normal(theta_star - s * float(stats.norm.isf(p)), s)


@pytest.mark.parametrize("truth, eps, budget, want", [
    (1e-3, 0.01, 3000, "pass"),
    (0.10, 0.02, 3000, "fail"),
    (0.02, 0.02, 2048, "inconclusive"),
])
def test_certificates_against_the_closed_form(theta_star, truth, eps, budget, want):
    c = tj.certify(_plan(_normal_with(theta_star, truth)), eps, 0.999, budget, batch=1024)
    assert c.verdict == want, c.statement
    assert c.lower <= truth <= c.upper
    assert c.statement.startswith(want)
    assert (c.upper <= eps) == (want == "pass") and (c.lower > eps) == (want == "fail")
    assert len(c.violating) == c.violations and bool(np.all(c.violating["robustness"] < 0))
    assert c.seed == 0 + CERTIFY_TAG * 2**32 and set(c.violating["seed"]) <= {c.seed}
    assert list(c.looks["simulations"]) == list(bounds.look_points(budget, 1024))[:len(c.looks)]


def test_sprt_on_the_closed_form(theta_star):
    c = tj.certify(_plan(_normal_with(theta_star, 0.2)), 0.02, 0.999, 3000, method="sprt", batch=1024)
    assert c.verdict == "fail" and c.simulations == 1024 and c.lower <= 0.2 <= c.upper


def test_the_certificates_stream_is_its_own():
    plan = _plan(Normal(0.2, 0.1), seed=7)
    cplan = certificate_plan(plan, 100)
    assert cplan.seed == certificate_seed(7) == 7 + CERTIFY_TAG * 2**32
    assert cplan.samples == 100 and cplan.requirements == ("no-fall",)
    # JAX's key of the seed: its high word the tag, where every seed below 2**32 has 0
    assert np.asarray(jax.random.PRNGKey(cplan.seed)).tolist() == [CERTIFY_TAG, 7]
    assert np.asarray(jax.random.PRNGKey(2**32 - 1)).tolist()[0] == 0
    a = tj.sweep(_plan(Normal(0.2, 0.1), seed=7, samples=100))["theta0_rad"].to_numpy()
    b = tj.sweep(cplan)["theta0_rad"].to_numpy()
    assert not np.any(np.isin(a, b))  # none of the plan's own draws


def test_dry_run_needs_and_times():
    plan = _plan(Normal(0.2, 0.1))
    d = dry_run(plan, 1e-3, 0.999, 6905, batch=8192, calibrate=False)
    assert (d.need, d.one_look, d.batches) == (6905, 6905, 1)
    d = dry_run(plan, 1e-3, 0.999, 10000, batch=2048, calibrate=False)
    assert (d.need, d.one_look, d.batches) == (10000, 6905, 5)  # the last look (beta / 2); before it beta / 8 each
    # a larger budget: an earlier look passes, at beta / 18 (5 batches of 2048 >= 9,794)
    assert bounds.zero_failure_need(1e-3, 1e-3 / 18) == 9794
    d = dry_run(plan, 1e-3, 0.999, 20000, batch=2048, calibrate=False)
    assert (d.need, d.batches) == (10240, 5)


# -- the command line ---------------------------------------------------------------------------

ARGS = ["certify", "--controller", "lqr", "--torque-limit", "1", "--T", "1"]


def test_cli_json_out_and_a_replayable_violation(theta_star, tmp_path, capsys):
    ax = _normal_with(theta_star, 0.1)
    out = tmp_path / "cert"
    assert main([*ARGS, "--theta0", f"normal:{ax.mean!r}:{ax.std!r}", "--epsilon", "0.02",
                 "--confidence", "0.999", "--budget", "2048", "--batch", "1024", "--json",
                 "--out", str(out)]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert {"verdict", "epsilon", "confidence", "simulations", "violations", "upper", "lower",
            "method"} <= set(rec)
    assert rec["verdict"] == "fail" and rec["method"] == "cp" and rec["violations"] > 0
    assert {p.name for p in out.iterdir()} >= {"certificate.json", "certificate.png", "violations.csv",
                                               "violations.csv.meta.json"}
    saved = json.loads((out / "certificate.json").read_text())
    assert saved["verdict"] == "fail" and len(saved["looks"]) == 1
    rows = pd.read_csv(out / "violations.csv")
    assert len(rows) == rec["violations"]
    sample = int(rows["sample"].iloc[0])
    assert main(["replay", str(out / "violations.csv"), "--sample", str(sample),
                 "--out", str(tmp_path / "replay")]) == 0
    assert "reproduced" in capsys.readouterr().out


def test_cli_dry_run(capsys):
    # epsilon 0.01: a zero-failure need of 688 (not 1e-3's 6,905), its one batch timed twice in
    # the certificate tests' batch of 1024 (their compiled program), not 2 x 6,905 rows of 8,192
    assert main([*ARGS, "--theta0", "normal:0.2:0.1", "--epsilon", "1e-2", "--budget", "688",
                 "--batch", "1024", "--dry-run", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["need"] == 688 and d["batches"] == 1 and d["batch_s"] > 0 and d["wall_s"] > 0


@pytest.mark.parametrize("extra, words", [
    (["--theta0", "normal:0.2:0.1", "--epsilon", "0"], "epsilon must lie in (0, 1)"),
    (["--theta0", "normal:0.2:0.1", "--epsilon", "1"], "epsilon must lie in (0, 1)"),
    (["--theta0", "normal:0.2:0.1", "--epsilon", "-0.1"], "epsilon must lie in (0, 1)"),
    (["--theta0", "normal:0.2:0.1", "--epsilon", "0.01", "--confidence", "1"], "confidence must lie in (0, 1)"),
    (["--theta0", "normal:0.2:0.1", "--epsilon", "0.01", "--confidence", "1.5"], "confidence must lie in (0, 1)"),
    (["--theta0", "normal:0.2:0.1", "--epsilon", "1e-3", "--budget", "5000"],
     "the budget 5000 is below the 6905 simulations a zero-failure pass needs"),
    (["--theta0", "normal:0.2:0.1", "--epsilon", "1e-4", "--budget", "70000"],
     "the budget 70000 is below the 76006 simulations a zero-failure pass needs"),
    (["--theta0", "0:0.2:3", "--epsilon", "0.01"], "is a grid or a set of values"),
    (["--theta0", "0.1", "--epsilon", "0.01"], "no random axis"),
    (["--theta0", "normal:0.2:0.1", "--epsilon", "0.01", "--method", "wald"], "method must be one of cp, sprt"),
    (["--theta0", "normal:0.2:0.1", "--epsilon", "0.01", "--method", "sprt", "--indifference", "1"],
     "indifference ratio delta must be a number > 1"),
])
def test_cli_bad_input_is_one_line_exit_2(extra, words, capsys):
    assert main([*ARGS, *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("twsbr: error: ") and err.count("\n") == 1 and words in err, err
