"""Requirements with a robustness value (twsbr_jax.sim.requirements, docs/model.md §13): the values
accumulated inside the scan against the same quantities computed from a recorded trajectory, the
smooth values against the exact ones, their gradient against central differences, falls, and the
sweep's columns.

Covers: twsbr_jax.cli.sweep, twsbr_jax.control.lqr, twsbr_jax.control.pid, twsbr_jax.model.params,
    twsbr_jax.model.reference, twsbr_jax.sim.batching, twsbr_jax.sim.metrics,
    twsbr_jax.sim.requirements, twsbr_jax.sim.rollout, twsbr_jax.study.axes, twsbr_jax.study.plan,
    twsbr_jax.study.planning, twsbr_jax.study.sweep
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twsbr_jax as tj
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.reference import reference
from twsbr_jax.sim import batching as B
from twsbr_jax.sim import rollout as R
from twsbr_jax.sim.requirements import parse_requirement, parse_requirements
from twsbr_jax.study.axes import Grid

T, DT = 3.0, 1e-3
REQS = ("no-fall", "max_abs_theta_deg<=3", "always[1,2.5] abs_theta_deg<=1.5",
        "settle[2] tracking_error_m<=0.05", "peak_torque_Nm<=5", "rms_tracking_error_m<=0.1",
        "always[0.5,end] speed_m_s>=0.1", "always[0,1] c_theta_Nm<=3")


def _run(reqs, mp=3.0, temperature=0.0, record=1, ctrl=tj.LQR, **scen):
    cfg = R.make_config(T, DT, record_every=record, requirements=parse_requirements(reqs, T),
                        temperature=temperature)
    one = lambda x: B.cast_tree(x, jnp.float64)
    m, tr = jax.jit(lambda mp_: R.rollout(ctrl, cfg, one(ctrl.default_gains()),
                                          one(PlantParams(Mp=mp_)), one(PlantParams()),
                                          one(R.Scenario(**scen))))(jnp.float64(mp))
    return m, tr


def _from_record(tr, req):
    """The requirement's value from the trajectory, written from docs/model.md §13 alone."""
    t = np.asarray(tr.t)
    th = np.asarray(tr.state.theta)
    v = np.asarray(tr.state.v)
    ct, cp = np.asarray(tr.c_theta), np.asarray(tr.c_phi)
    X, Y, phi = (np.asarray(getattr(tr.state, k)) for k in ("X", "Y", "phi"))
    a = tj.Scenario().kinematic.a
    ref = reference(tj.Scenario().trajectory, jnp.asarray(t))
    e = np.hypot(np.asarray(ref.x) - (X + a * np.cos(phi)), np.asarray(ref.y) - (Y + a * np.sin(phi)))
    # period k: the state at its end (record k+1), the error at its start (record k), the torque
    # applied over it (record k+1 holds the command for the step that ended there)
    sig = {"abs_theta_deg": (t[1:], np.degrees(np.abs(th[1:]))), "speed_m_s": (t[1:], v[1:]),
           "tracking_error_m": (t[:-1], e[:-1]), "c_theta_Nm": (t[:-1], ct[1:]),
           "torque_Nm": (t[:-1], np.maximum(np.abs(0.5 * ct[1:] + 0.5 * cp[1:]),
                                            np.abs(0.5 * ct[1:] - 0.5 * cp[1:])))}
    r = parse_requirement(req, T)
    if r.kind == "nofall":
        return float(np.min((math.pi / 2 - np.abs(th[1:])) / (math.pi / 2)))
    name = {"max_abs_theta_deg": "abs_theta_deg", "peak_torque_Nm": "torque_Nm"}.get(r.name, r.name)
    if name not in sig:
        return None  # a metric bound: checked against the metric below
    ts, s = sig[name]
    inside = (ts >= r.t0 - DT / 2) & (ts <= r.t1 + DT / 2)
    margin = (r.bound - s) if r.op == "<=" else (s - r.bound)
    return float(np.min(margin[inside]) / r.scale)


TAU = 1e-3  # the smooth values' temperature


@pytest.fixture(scope="module")
def recorded():
    """REQS on a recorded run with a temperature: one program for the exact values (a temperature
    only adds the smooth ones beside them), the smooth ones and the record."""
    return _run(REQS, temperature=TAU, record=1)


def test_values_equal_the_record(recorded):
    """Each temporal value is the smallest normalised margin over its window's periods, as a
    recorded trajectory gives it (the same arithmetic in another program: 1e-12 relative)."""
    m, tr = recorded
    rob = m.robustness
    for req, val in zip(REQS, rob.each):
        want = _from_record(tr, req)
        if want is None:
            r = parse_requirement(req)
            want = (r.bound - float(getattr(m, r.name))) / r.scale
        assert float(val) == pytest.approx(want, rel=1e-12, abs=1e-14), req
    assert float(rob.value) == min(float(x) for x in rob.each)
    # the peaks' form equals the metric (min of bound - s is bound - max s; the degrees are taken
    # before the minimum in one and after the maximum in the other: an ulp apart)
    assert float(rob.each[1]) == pytest.approx((3 - float(m.max_abs_theta_deg)) / 3, rel=1e-14)
    assert not bool(m.fell)


