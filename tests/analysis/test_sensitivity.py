"""Sobol' sensitivity (twsbr_jax.analysis.sensitivity): the sample -> estimate pipeline against
closed forms (a linear model over uniform, log-uniform and normal axes; Ishigami), the
simulator's indices against SALib's estimator applied to the independent NumPy simulator's
outputs at the same points, a physically dominant axis, the fall indicator, DGSM's bound, and
the command line's JSON and bad input.

Covers: twsbr_jax.analysis.inputs, twsbr_jax.analysis.sensitivity, twsbr_jax.cli.sensitivity,
    twsbr_jax.model.hardware, twsbr_jax.model.params, twsbr_jax.sim.rollout, twsbr_jax.study.axes,
    twsbr_jax.study.plan, twsbr_jax.study.planning
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest
from hardware_reference import simulate_rows
from helpers import twsbr_here

import twsbr_jax as tj
from twsbr_jax.analysis.sensitivity import (
    Input,
    Sobol,
    hsic_indices,
    saltelli_sample,
    sensitivity,
    sensitivity_inputs,
    sobol_pipeline,
)
from twsbr_jax.cli import main
from twsbr_jax.model.params import PlantParams
from twsbr_jax.study.axes import Grid, LogUniform, Normal, Uniform

SALib = pytest.importorskip("SALib")

T = 1.0
SIM = tj.SimOptions(T=T)
#: the body mass over a tenfold range, the wheel radius over +-0.1 %
SPACE = tj.Space(plant=PlantParams(Mp=Uniform(5.0, 50.0), R=Uniform(0.0999, 0.1001)))


def _within(got: dict, want: dict, conf: dict, slack: float):
    """Each estimate within twice its bootstrap 95 % half-width of the closed form, plus
    ``slack`` (the bootstrap half-width is itself an estimate from N points)."""
    for k, w in want.items():
        assert abs(got[k] - w) <= 2 * conf[k] + slack, (k, got[k], w, conf[k])


def test_pipeline_meets_a_linear_model_over_every_axis_type():
    """f = 1 x_a + 2 x_b + 3 log x_c, independent: S1_i = ST_i = a_i^2 Var_i / sum; Var of
    Uniform(0, 2) is 1/3, of Normal(1, 0.5) 0.25, of log of LogUniform(1, e^2) 4/12."""
    inputs = [Input("a", Uniform(0.0, 2.0)), Input("b", Normal(1.0, 0.5)), Input("c", LogUniform(1.0, math.e ** 2))]
    parts = {"a": 1.0 / 3.0, "b": 4.0 * 0.25, "c": 9.0 * 4.0 / 12.0}
    total = sum(parts.values())
    want = {k: v / total for k, v in parts.items()}
    r = sobol_pipeline(inputs, lambda v: v["a"] + 2 * v["b"] + 3 * np.log(v["c"]), Sobol(samples=2048))
    _within(r.S1, want, r.S1_conf, 0.01)
    _within(r.ST, want, r.ST_conf, 0.01)
    assert r.evaluations == 2048 * 5 and r.variance == pytest.approx(total, rel=0.05)  # a 5 % sampling error
    # the points' values are each axis's inverse CDF of their unit samples, computed here from scipy
    from scipy import stats

    p = r.points
    assert np.allclose(p["a"], 2 * p["q_a"], rtol=0, atol=1e-15)
    assert np.allclose(p["b"], stats.norm.ppf(p["q_b"], 1.0, 0.5), rtol=1e-12)
    assert np.allclose(np.log(p["c"]), 2 * p["q_c"], rtol=1e-12)


def test_pipeline_meets_the_ishigami_closed_form():
    """Ishigami (a = 7, b = 0.1) on Uniform(-pi, pi)^3: Var = a^2/8 + b pi^4/5 + b^2 pi^8/18 + 1/2,
    V1 = (1 + b pi^4/5)^2 / 2, V2 = a^2/8, V13 = b^2 pi^8 (1/18 - 1/50)."""
    a, b = 7.0, 0.1
    V = a ** 2 / 8 + b * math.pi ** 4 / 5 + b ** 2 * math.pi ** 8 / 18 + 0.5
    V1, V2, V13 = 0.5 * (1 + b * math.pi ** 4 / 5) ** 2, a ** 2 / 8, b ** 2 * math.pi ** 8 * (1 / 18 - 1 / 50)
    inputs = [Input(f"x{i}", Uniform(-math.pi, math.pi)) for i in (1, 2, 3)]
    r = sobol_pipeline(inputs, lambda v: (np.sin(v["x1"]) + a * np.sin(v["x2"]) ** 2
                                          + b * v["x3"] ** 4 * np.sin(v["x1"])), Sobol(samples=4096))
    _within(r.S1, {"x1": V1 / V, "x2": V2 / V, "x3": 0.0}, r.S1_conf, 0.01)
    _within(r.ST, {"x1": (V1 + V13) / V, "x2": V2 / V, "x3": V13 / V}, r.ST_conf, 0.01)


def test_an_input_maps_by_its_axis_quantile_function_clipped_for_a_normal():
    x = Input("x", Normal(0.0, 1.0)).values(np.array([0.0, 0.5, 1.0]))
    assert np.all(np.isfinite(x)) and x[1] == 0.0 and 6 < x[2] < 7
    # 1 - 1e-10 is held to 1e-16 absolute: 1e-6 relative of the tail's 1e-10, a few 1e-9 of x
    assert x[0] == pytest.approx(-x[2], rel=1e-7)

    class Tri:  # an axis type the module does not know, with its own inverse CDF
        def ppf(self, q):
            return np.sqrt(q)

    assert np.allclose(Input("x", Tri()).values(np.array([0.25, 1.0])), [0.5, 1.0])


def test_hsic_equals_the_double_sum_formula_and_finds_a_dependence():
    """The biased HSIC as Gretton et al. (2005) write it, sums over the points (a loop here), and
    a dependence that no correlation sees: y = x1^2 on a symmetric x1, x2 independent of it."""
    rng = np.random.default_rng(3)
    x1, x2 = rng.uniform(-1, 1, 200), rng.uniform(-1, 1, 200)
    y = x1 ** 2
    r = hsic_indices({"x1": x1, "x2": x2}, y, permutations=99, seed=0)

    def gram(v):
        s = np.std(v)
        return np.array([[math.exp(-0.5 * ((a - b) / s) ** 2) for b in v] for a in v])

    n = 40
    K, L = gram(x1[:n]), gram(y[:n])
    want = (np.sum(K * L) / n ** 2 + K.sum() * L.sum() / n ** 4
            - 2 * sum(K[i, j] * L[i, k] for i in range(n) for j in range(n) for k in range(n)) / n ** 3)
    got = hsic_indices({"x1": x1[:n]}, y[:n], permutations=1)["HSIC"]["x1"]
    assert got == pytest.approx(want, rel=1e-10)  # the same sums in another order
    assert abs(np.corrcoef(x1, y)[0, 1]) < 0.2  # no linear trace of it
    assert r["p_value"]["x1"] == 0.01 and r["R2HSIC"]["x1"] > 0.3  # no permutation reaches it
    # an independent input: R2HSIC of the order 1/n (the biased estimator's floor)
    assert r["R2HSIC"]["x2"] < 0.05 and r["p_value"]["x2"] > 0.01


@pytest.fixture(scope="module")
def simulated():
    """The engine's indices of the RMS tracking error over SPACE, N = 8 (32 simulations)."""
    plan = tj.plan_sweep("lqr", SPACE, sim=SIM)
    return sensitivity(plan, "rms_tracking_error_m", Sobol(samples=8, batch=32, resamples=200))


