"""Signal axes (docs/model.md §5.1): ``u_d`` as a :class:`tj.SignalAxis` of K control points, one
result column each, in sweeps, worst cases, margins, Sobol' indices and fall probabilities; the
pulse's start and length as axes; against the project's independent reference simulator
(``tests/hardware_reference.py``, which knows ``u_d`` signals), with the points recomputed here
from the columns (a slew limit's increments by a plain loop); the recorded plan replays; bad
input one line, exit 2.

Tolerances as ``tests/sim/test_disturbance_signal.py``: two float64 implementations of one loop
agree to far better than ``RTOL = 1e-9`` over T <= 3.5 s, while a point held one step too long
or an increment applied to the wrong point moves the metrics by far more.

Covers: twsbr_jax.study.signals, twsbr_jax.study.uncertainty, twsbr_jax.study.lowering,
    twsbr_jax.study.plan, twsbr_jax.study.text, twsbr_jax.cli.plans, twsbr_jax.cli.sweep,
    twsbr_jax.analysis.inputs, twsbr_jax.analysis.worst, twsbr_jax.analysis.margin,
    twsbr_jax.study.replay
"""

from __future__ import annotations

import json

import hardware_reference as hr
import numpy as np
import pandas as pd
import pytest
from helpers import twsbr_here

import twsbr_jax as tj
from twsbr_jax.analysis.inputs import fixed_plan
from twsbr_jax.analysis.margin import margin
from twsbr_jax.analysis.worst import Search, note_short_horizon, worst_case
from twsbr_jax.control.design import nominal_gains
from twsbr_jax.study.signals import SignalAxis, parse_signal

RTOL, ATOL = 1e-9, 1e-12
T0, T1 = 0.5, 1.5
# every sweep here on one device: its slot program compiled once, not once per device (a
# sample's bits do not depend on the chunk or the devices; tests/study/test_sweep.py compares);
# in chunks of two samples, as ``twsbr replay`` reruns a sample: the replayed sweep's program is
# the replay's, and no chunk is padded to the default 1024 samples
ONE_DEVICE = tj.Execution(devices=1, chunk=2)


def points_of(df: pd.DataFrame, sig: SignalAxis) -> np.ndarray:
    """The control points ``(N, K)`` from a table's coordinate columns, computed here: the
    points themselves, or (a slew limit) the first point and increments, clipped each step."""
    if sig.slew is None:
        return df[[f"ud{j + 1}_Nm" for j in range(sig.K)]].to_numpy()
    lo, hi = sig.lo, sig.hi
    v = np.empty((len(df), sig.K))
    v[:, 0] = np.clip(df["ud1_Nm"].to_numpy(), lo, hi)
    for j in range(1, sig.K):
        v[:, j] = np.clip(v[:, j - 1] + df[f"dud{j + 1}_Nm"].to_numpy(), lo, hi)
    return v


def reference_rows(df, sig, controller, T, **kw):
    ud = (hr.PiecewiseConstant if sig.kind == "constant" else hr.PiecewiseLinear)(
        sig.t0, sig.t1, points_of(df, sig))
    hardware = "torque_limit_Nm" in df.columns
    gains = hr.pid_search_gains() if controller == "pid" else None
    return hr.simulate_rows(df, controller, T=T, hardware=hardware, ud=ud, gains=gains, **kw)


def assert_same(got: pd.DataFrame, want: dict):
    for c in hr.METRICS:
        if np.asarray(want[c]).dtype == bool:
            np.testing.assert_array_equal(got[c].to_numpy().astype(bool), want[c], err_msg=c)
        else:
            np.testing.assert_allclose(got[c].to_numpy(float), want[c], rtol=RTOL, atol=ATOL, err_msg=c)


CASES = [  # (controller, signal text, extra flags of the sweep, samples)
    ("lqr", "pwc:0.5:1.5:3:2:n=2", {}, 1),  # a grid: the 8 corners
    ("smc", "pwl:0.5:1.5:4:1.5:slew=0.5", {}, 6),  # uniform first point and increments, clipped
    ("pid", "pwc:0.5:1.5:5:-1,3", {"torque_limit": "2"}, 4),  # bounds LO,HI; the limit clips u_d
]


