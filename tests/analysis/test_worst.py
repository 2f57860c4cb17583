"""Worst cases and margins (twsbr_jax.analysis.worst): a violation hidden in a corner of the box is found
and confirmed by the independent NumPy simulator, none is claimed where none exists, a margin
over one axis equals the boundary the independent simulator gives by bisection, the margin in
mass meets the eigenvalue boundary, and the command line's outputs replay.

Covers: twsbr_jax.analysis.inputs, twsbr_jax.analysis.margin, twsbr_jax.analysis.search,
    twsbr_jax.analysis.worst, twsbr_jax.cli.replay, twsbr_jax.cli.worst, twsbr_jax.control.linear,
    twsbr_jax.control.lqr, twsbr_jax.model.hardware, twsbr_jax.model.params, twsbr_jax.sim.batching,
    twsbr_jax.sim.rollout, twsbr_jax.study.axes, twsbr_jax.study.plan, twsbr_jax.study.planning,
    twsbr_jax.study.sweep
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hardware_reference import simulate_rows
from helpers import twsbr_here

import twsbr_jax as tj
from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.analysis.margin import margin
from twsbr_jax.analysis.worst import Search, worst_case
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim import programs
from twsbr_jax.sim.batching import cast_tree
from twsbr_jax.study.axes import Grid, Uniform

T = 2.0
SIM = tj.SimOptions(T=T)
BOX = tj.Space(plant=PlantParams(Mp=Uniform(3.0, 40.0)), scenario=tj.Scenario(theta0=Uniform(-0.1, 0.1)))
# A requirement is part of the compiled program (its text, bound included): the margin tests and
# the budget test share this one, and with it their programs of the same batch size.
MARGIN_BOUND = 6.0  # [deg]
MARGIN_REQ = f"max_abs_theta_deg<={MARGIN_BOUND}"


@pytest.fixture(scope="module")
def corner():
    """The box's worst corner and a bound just below its tilt: the violating region is a sliver
    next to that corner (its share of the box measured by 256 uniform draws). The corners' peaks
    come from the independent simulator (the engine's to round-off, far inside the bound's 3
    decimals; no program compiled for them); the draws are a sweep with the bound's requirement,
    whose program the command line's one-row sweep of its worst point runs on too (a requirement
    does not move a metric's bits)."""
    import pandas as pd

    c = pd.DataFrame({"Mp_kg": [3.0, 3.0, 40.0, 40.0], "theta0_rad": [-0.1, 0.1, -0.1, 0.1]})
    worst = float(np.max(simulate_rows(c, "lqr", T=T, hardware=False)["max_abs_theta_deg"]))
    bound = round(0.99 * worst, 3)
    draws = tj.sweep(tj.plan_sweep("lqr", BOX, sim=SIM, samples=256, seed=7,
                                   requirements=[f"max_abs_theta_deg<={bound}"]))
    share = float(np.mean(draws["max_abs_theta_deg"] > bound))
    return bound, share