def test_indices_equal_salib_on_the_independent_simulator(simulated):
    """The same Saltelli points (SALib's sampler called here, mapped by hand) run in the
    independent NumPy simulator; SALib's estimator on its outputs gives the engine's indices."""
    from SALib.analyze import sobol as analyze
    from SALib.sample import sobol as sample

    r = simulated
    problem = {"num_vars": 2, "names": ["Mp_kg", "R_m"], "bounds": [[0.0, 1.0]] * 2}
    Q = sample.sample(problem, 8, calc_second_order=False, scramble=True, seed=0)
    pts = pd.DataFrame({"Mp_kg": 5.0 + 45.0 * Q[:, 0], "R_m": 0.0999 + 0.0002 * Q[:, 1]})
    assert np.allclose(r.points[["Mp_kg", "R_m"]].to_numpy(), pts.to_numpy(), rtol=1e-14)
    ref = simulate_rows(pts, "lqr", T=T, hardware=False)
    assert not ref["fell"].any()
    y = r.points["output"].to_numpy()
    assert y == pytest.approx(ref["rms_tracking_error_m"], rel=1e-9)  # round-off of two RK4 codes
    s = analyze.analyze(problem, ref["rms_tracking_error_m"], calc_second_order=False, num_resamples=200,
                        conf_level=0.95, seed=1)
    for k in ("S1", "ST", "S1_conf", "ST_conf"):
        # outputs equal to 1e-9 relative: the indices (ratios of their moments) to 1e-6
        assert [r._asdict()[k][c] for c in problem["names"]] == pytest.approx(list(s[k]), rel=1e-6, abs=1e-9)