@pytest.mark.parametrize("controller, text, extra, samples", CASES, ids=[c[0] for c in CASES])
def test_signal_sweeps_match_the_reference_simulator(controller, text, extra, samples):
    """A sweep over a signal axis (its points the rows' columns) against the reference fed the
    points recomputed from those columns; the signals matter (the rows differ)."""
    T = 2.0
    sig = parse_signal("u_d", text)
    space = tj.Space(scenario=tj.Scenario(disturbance_signal=sig),
                     hardware=tj.Hardware(torque_limit=float(extra["torque_limit"])) if extra else None)
    gains = "search" if controller == "pid" else "paper"
    plan = tj.plan_sweep(controller, space, gains=gains, samples=samples, seed=3, sim=tj.SimOptions(T=T))
    df = tj.sweep(plan, execution=ONE_DEVICE)
    assert list(df.columns[6:6 + len(extra) + sig.K]) == list(
        (["torque_limit_Nm"] if extra else []) + list(sig.columns()))
    assert len(df) == (2 ** sig.K if sig.points else samples)
    v = points_of(df, sig)
    assert np.all((v >= sig.lo) & (v <= sig.hi))
    if sig.slew is not None:
        assert np.all(np.abs(np.diff(v, axis=1)) <= sig.slew + 1e-15)
    assert_same(df, reference_rows(df, sig, controller, T))
    assert df["rms_c_theta_Nm"].nunique() == len(df)


def test_the_pulse_start_and_length_are_axes_as_the_reference_has_them():
    """``disturbance_start`` and ``disturbance_duration`` given as axes are columns
    (``disturbance_start_s``, ``disturbance_duration_s``) whose values the program takes per
    sample; given as numbers they are no column, as before."""
    T = 2.0
    space = tj.Space(scenario=tj.Scenario(disturbance=0.8, disturbance_start=tj.Grid(0.3, 0.9, 2),
                                          disturbance_duration=tj.Values(0.2, 0.6)))
    # one chunk of the default size (no signal here, so not ONE_DEVICE's replay programs): the
    # programs of every other default sweep of the LQR over 2 s (tests/analysis/test_worst.py's
    # corners), compiled once in a process or loaded from the session's compilation cache
    one_chunk = tj.Execution(devices=1)
    df = tj.sweep(tj.plan_sweep("lqr", space, sim=tj.SimOptions(T=T)), execution=one_chunk)
    assert {"disturbance_start_s", "disturbance_duration_s"} <= set(df.columns) and len(df) == 4
    for _, row in df.iterrows():
        want = hr.simulate("lqr", disturbance=0.8, T=T, hardware=False,
                           disturbance_start=row["disturbance_start_s"],
                           disturbance_duration=row["disturbance_duration_s"])
        assert_same(pd.DataFrame([row]), want)
    fixed = tj.plan_sweep("lqr", tj.Space(scenario=tj.Scenario(disturbance_start=0.4)), sim=tj.SimOptions(T=T))
    assert "disturbance_start_s" not in tj.sweep(fixed, execution=one_chunk).columns


def _falling_plan(**kw):
    """LQR designed on Table 1 (``nominal``) driving a 10 kg body: it stays up over 3.5 s alone,
    but a signal of 10 N m over [0.5, 1.5] s can make it fall."""
    sig = SignalAxis(T0, T1, 4, 10.0)
    return tj.plan_sweep("lqr", tj.Space(plant=tj.PlantParams(Mp=10.0),
                                         scenario=tj.Scenario(disturbance_signal=sig)),
                         gains="nominal", sim=tj.SimOptions(T=3.5), requirements=["no-fall"], **kw), sig


