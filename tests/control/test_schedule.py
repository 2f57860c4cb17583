"""The SMC with mass scheduling (``smc-scheduled``, docs/model.md §6.4) and the first fall's scan
for a verdict that need not be monotone in the mass.

The schedule against the independent reference (``tests/hardware_reference.py``, which blends
the gains in NumPy from §6.4 alone): two different SMC sets, masses below, inside and above the
blend and a reading error, under the hardware envelope with noise. Tolerance ``RTOL_NOISE`` as in
``tests/model/test_reference_gains.py``: the float32 noise draws' libm round-off, amplified by an
SMC that rides its torque limit (seen there to 3e-7), far below what a wrong weight or anchor
moves (the blend's gains differ by tens of per cent between the sets).

Covers: twsbr_jax.control.schedule, twsbr_jax.control.gainsets, twsbr_jax.analysis.first_fall,
    twsbr_jax.sim.rollout
"""

from __future__ import annotations

import json
import math

import hardware_reference as hr
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import engine_metrics

import twsbr_jax as tj
from twsbr_jax.analysis import first_fall as ff
from twsbr_jax.control.gainsets import gains_to_dict, load_gains
from twsbr_jax.control.schedule import SMC_SCHEDULED, blend_weight, from_sets, gains_at
from twsbr_jax.control.smc import SMCGains

T = 2.0
RTOL_NOISE, ATOL = 1e-6, 1e-12  # module docstring
SEED = 11
NOISE = dict(theta=0.002, theta_dot=0.02, v=0.01, s=0.003, phi=0.003, phi_dot=0.02, X=0.01, Y=0.01)
#: a light set that tracks (about the mean-tuned SMC's size) and Table 2's as the heavy one
LIGHT = SMCGains(c=jnp.asarray([2.0, 14.0, 6.0]), eta=jnp.asarray([2.0, 8.0, 1.5]), k_v=jnp.asarray(30.0),
                 k_w=jnp.asarray(0.6), eps=jnp.asarray(1.5), sigma=jnp.asarray(1.0))
HEAVY = tj.get_controller("smc").default_gains()


def schedule(reading=1.0):
    return from_sets(LIGHT, HEAVY, (8.0, 24.0), reading)


def test_weights_hold_each_set_outside_the_anchors_and_blend_by_smoothstep():
    """Below a_1 / reading the light set exactly, above a_2 / reading the heavy one, the log
    midpoint of the anchors the mean of the two; a reading of 2 moves the blend to half the mass."""
    g = schedule()
    for m, want in ((3.0, LIGHT), (8.0, LIGHT), (24.0, HEAVY), (80.0, HEAVY)):
        got = gains_at(g, jnp.asarray(m))
        for f in SMCGains._fields:
            np.testing.assert_array_equal(np.asarray(getattr(got, f)), np.asarray(getattr(want, f)), err_msg=f"{m} {f}")
    mid = math.sqrt(8.0 * 24.0)
    assert float(blend_weight(g, jnp.asarray(mid))) == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_allclose(gains_at(g, jnp.asarray(mid)).c, 0.5 * (LIGHT.c + HEAVY.c), rtol=1e-12)
    assert float(blend_weight(schedule(2.0), jnp.asarray(mid / 2))) == pytest.approx(0.5, abs=1e-12)
    w = [float(blend_weight(g, jnp.asarray(m))) for m in np.geomspace(8.0, 24.0, 9)]
    assert w[0] == 0.0 and w[-1] == 1.0 and all(np.diff(w) > 0)


@pytest.mark.parametrize("inner", ["smc", "pid"])
def test_default_schedule_is_the_inner_controller(inner):
    """The inner controller's defaults at both anchors (Table 2's SMC; the PID's Table 2 gains,
    which fall, frozen): the same metrics as the inner controller, at masses on both sides of
    and inside the blend (the same loop: equal to the bit)."""
    n, masses = 4, np.asarray([3.0, 12.0, 15.0, 40.0])
    a = engine_metrics(f"{inner}-scheduled", n, 1.0, Mp=masses, disturbance=0.5, disturbance_start=0.2)
    b = engine_metrics(inner, n, 1.0, Mp=masses, disturbance=0.5, disturbance_start=0.2)
    for c in hr.METRICS:
        np.testing.assert_array_equal(a[c], b[c], err_msg=c)
    assert np.ptp(a["rms_c_theta_Nm"]) > 0  # the masses matter