@pytest.mark.parametrize("method", ["cem", "gradient"])
def test_a_violation_in_a_corner_is_found_and_confirmed_independently(corner, method):
    bound, share = corner
    assert share < 0.02  # random sampling rarely reaches it
    req = f"max_abs_theta_deg<={bound}"
    r = worst_case(tj.plan_sweep("lqr", BOX, sim=SIM, requirements=[req]),
                   Search(method=method, budget=48, population=16))
    assert r.violated and r.robustness < 0
    assert r.simulations <= 48 and r.first_violation_at is not None
    if method == "gradient":
        assert r.backward > 0
    # the counterexample violates in the independent simulator too (same bound, same point)
    import pandas as pd

    ref = simulate_rows(pd.DataFrame({"Mp_kg": [r.point["Mp_kg"]], "theta0_rad": [r.point["theta0_rad"]]}),
                        "lqr", T=T, hardware=False)
    assert ref["max_abs_theta_deg"][0] > bound
    # and its robustness is the independent one's to round-off
    assert r.robustness == pytest.approx((bound - ref["max_abs_theta_deg"][0]) / bound, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("method", ["random", "cem", "gradient"])
def test_no_violation_is_claimed_where_none_exists(corner, method):
    """The bound of the violation tests above (their compiled programs: a requirement is part of
    the program) over BOX with half its tilt range, where no point reaches it: its worst corner
    peaks at 6.54 deg, 18 % below the bound (measured; BOX's own worst corner is 1 % above it)."""
    bound, _ = corner
    req = f"max_abs_theta_deg<={bound}"
    half = tj.Space(plant=PlantParams(Mp=Uniform(3.0, 40.0)), scenario=tj.Scenario(theta0=Uniform(-0.05, 0.05)))
    r = worst_case(tj.plan_sweep("lqr", half, sim=SIM, requirements=[req]),
                   Search(method=method, budget=32, population=16))
    assert not r.violated and r.robustness > 0
    assert "no violation found" in r.statement
    if method == "random":
        assert "below 0.0938 at 95 %" in r.statement  # 3 / 32


@pytest.mark.parametrize("method", ["random", "cem", "gradient"])
def test_a_budget_is_a_bound(method):
    """``simulations <= budget`` for every method and small budgets: a first generation larger
    than the budget, and the gradient's steps filling the budget exactly (3 + 4 + its re-run of
    the worst point = 8), once spent 1 more; the history holds every simulation but that re-run.
    (The horizon and requirement of the margin tests below, so that its forward programs of 4 and
    8 candidates are theirs: whether a candidate violates does not enter the count.)"""
    plan = tj.plan_sweep("lqr", BOX, sim=SIM, requirements=[MARGIN_REQ])
    for budget in (1, 2, 5, 8):
        r = worst_case(plan, Search(method=method, budget=budget, population=4))
        assert r.simulations == budget, (method, budget)
        assert len(r.history) == budget - (method == "gradient" and budget > 1)
    if method == "cem":  # a candidate over 2 realisations costs 2: 4 of 5
        q = worst_case(plan, Search(method="cem", budget=5, population=4, realisations=2, quantile=0.5))
        assert q.simulations == 4
        with pytest.raises(ValueError, match="does not pay for one candidate"):
            Search(method="cem", budget=1, realisations=2, quantile=0.5)


def _reference_boundaries(bound, lo=0.0, hi=0.2, rounds=4, k=15):
    """For each sign, the initial tilt at which the independent simulator's peak tilt reaches
    ``bound``: ``k`` points per sign and round in one batch, the bracket cut ``k + 1`` times per
    round (the peak grows with |theta0| past the start's own transient). 4 rounds: a bracket of
    0.2 / 16^4 = 3e-6 rad, 40 times below the rel 5e-3 compared (of a boundary above 0.02 rad)."""
    import pandas as pd

    lo, hi = np.array([lo, lo]), np.array([hi, hi])
    for _ in range(rounds):
        x = lo[:, None] + (hi - lo)[:, None] * np.arange(1, k + 1) / (k + 1)
        th0 = np.concatenate([x[0], -x[1]])
        peak = simulate_rows(pd.DataFrame({"Mp_kg": 3.0, "theta0_rad": th0}), "lqr", T=T,
                             hardware=False)["max_abs_theta_deg"].reshape(2, k)
        for s in range(2):
            above = np.nonzero(peak[s] > bound)[0]
            j = above[0] if len(above) else k
            lo[s], hi[s] = (x[s, j - 1] if j > 0 else lo[s]), (x[s, j] if j < k else hi[s])
    return 0.5 * (lo + hi)


def test_margin_over_one_axis_equals_the_independent_boundary():
    """The box theta0 in [-0.02, 0.02] rad, a peak tilt of at most 6 deg: k* is the smaller
    boundary |theta0| over 0.02, within 0.5 % of the independent simulator's bisection."""
    bound = MARGIN_BOUND
    plan = tj.plan_sweep("lqr", tj.Space(scenario=tj.Scenario(theta0=Uniform(-0.02, 0.02))), sim=SIM,
                         requirements=[MARGIN_REQ])
    m = margin(plan, Search(method="cem", budget=4, population=4),
               tol=1e-4)
    want = min(_reference_boundaries(bound)) / 0.02
    assert m.bounded and m.margin > 1
    assert m.margin == pytest.approx(want, rel=5e-3)
    assert m.per_axis == {"theta0_rad": m.margin}
    assert abs(abs(m.point["theta0_rad"]) - 0.02 * m.margin) < 0.02 * m.margin * 1e-3
    g = margin(plan, Search(), tol=1e-4)  # auto: the grid of the axis and bisection
    assert g.margin == pytest.approx(want, rel=5e-3) and g.simulations < 300


def test_a_one_axis_margin_spends_what_its_box_needs():
    """The issue's ``twsbr margin --controller lqr --gains paper --param Mp=uniform:2:4`` (T = 150
    s there; the same k* = 2.9434 at the light end from T = 2 s): a search at every scale (the
    gradient method, what ``auto`` ran before) spent 13,070 simulations, the grid of the axis and
    bisection 198, for the same k* within ``tol``; the answer is the boundary itself (a light
    body falls: no-fall's robustness is -1 there)."""
    plan = tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Uniform(2.0, 4.0))), sim=SIM)
    # the gradient search at every scale (``margin(plan, Search(method="gradient"))``, 13,070
    # simulations now) is not rerun: its k* (2.943359375, measured) is the value below, which the
    # grid and bisection must meet within the same rel 1e-3; rerunning it cost ~18 s of CPU
    after = margin(plan, Search())
    assert after.simulations < 250
    assert after.margin == pytest.approx(2.9434, rel=1e-3) and after.bounded
    assert after.per_axis == {"Mp_kg": after.margin}
    assert after.point["Mp_kg"] == pytest.approx(3.0 - after.margin, abs=3e-3 * after.margin)  # light end
    assert all(k <= after.margin or r < 0 for k, r in after.steps)  # beyond k*: violated