def test_a_dominant_axis_has_the_larger_total_index(simulated):
    """A tenfold mass range against +-0.1 % of the wheel radius: the mass's total index is above
    the radius's with the intervals apart."""
    r = simulated
    assert r.ST["Mp_kg"] - r.ST_conf["Mp_kg"] > r.ST["R_m"] + r.ST_conf["R_m"]
    assert r.simulations == r.evaluations == 32 and r.fell_share == 0.0


def test_fall_indicator_and_a_metric_of_a_fallen_run():
    """A torque limit from 0.3 N m, an initial tilt up to 0.6 rad and a heavy body: some
    samples fall within 1 s. The fall indicator's mean over the points is the fall share, each
    point's output its sample's fall; a metric is refused."""
    space = tj.Space(plant=PlantParams(Mp=Uniform(5.0, 50.0)), scenario=tj.Scenario(theta0=Uniform(0.0, 0.6)),
                     hardware=tj.Hardware(torque_limit=Uniform(0.3, 5.0)))
    plan = tj.plan_sweep("lqr", space, sim=SIM)
    options = Sobol(samples=8, batch=40, resamples=100)
    r = sensitivity(plan, "fell", dataclasses.replace(options, hsic=True, permutations=20), also=("alive_s",))
    assert r.hsic["points"] == 16 and all(0 <= v <= 1 for v in r.hsic["R2HSIC"].values())
    assert 0 < r.fell_share < 1 and r.mean == pytest.approx(r.fell_share, rel=1e-12)
    assert set(np.unique(r.points["output"])) == {0.0, 1.0}
    assert set(r.S1) == set(r.ST) == {"Mp_kg", "theta0_rad", "torque_limit_Nm"}
    # an output estimated beside it from the same simulations is that output's own analysis
    alone = sensitivity(plan, "alive_s", options)
    assert np.array_equal(alone.points["output"], r.points["alive_s"])
    assert {k: r.also["alive_s"][k] for k in ("S1", "ST", "S1_conf", "ST_conf")} == \
        {k: alone._asdict()[k] for k in ("S1", "ST", "S1_conf", "ST_conf")}
    with pytest.raises(ValueError, match="fell: their rms_tracking_error_m covers a truncated run"):
        sensitivity(plan, "rms_tracking_error_m", Sobol(samples=8, batch=40, resamples=100))


def test_dgsm_bounds_the_total_index():
    """The Poincare bound C_i nu_i / Var f >= ST_i (in expectation: an estimate with its
    interval), and the radius's derivative measure is far below the mass's bound."""
    plan = tj.plan_sweep("lqr", SPACE, sim=SIM, requirements=["max_abs_theta_deg<=5"])
    r = sensitivity(plan, "robustness", Sobol(samples=8, batch=32, resamples=100, dgsm=True))
    d = r.dgsm
    assert d["points"] == 8 and d["excluded"] == 0 and set(d["nu"]) == {"Mp_kg", "R_m"}
    assert d["bound"]["Mp_kg"] >= r.ST["Mp_kg"] - r.ST_conf["Mp_kg"]
    assert d["bound"]["R_m"] < 0.01 < d["bound"]["Mp_kg"]


def test_noise_is_averaged_over_common_realisations_or_grouped():
    """With sensor noise, R realisations are the sample indices 0..R-1 at every point; grouped,
    the noise key is one more input."""
    space = tj.Space(plant=PlantParams(Mp=Uniform(5.0, 50.0)), hardware=tj.Hardware(noise=tj.Channels(theta=1e-3)))
    plan = tj.plan_sweep("lqr", space, sim=tj.SimOptions(T=0.5))
    r = sensitivity(plan, "max_abs_theta_deg", Sobol(samples=8, batch=48, resamples=100, noise="grouped"))
    assert r.inputs == ("Mp_kg", "noise_key") and r.noise == "grouped" and r.simulations == 32
    r2 = sensitivity(plan, "max_abs_theta_deg", Sobol(samples=8, batch=48, resamples=100, realisations=2))
    assert r2.inputs == ("Mp_kg",) and r2.simulations == 48 and r2.realisations == 2