def test_smooth_values_sit_below_the_exact_ones_within_tau_log_n(recorded):
    tau = TAU
    m, _ = recorded
    exact, soft = float(m.robustness.value), float(m.robustness.soft)
    n = T / DT * len(REQS)
    assert exact - tau * math.log(n) - 1e-12 <= soft <= exact + 1e-12


def test_gradient_of_the_smooth_value_matches_central_differences():
    """d(soft robustness)/d(mass) by reverse mode through the scan against central differences
    (step 1e-4 kg: truncation ~1e-8 relative, round-off ~1e-9; 1e-5 relative is their margin)."""
    reqs = ("always[0.5,end] abs_theta_deg<=2.5", "rms_tracking_error_m<=0.1")
    cfg = R.make_config(T, DT, requirements=parse_requirements(reqs, T), temperature=0.02,
                        checkpoint_every=250)
    one = lambda x: B.cast_tree(x, jnp.float64)

    def f(mp):
        m, _ = R.rollout(tj.LQR, cfg, one(tj.LQR.default_gains()), PlantParams(Mp=mp)._replace(
            **{k: jnp.float64(v) for k, v in PlantParams()._asdict().items() if k != "Mp"}),
            one(PlantParams()), one(R.Scenario()))
        return m.robustness.soft

    # the values at 8 +- h from the gradient's own program (its forward pass: the same values to
    # round-off, ~1e-12 of the difference quotient, far inside its tolerance)
    vg = jax.jit(jax.value_and_grad(f))
    g = float(vg(jnp.float64(8.0))[1])
    h = 1e-4
    fd = (float(vg(jnp.float64(8.0 + h))[0]) - float(vg(jnp.float64(8.0 - h))[0])) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-5)
    assert abs(g) > 1e-4  # the value depends on the mass: a zero gradient would pass nothing


def test_a_fallen_sample_meets_no_requirement():
    """Table 2's PID falls within 2 s: every value is capped by the no-fall value, below 0, even
    a window it never reached."""
    m, _ = _run(("always[2.5,end] abs_theta_deg<=80", "rms_tracking_error_m<=10"), ctrl=tj.PID, record=0)
    assert bool(m.fell)
    nofall = float(m.robustness.value)
    assert nofall < 0
    for v in m.robustness.each:
        assert float(v) <= nofall


#: a pulse that tips Table 2's LQR past a 0.05 rad fall bound (at about 0.7 s): a clean crossing
T_PUSH = 1.2  # [s]: the fall is at about 0.7 s
PUSH = dict(theta_fall=0.05, disturbance=60.0, disturbance_start=0.5, disturbance_duration=0.5)


def _fallen(mp, fall_slope, disturbance, temperature=0.01):
    """PUSH's run at mass ``mp`` with the pulse's amplitude ``disturbance`` (an argument: 0 gives
    a sample that stands, from the same program)."""
    cfg = R.make_config(T_PUSH, DT, requirements=parse_requirements(("no-fall",), T_PUSH), temperature=temperature,
                        fall_slope=fall_slope)
    one = lambda x: B.cast_tree(x, jnp.float64)
    m, _ = R.rollout(tj.LQR, cfg, one(tj.LQR.default_gains()), PlantParams(Mp=mp)._replace(
        **{k: jnp.float64(v) for k, v in PlantParams()._asdict().items() if k != "Mp"}),
        one(PlantParams()), one(R.Scenario(**PUSH))._replace(disturbance=disturbance))
    return m


def test_fall_slope_lowers_a_fallen_samples_smooth_value_by_the_horizon_it_lost():
    """With ``fall_slope`` the exact values are unchanged and a fallen sample's smooth value is
    lowered by ``(T - t_fall) / T``, ``t_fall`` the crossing interpolated inside the period the
    fall is detected in (``fell_at_s`` is that period's end, so ``t_fall`` lies within one period
    before it); its gradient in the mass matches central differences (step 1e-4 kg; the crossing
    time is smooth within a period: 1e-4 relative covers the interpolation's kinks nearby), where
    without it the value is about zero whatever the mass."""
    # one program per setting for the metrics, the smooth value and its gradient in the mass
    # (value_and_grad, the metrics as its aux): the values at 3 +- h and the standing sample's
    # (the pulse's amplitude 0) come from these two programs too, the differences below of values
    # to round-off, far inside their tolerances
    def program(fall_slope):
        soft = lambda mp, d: (lambda m: (m.robustness.soft, m))(_fallen(mp, fall_slope, d))
        vg = jax.jit(jax.value_and_grad(soft, has_aux=True))
        return lambda mp, d=PUSH["disturbance"]: vg(jnp.float64(mp), jnp.float64(d))

    plain_at, slope_at = program(False), program(True)
    (_, plain), g_plain = plain_at(3.0)
    (_, slope), g = slope_at(3.0)
    g, g_plain = float(g), float(g_plain)
    assert bool(plain.fell) and bool(slope.fell)
    assert float(slope.robustness.value) == float(plain.robustness.value)
    assert float(slope.max_abs_theta_deg) == float(plain.max_abs_theta_deg)
    lost = float(plain.robustness.soft) - float(slope.robustness.soft)
    fell_at = float(plain.fell_at_s)
    assert 0.5 < fell_at < 1.0
    assert (T_PUSH - fell_at) / T_PUSH < lost < (T_PUSH - fell_at + DT) / T_PUSH  # inside the period, not at an end
    h = 1e-4
    soft = {(which, x): float(at(3.0 + x)[0][0])
            for which, at in (("plain", plain_at), ("slope", slope_at)) for x in (h, -h)}
    fd = (soft["slope", h] - soft["slope", -h]) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-4)
    # the slope the option adds, d((T - t_fall) / T)/d mass, against its own central difference
    fd_lost = ((soft["plain", h] - soft["slope", h]) - (soft["plain", -h] - soft["slope", -h])) / (2 * h)
    assert g_plain - g == pytest.approx(fd_lost, rel=1e-3)
    assert abs(fd_lost) > 1e-4  # the fall time moves with the mass
    # a sample that stands (no pulse) is untouched
    (_, standing), _ = slope_at(3.0, 0.0)
    (_, unsloped), _ = plain_at(3.0, 0.0)
    assert not bool(standing.fell) and not bool(unsloped.fell)
    assert float(standing.robustness.soft) == float(unsloped.robustness.soft)