def test_scheduled_pid_matches_the_reference_under_the_envelope():
    """The PID's schedule (its ``search`` set light, the set 1.3x heavy) inside and around the
    blend, with a reading error, under the envelope: the engine equals the reference to
    RTOL_NOISE (the PID's integrals and filters are the inner PID's, whatever the blend)."""
    search = {k: jnp.asarray(v) for k, v in hr.pid_search_gains().items()}
    light = tj.get_controller("pid").default_gains()._replace(**search)
    heavy = light._replace(kp=1.3 * light.kp, kd=1.3 * light.kd)
    masses = np.asarray([3.0, 10.0, 12.0, 14.0, 12.0])
    gains = dict({k: np.asarray(v) for k, v in from_sets(light, heavy, (9.0, 14.0))._asdict().items()},
                 reading=np.asarray([1.0, 1.0, 1.0, 1.0, 0.8]))
    hw = tj.Hardware(torque_limit=5.0, delay_steps=1.0, bias=tj.Channels(theta=math.radians(0.5)),
                     noise=tj.Channels(**NOISE))
    got = engine_metrics("pid-scheduled", len(masses), T, gains=gains, hardware=hw, noise_seed=SEED, Mp=masses)
    want = hr.simulate("pid-scheduled", gains=gains, Mp=masses, T=T, seed=SEED, torque_limit=5.0, delay=1,
                       bias={"theta": math.radians(0.5)}, noise=NOISE)
    for c in hr.METRICS:
        if np.asarray(want[c]).dtype == bool:
            np.testing.assert_array_equal(np.asarray(got[c]).astype(bool), want[c], err_msg=c)
        else:
            np.testing.assert_allclose(np.asarray(got[c], float), want[c], rtol=RTOL_NOISE, atol=ATOL, err_msg=c)
    assert not want["fell"].any()
    # the reading moves the 12 kg sample inside the blend
    assert abs(want["rms_c_theta_Nm"][2] - want["rms_c_theta_Nm"][4]) > 1e-4 * want["rms_c_theta_Nm"][2]


def test_a_users_controller_is_scheduled_too():
    """:func:`scheduled` of a controller without a built-in schedule (the LQR): its gains type is
    made from the inner one's fields, its defaults are the inner controller's at both anchors,
    and a heavy set that differs changes the loop above the anchors only."""
    from twsbr_jax.control.schedule import scheduled

    s = scheduled(tj.LQR)
    assert s is scheduled(tj.LQR) and s.name == "lqr-scheduled"
    d = s.default_gains()
    assert type(d)._fields == ("anchors", "K", "reading") and d.K.shape == (2, 2, 6)
    g = d._replace(K=d.K.at[1].multiply(1.2))
    for m, K in ((5.0, g.K[0]), (30.0, g.K[1])):
        got, _ = tj.simulate(s, g, tj.PlantParams(Mp=m), T=0.5)
        plain, _ = tj.simulate(tj.LQR, tj.LQRGains(K=K), tj.PlantParams(Mp=m), T=0.5)
        assert float(got.rms_c_theta_Nm) == pytest.approx(float(plain.rms_c_theta_Nm), rel=1e-12)
    heavy, _ = tj.simulate(tj.LQR, tj.LQRGains(K=d.K[0]), tj.PlantParams(Mp=30.0), T=0.5)
    assert float(heavy.rms_c_theta_Nm) != pytest.approx(float(got.rms_c_theta_Nm), rel=1e-6)


def test_outside_the_blend_the_schedule_is_each_sets_fixed_gain_loop():
    """Below the first anchor the schedule's loop is the light set's SMC, above the second the
    heavy set's, to the bit (a schedule's worst case up there is the heavy design's own)."""
    masses = np.asarray([3.0, 8.0, 24.0, 60.0])
    got = engine_metrics("smc-scheduled", 4, 1.0, gains=schedule()._asdict(), Mp=masses, disturbance=0.5,
                         disturbance_start=0.2)
    for sel, fixed in ((slice(0, 2), LIGHT), (slice(2, 4), HEAVY)):
        want = engine_metrics("smc", 2, 1.0, gains=fixed._asdict(), Mp=masses[sel], disturbance=0.5,
                              disturbance_start=0.2)
        for c in hr.METRICS:
            np.testing.assert_array_equal(got[c][sel], want[c], err_msg=c)