def test_a_worst_case_signal_falls_in_the_reference_and_its_point_replays():
    """``worst_case`` over the 4 points of a signal finds a violation of no-fall; the worst
    point's waveform falls in the reference simulator (and no signal at all does not); the worst
    point as a one-sample sweep (:func:`fixed_plan`) is the same run; the plan's JSON round trip."""
    # no linear-stability columns (the signal sweeps above have them): the worst point's sweep
    # compiles no eigenvalue program
    plan, sig = _falling_plan(linear=False)
    assert tj.SweepPlan.from_json(plan.to_json()) == plan
    r = worst_case(plan, Search(method="cem", budget=32, population=16))
    assert r.violated and r.robustness < 0 and set(r.point) == set(sig.columns())
    row = pd.DataFrame([{"Mp_kg": 10.0, **r.point}])
    K = np.asarray(nominal_gains("paper").K)
    ud = hr.PiecewiseConstant(T0, T1, points_of(row, sig))
    want = hr.simulate("lqr", Mp=10.0, T=3.5, hardware=False, gains={"K": K}, ud=ud)
    assert bool(want["fell"][0])
    calm = hr.simulate("lqr", Mp=10.0, T=3.5, hardware=False, gains={"K": K})
    assert not bool(calm["fell"][0])
    # with the plan's requirement and in a chunk of the search's population: the search's program
    one = fixed_plan(plan, r.point, plan.requirements)
    assert tj.SweepPlan.from_json(one.to_json()) == one
    df = tj.sweep(one, execution=tj.Execution(devices=1, chunk=16))
    assert len(df) == 1 and bool(df["fell"].iloc[0])
    assert df["fell_at_s"].iloc[0] == pytest.approx(want["fell_at_s"][0], abs=1e-12)


def test_a_disturbance_margin_over_a_signal_is_bracketed_by_the_reference():
    """The L-infinity disturbance margin of the 10 kg case over a one-point signal of D = 3 N m
    (a box of one axis: its grid and bisection): the waveform just beyond k* D falls in the
    reference simulator, one 1 % below k* D does not."""
    sig = SignalAxis(T0, T1, 1, 3.0)
    plan = tj.plan_sweep("lqr", tj.Space(plant=tj.PlantParams(Mp=10.0),
                                         scenario=tj.Scenario(disturbance_signal=sig)),
                         gains="nominal", sim=tj.SimOptions(T=3.5), requirements=["no-fall"])
    m = margin(plan, Search(), k_max=8.0, tol=1e-3)
    assert m.bounded and 1.0 < m.margin < 8.0 and m.simulations < 400
    beyond = m.point["ud1_Nm"]
    assert abs(beyond) >= 3.0 * m.margin
    K = np.asarray(nominal_gains("paper").K)
    fell = [bool(hr.simulate("lqr", Mp=10.0, T=3.5, hardware=False, gains={"K": K},
                             ud=hr.PiecewiseConstant(T0, T1, [[x]]))["fell"][0])
            for x in (beyond, 0.99 * 3.0 * m.margin * np.sign(beyond))]
    assert fell == [True, False]


def test_the_command_line_sweep_of_a_signal_replays(tmp_path):
    """``twsbr sweep --signal u_d=...`` writes the coordinate columns; ``twsbr replay`` rebuilds
    the signal from the recorded plan and reproduces a sample; the study file's key is the flag's."""
    out = tmp_path / "s.csv"
    # the SMC case of CASES, 6 samples too (a pulse-start axis is per-sample values), on one
    # device and in chunks of two as there (ONE_DEVICE): one program, the replay's too
    args = ["sweep", "--controller", "smc", "--T", "2", "--signal", "u_d=pwl:0.5:1.5:4:1.5:slew=0.5",
            "--samples", "3", "--disturbance-start", "0.1:0.3:2", "--devices", "1", "--chunk", "2", "--out", out]
    r = twsbr_here(args)
    assert r.returncode == 0, r.stderr
    df = pd.read_csv(out)
    assert {"ud1_Nm", "dud2_Nm", "dud3_Nm", "dud4_Nm", "disturbance_start_s"} <= set(df.columns) and len(df) == 6
    meta = json.loads(out.with_name("s.csv.meta.json").read_text())
    assert "signal" in json.dumps(meta["settings"]["plan"]["space"])
    rp = twsbr_here(["replay", out, "--sample", "4", "--out", tmp_path])
    assert rp.returncode == 0 and "reproduced" in rp.stdout + rp.stderr, rp.stdout + rp.stderr
    st = twsbr_here(args[:-2] + ["--out", tmp_path / "t.csv", "--print-study"])
    assert 'signal = {u_d = "pwl:0.5:1.5:4:1.5:slew=0.5"}' in st.stdout