def test_margin_in_mass_meets_the_eigenvalue_boundary():
    """Table 2's LQR on the ideal loop: the continuous loop linearised at upright loses stability
    at m_e (bisection of its largest real eigenvalue); no-fall over T = 20 s first fails above it,
    where the divergence has had time to tip the body: exp(lambda T) must carry the start's
    transient (about 14 deg near m_e) to 90 deg, lambda T = ln(90 / 14) = 1.9 (measured: 74 kg
    falls at 19.8 s, 73 kg reaches 67 deg)."""
    import jax
    import jax.numpy as jnp

    from twsbr_jax.control.linear import linear_stability

    m0 = cast_tree(PlantParams(), jnp.float64)
    g = cast_tree(tj.LQR.default_gains(), jnp.float64)

    @jax.jit  # one compile instead of ~0.25 s of eager dispatches per call (41 calls); the same
    def eig(mp):  # eigenvalues to round-off, and only the sign of the largest real part is read
        return linear_stability(tj.LQR, g, cast_tree(PlantParams(Mp=mp), jnp.float64), m0, 1e-3, "paper").max_real

    def max_real(mp):
        return float(eig(jnp.float64(mp)))

    lo, hi = 60.0, 80.0
    assert max_real(lo) < 0 < max_real(hi)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if max_real(mid) < 0 else (lo, mid)
    m_e = 0.5 * (lo + hi)
    plan = tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Uniform(60.0, 70.0))), sim=tj.SimOptions(T=20.0))
    m = margin(plan, Search(method="cem", budget=4, population=4), tol=1e-2)
    m_star = 65.0 + 5.0 * m.margin
    assert m_e < m_star < 1.1 * m_e
    lam = max_real(m.point["Mp_kg"])
    assert 1.0 < lam * 20.0 < 4.0  # linearly unstable, diverging by e^1-e^4 over the horizon


def test_the_box_of_a_plan():
    from twsbr_jax.study.axes import LogUniform, Normal, Values

    plan = tj.plan_sweep("smc", tj.Space(plant=PlantParams(Mp=LogUniform(1.0, 10.0), R=Normal(0.1, 0.01)),
                                         hardware=tj.Hardware(delay_steps=Grid(0, 2, 3), torque_limit=5.0),
                                         scenario=tj.Scenario(disturbance=Values(0.0, 0.5))), sim=SIM)
    inputs = plan_inputs(plan)
    dims, fixed = inputs.box(), inputs.fixed
    kinds = {d.column: (d.kind, d.lo, d.hi, d.values) for d in dims}
    assert kinds["Mp_kg"] == ("log", 1.0, 10.0, ())
    assert kinds["R_m"][0] == "lin"
    assert kinds["R_m"][1:3] == pytest.approx((0.07, 0.13))
    assert kinds["delay_steps"] == ("set", 0.0, 0.0, (0.0, 1.0, 2.0))
    assert kinds["disturbance_Nm"] == ("set", 0.0, 0.0, (0.0, 0.5))
    assert fixed["torque_limit_Nm"] == 5.0
    # scaled by k: the log axis in log space about its centre, the set about its middle, clipped
    d = {x.column: x for x in dims}
    s = d["Mp_kg"].scaled(2.0)
    assert (s.lo, s.hi) == pytest.approx((math.sqrt(10) / 10, math.sqrt(10) * 10))
    assert d["delay_steps"].scaled(3.0).values == (0.0, 1.0, 4.0)
    assert d["R_m"].scaled(10.0).lo > 0