def test_schedule_matches_the_reference_under_the_envelope():
    """Masses below, inside and above the blend, and the same with a reading 1.5x (the blend at
    two thirds of the mass), under the envelope (+0.5 deg bias, one period of delay, 5 N m) with
    noise on every channel and the pulse: the engine equals the reference to RTOL_NOISE."""
    masses = np.asarray([3.0, 10.0, 14.0, 20.0, 30.0, 14.0, 20.0])
    reading = np.asarray([1.0, 1.0, 1.0, 1.0, 1.0, 1.5, 1.5])
    n = len(masses)
    base = {k: np.asarray(v) for k, v in schedule()._asdict().items()}
    gains = dict(base, reading=reading)
    hw = tj.Hardware(torque_limit=5.0, delay_steps=1.0, bias=tj.Channels(theta=math.radians(0.5)),
                     noise=tj.Channels(**NOISE))
    pulse = dict(disturbance=0.5, disturbance_start=1.0, disturbance_duration=0.5)
    got = engine_metrics("smc-scheduled", n, T, gains=gains, hardware=hw, noise_seed=SEED, Mp=masses, **pulse)
    want = hr.simulate("smc-scheduled", gains=gains, Mp=masses, T=T, seed=SEED, torque_limit=5.0, delay=1,
                       bias={"theta": math.radians(0.5)}, noise=NOISE, **pulse)
    for c in hr.METRICS:
        if np.asarray(want[c]).dtype == bool:
            np.testing.assert_array_equal(np.asarray(got[c]).astype(bool), want[c], err_msg=c)
        else:
            np.testing.assert_allclose(np.asarray(got[c], float), want[c], rtol=RTOL_NOISE, atol=ATOL, err_msg=c)
    # the schedule matters: the light and the heavy end differ by far more than the tolerance,
    # and the reading moves the samples inside the blend
    light = hr.simulate("smc", gains={k: np.asarray(v) for k, v in LIGHT._asdict().items()}, Mp=14.0, T=T,
                        seed=SEED, sample=2, torque_limit=5.0, delay=1, bias={"theta": math.radians(0.5)},
                        noise=NOISE, **pulse)
    assert abs(light["rms_c_theta_Nm"][0] - want["rms_c_theta_Nm"][2]) > 1e-3 * want["rms_c_theta_Nm"][2]
    assert abs(want["rms_c_theta_Nm"][2] - want["rms_c_theta_Nm"][5]) > 1e-3 * want["rms_c_theta_Nm"][2]


def test_gains_file_round_trip_and_bad_schedules(tmp_path):
    """A schedule saved as a gains file loads back; reversed or non-positive anchors, a
    non-positive reading and a wrong shape are one-line errors naming the file."""
    p = tmp_path / "s.json"
    p.write_text(json.dumps({"controller": "smc-scheduled", "name": "s", "gains": gains_to_dict(schedule(1.2))}))
    name, g = load_gains(p, "smc-scheduled")
    assert name == "s" and float(g.reading) == pytest.approx(1.2)
    np.testing.assert_array_equal(np.asarray(g.c), np.asarray(schedule().c))
    for bad, msg in (({"anchors": [20.0, 10.0]}, "anchors"), ({"anchors": [0.0, 10.0]}, "anchors"),
                     ({"reading": 0.0}, "reading"), ({"c": [1.0, 2.0, 3.0]}, "shape")):
        p.write_text(json.dumps({"controller": "smc-scheduled", "gains": bad}))
        with pytest.raises(ValueError, match=msg):
            load_gains(p, "smc-scheduled")
    # an smc file is not a schedule's, nor the reverse
    p.write_text(json.dumps({"controller": "smc", "gains": {}}))
    with pytest.raises(ValueError, match="is for controller"):
        load_gains(p, "smc-scheduled")
    assert float(SMC_SCHEDULED.default_gains().anchors[0]) == 10.0