@pytest.mark.parametrize("space, options, message", [
    (tj.Space(plant=PlantParams(Mp=3.0)), {}, "no random axis"),
    (tj.Space(plant=PlantParams(Mp=Grid(3.0, 40.0, 4), R=Uniform(0.09, 0.11))), {}, "is a grid"),
    (SPACE, {"samples": 4}, "power of two >= 8"),
    (SPACE, {"samples": 12}, "power of two >= 8"),
    (SPACE, {"realisations": 2}, "need sensor noise"),
    (SPACE, {"dgsm": True}, "output must be robustness"),
    (tj.Space(plant=PlantParams(Mp=Normal(5.0, 2.0))), {}, "not > 0"),
])
def test_bad_input_is_a_value_error_before_any_simulation(space, options, message):
    with pytest.raises(ValueError, match=message):
        sensitivity(tj.plan_sweep("lqr", space, sim=SIM), "rms_tracking_error_m", Sobol(**options))


def test_sensitivity_inputs_and_the_unit_sample():
    inputs, fixed = sensitivity_inputs(tj.plan_sweep("smc", SPACE, sim=SIM))
    assert [i.column for i in inputs] == ["Mp_kg", "R_m"] and fixed["disturbance_Nm"] == 0.0
    Q = saltelli_sample(2, 8)
    assert Q.shape == (32, 2) and np.all((Q > 0) & (Q < 1))
    # each base sample's block: A, AB_1 (A with column 1 of B), AB_2, B
    A, AB1, AB2, B = Q[0::4], Q[1::4], Q[2::4], Q[3::4]
    assert np.array_equal(AB1[:, 0], B[:, 0]) and np.array_equal(AB1[:, 1], A[:, 1])
    assert np.array_equal(AB2[:, 1], B[:, 1]) and np.array_equal(AB2[:, 0], A[:, 0])


def test_command_line_json(tmp_path):
    # in this process: the study of the ``simulated`` fixture, whose compiled program it reuses
    out = tmp_path / "s"
    r = twsbr_here(["sensitivity", "--controller", "lqr", "--mp", "uniform:5:50", "--param", "R=uniform:0.0999:0.1001",
                   "--T", str(T), "--samples", "8", "--chunk", "32", "--resamples", "100", "--json", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout.strip().splitlines()[-1])
    for k in ("S1", "ST", "S1_conf", "ST_conf"):
        assert set(rec[k]) == {"Mp_kg", "R_m"}
    assert rec["output"] == "rms_tracking_error_m" and rec["simulations"] == 32
    for f in ("sensitivity.json", "sensitivity.csv", "points.csv", "sensitivity.png"):
        assert (out / f).exists(), f
    assert json.loads((out / "sensitivity.json").read_text())["ST"] == rec["ST"]


@pytest.mark.parametrize("args, message", [
    (["--mp", "3"], "no random axis"),
    (["--mp", "uniform:3:40", "--metric", "nosuch"], "unknown output 'nosuch'"),
    (["--mp", "uniform:3:40", "--samples", "4"], "power of two >= 8"),
    (["--mp", "3:40:4", "--param", "R=uniform:0.09:0.11"], "is a grid"),
    (["--mp", "uniform:3:40", "--dgsm"], "--dgsm follows the gradient"),
    (["--mp", "uniform:3:40", "--metric", "fell", "--require", "no-fall"], "drop one of them"),
])
def test_command_line_bad_input_is_one_line(args, message, capsys):
    """In this process (the command line's main, as a subprocess runs it; the JSON test above
    runs one): exit status 2 and one line, before anything is compiled."""
    capsys.readouterr()
    assert main(["sensitivity", "--controller", "lqr", "--T", "1", *args]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twsbr: error: ") and message in lines[0], lines


def test_truncated_normal_and_log_normal_axes_map_by_their_inverse_cdfs():
    """The shaped axes of the fall-probability analysis, against scipy's quantile functions
    (1e-12: float64 normal CDFs and their inverse, a few ulp each)."""
    import scipy.stats as st

    q = np.array([0.001, 0.2, 0.5, 0.8, 0.999])
    tn = tj.TruncNormal(3.0, 2.0, 0.5, 10.0)
    want = st.truncnorm((0.5 - 3.0) / 2.0, (10.0 - 3.0) / 2.0, loc=3.0, scale=2.0).ppf(q)
    np.testing.assert_allclose(tn.ppf(q), want, rtol=1e-12)
    np.testing.assert_allclose(tj.LogNormal(5.0, 0.5).ppf(q), st.lognorm(s=0.5, scale=5.0).ppf(q),
                               rtol=1e-12)