#: the sweep tests' requirements (a requirement is part of the compiled program: the library's
#: sweep and the command line's share theirs)
SWEEP_REQS = ("no-fall", "peak_torque_Nm<=7", "rms_tracking_error_m<=0.05", "always[0.5,end] abs_theta_deg<=3")


def test_sweep_columns_and_unchanged_metrics():
    """The robustness columns join a sweep's rows; the metrics' bits do not move. (The command
    line test's sweep below: its program is this one's.)"""
    space = tj.Space(plant=PlantParams(Mp=Grid(2.0, 20.0, 3)))
    sim = tj.SimOptions(T=1.0)
    with_req = tj.sweep(tj.plan_sweep("pid", space, gains="search", sim=sim, requirements=list(SWEEP_REQS)))
    plain = tj.sweep(tj.plan_sweep("pid", space, gains="search", sim=sim))
    for c in tj.METRIC_NAMES:
        assert with_req[c].equals(plain[c]), c
    cols = ["rob_no_fall", "rob_peak_torque_Nm_le_7", "rob_rms_tracking_error_m_le_0.05",
            "rob_always_0.5_end_abs_theta_deg_le_3"]
    assert list(with_req.columns[-10:-5]) == ["robustness", *cols]
    # XLA divides by the bound as a product with its reciprocal: an ulp from numpy's quotient
    np.testing.assert_allclose(with_req["rob_peak_torque_Nm_le_7"], (7 - with_req["peak_torque_Nm"]) / 7,
                               rtol=1e-15, atol=1e-17)
    np.testing.assert_array_equal(with_req["robustness"], np.minimum.reduce([with_req[c] for c in cols]))


@pytest.mark.parametrize("text, message", [
    ("fell<=1", "unknown metric 'fell'"),
    ("foo<=1", "unknown metric 'foo'"),
    ("always[0,1] bar<=1", "unknown signal 'bar'"),
    ("always[2,1] abs_theta_deg<=1", "empty or reversed"),
    ("always[0,9] abs_theta_deg<=1", "outside the horizon [0, 3]"),
    ("settle[4] abs_theta_deg<=1", "outside the horizon"),
    ("rms_tracking_error_m<=abc", "not a number"),
    ("rms_tracking_error_m=0.1", "expected no-fall"),
])
def test_bad_requirements(text, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_requirement(text, T)


def test_columns_are_distinct():
    reqs = parse_requirements(["abs_theta_deg<=2" if False else "max_abs_theta_deg<=2",
                               "max_abs_theta_deg>=2", "always[0,1] speed_m_s>=-0.5"])
    cols = [r.column for r in reqs]
    assert len(set(cols)) == 3
    assert cols[2] == "rob_always_0_1_speed_m_s_ge_minus_0.5"


def test_command_line_sweep_requirements(tmp_path):
    import pandas as pd
    from helpers import twsbr_here  # the command line in this process

    out = tmp_path / "s.csv"
    r = twsbr_here(["sweep", "--controller", "pid", "--gains", "search", "--mp", "2:20:3", "--T", "1",
                    *(a for req in SWEEP_REQS for a in ("--require", req)), "--out", str(out)])
    assert r.returncode == 0, r.stderr
    df = pd.read_csv(out)
    assert {"robustness", "rob_no_fall", "rob_peak_torque_Nm_le_7", "rob_rms_tracking_error_m_le_0.05",
            "rob_always_0.5_end_abs_theta_deg_le_3"} <= set(df)
    r = twsbr_here(["sweep", "--controller", "pid", "--mp", "3", "--T", "1", "--require", "settle[2] v<=1",
                    "--out", str(tmp_path / "t.csv")])
    assert r.returncode == 2 and r.stderr.startswith("twsbr: error: requirement 'settle[2] v<=1'")