BAD = [
    ("u_d=pwc:0.5:1.5:0:1", "K >= 1"),
    ("u_d=pwl:0.5:1.5:1:1", "K >= 2"),
    ("u_d=pwc:1.5:0.5:3:1", "t0 < t1"),
    ("u_d=pwc:0.5:1.5:3:1,-1", "reversed"),
    ("u_d=pwc:0.5:1.5:3:-1", "D must be > 0"),
    ("u_d=pwc:0.5:1.5:3:1:slew=0", "slew limit must be > 0"),
    ("u_d=pwc:0.5:1.5:3:1:slew=-1", "slew limit must be > 0"),
    ("u_d=pwc:0.5:2.5:3:1", "outside the horizon"),
    ("u_d=pwc:0.5:0.502:3:1", "time steps"),
    ("u_d=pwx:0.5:1.5:3:1", "cannot read"),
    ("theta=pwc:0.5:1.5:3:1", "unknown channel"),
]


@pytest.mark.parametrize("signal, needle", BAD, ids=[b[1] for b in BAD])
def test_bad_signals_are_one_line_and_exit_2(signal, needle, tmp_path):
    r = twsbr_here(["sweep", "--controller", "lqr", "--T", "2", "--signal", signal, "--out", tmp_path / "x.csv"])
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twsbr: error:") and needle in lines[0], r.stderr
    assert not (tmp_path / "x.csv").exists()


def test_the_library_refuses_bad_signal_axes_and_round_trips_good_ones():
    for kw, needle in [(dict(K=0), "K >= 1"), (dict(bound=(1.0, -1.0)), "reversed"),
                       (dict(slew=0.0), "slew"), (dict(t1=0.5), "t0 < t1"), (dict(points=0), "points")]:
        with pytest.raises(ValueError, match=needle):
            SignalAxis(**{**dict(t0=0.5, t1=1.5, K=3, bound=1.0), **kw})
    with pytest.raises(ValueError, match="outside the horizon"):
        tj.plan_sweep("lqr", tj.Space(scenario=tj.Scenario(disturbance_signal=SignalAxis(0.5, 1.5, 3, 1.0))),
                      sim=tj.SimOptions(T=1.0))
    with pytest.raises(ValueError, match="SignalAxis"):
        tj.Space(scenario=tj.Scenario(disturbance_signal=tj.DisturbanceSignal(0.5, 1.5, [1.0])))
    for text in ("pwc:0.5:1.5:3:1", "pwl:0.5:1.5:4:-1,2:slew=0.5:n=3"):
        assert parse_signal("u_d", text).text() == text


def test_a_gradient_worst_case_over_a_fifty_point_signal(caplog):
    """``worst_case`` by the gradient method over a 50-point piecewise-linear signal (50
    dimensions) of the SMC with a tilt bound: gradient steps run (backward passes), the worst
    point names every coordinate within the bounds, and its one-sample sweep is the forward
    value; a horizon that ends less than 5 s after the window is said so."""
    sig = SignalAxis(0.2, 0.8, 50, 2.0, kind="linear")
    plan = tj.plan_sweep("smc", tj.Space(scenario=tj.Scenario(disturbance_signal=sig)),
                         sim=tj.SimOptions(T=1.0), requirements=["max_abs_theta_deg<=20"],
                         linear=False)  # no eigenvalue program for the worst point's sweep
    r = worst_case(plan, Search(method="gradient", budget=8, population=4))
    assert r.backward > 0 and r.simulations <= 8
    assert list(r.point) == list(sig.columns()) and all(abs(v) <= 2.0 for v in r.point.values())
    # in a chunk of the search's population: the search's forward program
    df = tj.sweep(fixed_plan(plan, r.point, plan.requirements), execution=tj.Execution(devices=1, chunk=4))
    assert df["robustness"].iloc[0] == pytest.approx(r.robustness, rel=1e-12, abs=1e-15)
    with caplog.at_level("WARNING"):
        note_short_horizon(plan)
    assert "T >= 5.8 s" in caplog.text
