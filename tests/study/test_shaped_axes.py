"""Truncated-normal and log-normal axes (issue 25, item 3): construction checks, the text grammar
and JSON round trips, the draws against scipy's distributions, per-index determinism, and a
sweep that draws them.

Covers: twsbr_jax.cli.sweep, twsbr_jax.model.params, twsbr_jax.study.axes, twsbr_jax.study.box,
    twsbr_jax.study.plan, twsbr_jax.study.planning, twsbr_jax.study.sweep,
    twsbr_jax.study.uncertainty
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import twsbr_jax as tj
from twsbr_jax.cli import main
from twsbr_jax.study import axes
from twsbr_jax.study.axes import LogNormal, TruncNormal

stats = pytest.importorskip("scipy.stats")  # scipy is in the test extra
INF = math.inf


@pytest.mark.parametrize("make, needle", [
    (lambda: TruncNormal(0.0, 0.0, 0.0, 1.0), "needs std > 0"),
    (lambda: TruncNormal(0.0, 1.0, 1.0, 1.0), "needs lo < hi"),
    (lambda: TruncNormal(0.0, 1.0, -INF, INF), "at least one of them finite"),
    (lambda: TruncNormal(0.0, 1.0, 40.0, INF), "more than 30 standard deviations"),
    (lambda: TruncNormal(0.0, 1.0, math.nan, 1.0), "must not be NaN"),
    (lambda: LogNormal(0.0, 0.1), "needs median > 0"),
    (lambda: LogNormal(1.0, -0.1), "sigma >= 0"),
])
def test_shaped_axes_are_checked_when_built(make, needle):
    with pytest.raises(ValueError, match=needle):
        make()


@pytest.mark.parametrize("text, axis", [
    ("truncnormal:2:0.5:0:inf", TruncNormal(2.0, 0.5, 0.0, INF)),
    ("truncnormal:0:1:-inf:-4", TruncNormal(0.0, 1.0, -INF, -4.0)),
    ("truncnormal:1:2:-1:0.5", TruncNormal(1.0, 2.0, -1.0, 0.5)),
    ("lognormal:2:0.3", LogNormal(2.0, 0.3)),
])
def test_shaped_axes_read_from_text_and_json_and_back(text, axis):
    assert axes.parse_axis("x", text) == axis
    assert axes.parse_axis("x", axis.text()) == axis
    # strict JSON (no Infinity): the infinite bounds are the strings "inf", "-inf"
    assert axes.axis_from_json(json.loads(json.dumps(axis.to_json(), allow_nan=False))) == axis


@pytest.mark.parametrize("text, needle", [
    ("truncnormal:2:0.5:0", "expected truncnormal:MEAN:STD:LO:HI"),
    ("truncnormal:2:0:0:1", "standard deviation .* must be > 0"),
    ("truncnormal:2:1:-inf:inf", "at least one of them finite"),
    ("truncnormal:2:1:x:1", "'x' .* is not a number"),
    ("lognormal:0:1", "median .* must be > 0"),
    ("lognormal:1:-1", "sigma .* must be >= 0"),
    ("lognormal:1", "expected lognormal:MEDIAN:SIGMA"),
])
def test_bad_shaped_axis_texts_are_one_line_errors(text, needle):
    with pytest.raises(ValueError, match=needle):
        axes.parse_axis("x", text)


def test_positive_axes_accept_a_truncation_at_zero_and_a_lognormal():
    assert axes.parse_axis("mp", "truncnormal:2:1:0:inf", positive=True) == TruncNormal(2.0, 1.0, 0.0, INF)
    assert axes.parse_axis("mp", "lognormal:2:0.5", positive=True) == LogNormal(2.0, 0.5)
    with pytest.raises(ValueError, match="values must be > 0"):
        axes.parse_axis("mp", "truncnormal:2:1:-1:inf", positive=True)


@pytest.mark.parametrize("axis", [
    TruncNormal(2.0, 0.5, 0.0, INF), TruncNormal(0.0, 1.0, 3.0, INF),  # the upper tail (mirrored)
    TruncNormal(0.0, 1.0, -INF, -4.0), TruncNormal(1.0, 2.0, -1.0, 0.5),
    TruncNormal(5.0, 1.0, -INF, 2.0),
])
def test_truncnormal_draws_follow_scipy_truncnorm(axis):
    ref = stats.truncnorm((axis.lo - axis.mean) / axis.std, (axis.hi - axis.mean) / axis.std,
                          loc=axis.mean, scale=axis.std)
    x = axes.draw(axis, 3, "Mp_kg", np.arange(4096))
    assert np.all((x >= axis.lo) & (x <= axis.hi))
    # the draws are a deterministic function of uniforms: KS at 4096 draws, a p-value below 1e-3
    # would be a wrong distribution (the same seed each run, so this is not flaky)
    assert stats.kstest(x, ref.cdf).pvalue > 1e-3
    # the inverse CDF itself, against scipy's, to float64 rounding amplified by the tail
    for q in (0.00135, 0.3, 0.5, 0.99865):
        assert axis.quantile(q) == pytest.approx(ref.ppf(q), rel=1e-9, abs=1e-12)


def test_lognormal_draws_follow_scipy_lognorm():
    axis = LogNormal(2.0, 0.3)
    x = axes.draw(axis, 3, "Mp_kg", np.arange(4096))
    assert np.all(x > 0)
    assert stats.kstest(x, stats.lognorm(s=0.3, scale=2.0).cdf).pvalue > 1e-3  # as above
    # it is median * exp(sigma * Z) with the normal axis's Z of the same seed, column and index
    z = axes.draw(tj.Normal(0.0, 1.0), 3, "Mp_kg", np.arange(4096))
    np.testing.assert_allclose(x, 2.0 * np.exp(0.3 * z), rtol=1e-14)  # exp's rounding


@pytest.mark.parametrize("axis", [TruncNormal(2.0, 0.5, 0.0, INF), LogNormal(2.0, 0.3)])
def test_shaped_draws_depend_on_seed_column_and_sample_index_only(axis):
    whole = axes.draw(axis, 7, "R_m", np.arange(3000))
    np.testing.assert_array_equal(whole[1500:2100], axes.draw(axis, 7, "R_m", np.arange(1500, 2100)))
    assert not np.array_equal(whole, axes.draw(axis, 7, "L_m", np.arange(3000)))
    assert not np.array_equal(whole, axes.draw(axis, 8, "R_m", np.arange(3000)))


def test_a_sweep_draws_a_truncated_mass_and_a_lognormal_radius(tmp_path):
    space = tj.Space(plant=tj.PlantParams(Mp=TruncNormal(2.0, 3.0, 0.5, INF), R=LogNormal(0.1, 0.05)))
    plan = tj.plan_sweep("lqr", space, samples=64, seed=1, sim=tj.SimOptions(T=0.2))
    assert tj.SweepPlan.from_json(plan.to_json()) == plan
    df = tj.sweep(plan)
    assert df["Mp_kg"].min() >= 0.5 and df["R_m"].min() > 0
    np.testing.assert_array_equal(df["Mp_kg"], axes.draw(TruncNormal(2.0, 3.0, 0.5, INF), 1, "Mp_kg",
                                                         np.arange(64)))
    # the command line's grammar gives the same rows (in this process: the program is compiled once)
    assert main(["sweep", "--controller", "lqr", "--mp", "truncnormal:2:3:0.5:inf", "--param",
                 "R=lognormal:0.1:0.05", "--samples", "64", "--seed", "1", "--T", "0.2",
                 "--out", str(tmp_path / "s.csv")]) == 0
    import pandas as pd

    cli = pd.read_csv(tmp_path / "s.csv")
    np.testing.assert_allclose(cli["Mp_kg"], df["Mp_kg"], rtol=1e-15)  # CSV's 17 digits


# -- what the analyses ask of an axis (twsbr_jax.analysis): its quantile function, its map from
# standard-normal space, its search box, each over its column's one declared domain

@pytest.mark.parametrize("axis, ref", [
    (tj.Uniform(-1.0, 3.0), lambda: stats.uniform(-1.0, 4.0)),
    (tj.LogUniform(0.1, 10.0), lambda: stats.loguniform(0.1, 10.0)),
    (tj.Normal(1.0, 2.0), lambda: stats.norm(1.0, 2.0)),
    (TruncNormal(3.0, 2.0, 0.5, 10.0), lambda: stats.truncnorm(-1.25, 3.5, loc=3.0, scale=2.0)),
    (LogNormal(5.0, 0.5), lambda: stats.lognorm(s=0.5, scale=5.0)),
])
def test_every_random_axis_has_its_quantile_function_and_normal_map(axis, ref):
    q = np.array([0.001, 0.2, 0.5, 0.8, 0.999])
    np.testing.assert_allclose(axis.ppf(q), ref().ppf(q), rtol=1e-10)
    z = stats.norm.ppf(q)
    np.testing.assert_allclose(axis.from_normal(z), ref().ppf(q), rtol=1e-8)


def test_a_deterministic_axis_has_no_quantile_function_and_its_box_is_its_points():
    from twsbr_jax.study.box import Domain

    with pytest.raises(ValueError, match="not a distribution"):
        tj.Values(1.0, 2.0).ppf(np.array([0.5]))
    (d,) = tj.Values(2.0, 1.0, 2.0).dims("x", Domain())
    assert (d.kind, d.values) == ("set", (1.0, 2.0))
    (g,) = axes.Grid(0.0, 2.0, 3).dims("delay_steps", Domain(0.0, False, True))
    assert (g.kind, g.values) == ("set", (0.0, 1.0, 2.0))  # an integer column: a set
    (g,) = axes.Grid(0.0, 2.0, 3).dims("x", Domain())
    assert (g.kind, g.lo, g.hi) == ("lin", 0.0, 2.0)


def test_the_mass_column_has_one_declared_domain_and_a_normal_box_is_clipped_to_it():
    from twsbr_jax.study import uncertainty

    domains = uncertainty.column_domains([])
    assert domains["Mp_kg"] == uncertainty.MASS.domain and domains["Mp_kg"].strict
    (d,) = tj.Normal(1.0, 1.0).dims("Mp_kg", domains["Mp_kg"])
    assert d.lo == pytest.approx(1e-9) and d.hi == 4.0