def _fake_steps(monkeypatch, falls_at):
    """``first_fall``'s mass step replaced by a verdict of the mass alone: ``falls_at(m)``."""
    def step(plan, mass, search, corners, valuation=None, *, corner_memo=None):
        f = bool(falls_at(mass))
        return ff.MassStep(float(mass), f, -1.0 if f else 1.0, {}, "corner", 0, 0.0, None, 1, 0.0)

    monkeypatch.setattr(ff, "mass_step", step)
    monkeypatch.setattr(ff, "corner_points", lambda plan, limit, seed: ([], 1))


def _plan():
    return tj.plan_sweep("smc-scheduled", sim=tj.SimOptions(T=0.1),
                         space=tj.Space(hardware=tj.Hardware(torque_limit=tj.Uniform(4.0, 6.0))))


def test_scan_finds_a_fall_that_bisection_steps_over(monkeypatch):
    """A verdict that falls in a window (20-30 kg) and above 80 kg: bisection alone steps over
    the window and reports about 80 kg; a scan through the window reports its lower edge, each
    mass computed once, and the scan's masses are in the record."""
    _fake_steps(monkeypatch, lambda m: 20.0 <= m <= 30.0 or m >= 80.0)
    plain = ff.first_fall(_plan(), (0.5, 100.0), tol=0.5)
    assert plain.first_falling_mass_kg == pytest.approx(80.0, abs=0.5)
    r = ff.first_fall(_plan(), (0.5, 100.0), tol=0.5, scan=(30.0, 10.0, 25.0, 40.0))
    assert 20.0 <= r.first_falling_mass_kg <= 20.5 and 19.5 <= r.last_safe_mass_kg < 20.0
    masses = [s.Mp_kg for s in r.steps]
    assert masses[:2] == [10.0, 25.0] and 40.0 not in masses  # the scan stops at its first fall
    assert len(set(masses)) == len(masses) and r.simulations == len(masses)
    assert r.scanned == (10.0, 25.0, 30.0, 40.0) and r.to_json()["scanned"] == [10.0, 25.0, 30.0, 40.0]
    assert "scanned first" in r.statement
    # where no scanned mass falls, the bisection runs above the last one (and steps over the window)
    r = ff.first_fall(_plan(), (0.5, 100.0), tol=0.5, scan=(10.0, 15.0))
    assert r.first_falling_mass_kg == pytest.approx(80.0, abs=0.5)
    assert min(s.Mp_kg for s in r.steps[2:]) > 15.0
    with pytest.raises(ValueError, match="outside the mass range"):
        ff.first_fall(_plan(), (0.5, 100.0), scan=(150.0,))
    with pytest.raises(ValueError, match="outside the mass range"):
        tj.verify_design(_plan(), (0.5, 100.0), options=tj.VerifyOptions(scan=(0.1,)))


def test_gradient_reaches_both_sets_inside_the_blend():
    """At a mass inside the blend the cost's gradient with respect to ``c`` has a part for each
    set, in the ratio of the blend's weights (the output reads ``(1 - w) g_light + w g_heavy``:
    d/dg_light = (1 - w) d/dg, d/dg_heavy = w d/dg), and equals central differences
    (h = 1e-6 on a smooth 1 s run: truncation ~h^2, round-off ~1e-16 / h; rtol 1e-5)."""
    import jax

    mass = 12.0
    g0 = schedule()
    w = float(blend_weight(g0, jnp.asarray(mass)))
    assert 0.1 < w < 0.9

    def cost(c):
        m, _ = tj.simulate(tj.get_controller("smc-scheduled"), g0._replace(c=c), tj.PlantParams(Mp=mass), T=1.0)
        return m.ise_m2_s

    grad = np.asarray(jax.grad(cost)(g0.c))
    np.testing.assert_allclose(grad[1] * (1 - w), grad[0] * w, rtol=1e-9, atol=1e-15)
    assert np.all(np.abs(grad[:, 0]) > 0)
    h = 1e-6
    for i, j in ((0, 0), (1, 1)):
        e = jnp.zeros_like(g0.c).at[i, j].set(h)
        fd = (float(cost(g0.c + e)) - float(cost(g0.c - e))) / (2 * h)
        assert grad[i, j] == pytest.approx(fd, rel=1e-5, abs=1e-12)