def test_command_line_worst_case_writes_a_replayable_worst_point(tmp_path, corner):
    bound, _ = corner
    out = tmp_path / "wc"
    r = twsbr_here(["worst-case", "--controller", "lqr", "--mp", "uniform:3:40", "--theta0", "uniform:-0.1:0.1",
                   "--T", str(T), "--require", f"max_abs_theta_deg<={bound}", "--method", "cem",
                   "--budget", "32", "--population", "16", "--json", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    rec = json.loads(r.stdout.strip().splitlines()[-1])
    assert rec["violated"] is True and rec["robustness"] < 0
    assert set(rec["point"]) == {"Mp_kg", "theta0_rad"} and rec["simulations"] == 32
    assert rec["robustness"] == pytest.approx(rec["robustness_search"], rel=1e-12)
    for f in ("worst_point.csv", "worst_point.csv.meta.json", "history.csv", "convergence.png", "worst_case.json"):
        assert (out / f).exists(), f
    import pandas as pd

    hist = pd.read_csv(out / "history.csv")
    assert set(hist["method"]) == {"cem", "random (baseline)"}
    r = twsbr_here(["replay", str(out / "worst_point.csv"), "--sample", "0", "--out", str(tmp_path / "re")])
    assert r.returncode == 0, r.stderr
    assert "reproduced" in r.stdout


@pytest.mark.parametrize("args, message", [
    (["--mp", "3"], "the box is empty"),
    (["--mp", "uniform:5:1"], "needs LO < HI"),
    (["--mp", "3:40:4", "--budget", "0"], "budget must be at least 1"),
    (["--mp", "3:40:4", "--require", "nosuch<=1"], "unknown metric 'nosuch'"),
    (["--mp", "3:40:4", "--require", "always[0,1] nosuch<=1"], "unknown signal 'nosuch'"),
    (["--mp", "3:40:4", "--require", "always[0,9] abs_theta_deg<=1"], "outside the horizon"),
    (["--mp", "3:40:4", "--method", "newton"], "method must be one of"),
])
def test_bad_input_is_one_line_before_compiling(args, message):
    # in this process (a fresh one only added its start-up): no program compiled for it
    compiled = programs.compile_count()
    r = twsbr_here(["worst-case", "--controller", "lqr", "--T", "2", *args])
    assert programs.compile_count() == compiled
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twsbr: error: ") and message in lines[0], r.stderr


def test_margin_whose_nominal_point_violates():
    r = twsbr_here(["margin", "--controller", "pid", "--mp", "3:10:2", "--T", "2", "--budget", "2",
                   "--population", "2"])
    assert r.returncode == 2
    assert r.stderr.strip().startswith("twsbr: error: the nominal point") and "already violates" in r.stderr


def test_gradient_search_on_a_noisy_plan_reports_the_spread():
    """Sensor noise: every candidate runs sample 0's realisation (the gradient's program draws
    the same keys), and the worst point's spread over realisations is reported."""
    plan = tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Uniform(3.0, 40.0)),
                                         hardware=tj.Hardware(noise=tj.Channels(theta=Uniform(0.0005, 0.002)))),
                         sim=tj.SimOptions(T=0.5), requirements=["max_abs_theta_deg<=3"])
    r = worst_case(plan, Search(method="gradient", budget=12, population=4, spread=4))
    assert r.backward > 0 and r.spread["realisations"] == 4
    assert r.simulations == 12  # the spread's 4 run after the search, outside its budget
    assert r.spread["min"] <= r.robustness <= r.spread["max"]  # sample 0 is one of the four


def test_joint_margin_never_exceeds_a_per_axis_margin():
    """The box scaled by k holds each one-axis box scaled by k: k* <= every per-axis k*."""
    plan = tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Uniform(3.0, 20.0)),
                                         scenario=tj.Scenario(theta0=Uniform(-0.02, 0.02))), sim=SIM,
                         requirements=[MARGIN_REQ])
    m = margin(plan, Search(method="cem", budget=8, population=8), tol=1e-2)
    assert set(m.per_axis) == {"Mp_kg", "theta0_rad"}
    assert m.bounded and m.margin <= min(m.per_axis.values()) * (1 + 1e-12)


def test_the_box_of_truncated_and_log_normal_axes():
    from twsbr_jax.study.axes import LogNormal, TruncNormal

    plan = tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=TruncNormal(2.0, 0.5, 0.0, math.inf),
                                                           R=LogNormal(0.1, 0.2),
                                                           L=TruncNormal(0.1, 0.01, 0.2, math.inf))),
                         sim=SIM)
    d = {x.column: x for x in plan_inputs(plan).box()}
    # the truncation clipped to mean -/+ 3 std: [max(0, 0.5), 3.5]
    assert (d["Mp_kg"].kind, d["Mp_kg"].lo, d["Mp_kg"].hi) == ("lin", 0.5, 3.5)
    # a log-normal's 0.135 % / 99.865 % quantiles, exp(-/+3 sigma) about the median, in log space
    assert d["R_m"].kind == "log"
    assert (d["R_m"].lo, d["R_m"].hi) == pytest.approx((0.1 * math.exp(-0.6), 0.1 * math.exp(0.6)), rel=1e-12)
    # a truncation beyond 3 std of the mean: the truncated law's own quantiles (scipy's truncnorm)
    stats = pytest.importorskip("scipy.stats")
    ref = stats.truncnorm(10.0, math.inf, loc=0.1, scale=0.01)
    assert (d["L_m"].lo, d["L_m"].hi) == pytest.approx((ref.ppf(0.00135), ref.ppf(0.99865)), rel=1e-9)
