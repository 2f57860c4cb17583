"""The worst-case first falling mass under a box (twsbr_jax.analysis.first_fall, `twsbr
first-fall`): on a short horizon and a small box the bisection's verdict agrees with direct
sweeps, the corners are tried, the quantile over realisations decides, bad input is refused.

Covers: twsbr_jax.analysis.first_fall, twsbr_jax.cli.first_fall
"""

import dataclasses
import json

import numpy as np
import pytest

import twsbr_jax as tj
from twsbr_jax.analysis import first_fall as ff
from twsbr_jax.cli import main
from twsbr_jax.study.axes import Uniform

T = 3.0
# LQR (Table 2) under a torque limit of 4-6 N m, a tilt bias of either sign and noisy tilt
# sensing: 8 corners; at T = 3 s the first falling mass in 5-60 kg is near 25 kg
HW = tj.Hardware(torque_limit=Uniform(4.0, 6.0), noise=tj.Channels(theta=Uniform(0.0005, 0.002)),
                 bias=tj.Channels(theta=Uniform(-0.0087, 0.0087)))

# the direct sweeps of one point on one device: their slot program compiled once, not once per
# device (a sample's bits do not depend on the devices)
ONE_DEVICE = tj.Execution(devices=1)


def _plan(**space):
    return tj.plan_sweep("lqr", tj.Space(hardware=HW, **space), sim=tj.SimOptions(T=T))


@pytest.fixture(scope="module")
def result():
    return tj.first_fall(_plan(), (5.0, 60.0), tol=8.0, search=ff.default_search(128))


def _value(plan, mass, point, q=0.5):
    return ff.quantile_value(tj.sweep(ff.point_plan(plan, mass, point), execution=ONE_DEVICE), q)


def test_the_verdict_brackets_the_first_falling_mass(result):
    r, plan = result, _plan()
    assert r.first_falling_mass_kg is not None and r.last_safe_mass_kg is not None
    assert 0 < r.first_falling_mass_kg - r.last_safe_mass_kg <= 8.0
    assert r.at_first.Mp_kg == r.first_falling_mass_kg and r.last_safe.Mp_kg == r.last_safe_mass_kg
    # a direct sweep of the worst point at the first falling mass falls (its median over the 16
    # realisations), the last safe mass's worst point and every corner there do not
    assert _value(plan, r.first_falling_mass_kg, r.at_first.point) < 0
    assert _value(plan, r.last_safe_mass_kg, r.last_safe.point) >= 0
    corners, total = ff.corner_points(plan)
    assert total == len(corners) == 8
    assert min(_value(plan, r.last_safe_mass_kg, c) for c in corners) >= 0
    # every step is recorded with its simulations; the JSON record is plain data
    assert [s.Mp_kg for s in r.steps][:2] == [60.0, 5.0]
    assert r.simulations == sum(s.simulations for s in r.steps) > 0
    rec = json.loads(json.dumps(r.to_json(), allow_nan=False))
    assert rec["first_falling_mass_kg"] == r.first_falling_mass_kg and len(rec["steps"]) == len(r.steps)


def test_every_corner_is_tried_at_a_safe_mass(result):
    safe = [s for s in result.steps if not s.falls]
    assert safe and all(s.corners == 8 and s.search_robustness is not None for s in safe)
    assert all(s.simulations == 8 * 16 + 128 for s in safe)  # corners, then the search's budget
    falling = [s for s in result.steps if s.falls]
    assert all(s.search_robustness is None for s in falling if s.found_by == "corner")


def test_corners_are_capped_and_drawn_distinct():
    pts, total = ff.corner_points(_plan(), limit=5, seed=3)
    assert total == 8 and len(pts) == 5
    assert len({tuple(sorted(p.items())) for p in pts}) == 5
    assert all(p["torque_limit_Nm"] in (4.0, 6.0) and p["bias_theta_rad"] in (-0.0087, 0.0087) for p in pts)
    assert ff.corner_points(_plan(), limit=5, seed=3) == (pts, total)  # deterministic


def test_the_quantile_over_realisations_decides(result):
    """A corner's value is the q-quantile of its robustness over the R realisations' rows: at a
    mass near the edge the minimum (q = 0) and the median differ, and each step uses its q."""
    plan, mass = _plan(), result.first_falling_mass_kg
    corners, _ = ff.corner_points(plan)
    worst = {}
    for q in (0.0, 0.5):
        search = dataclasses.replace(ff.default_search(16), quantile=q, stop_at_violation=False)
        step = ff.mass_step(plan, mass, search, corners[:2])
        values = [_value(plan, mass, c, q) for c in corners[:2]]
        assert step.corners == 2 and step.corner_robustness == pytest.approx(min(values), abs=1e-12)
        worst[q] = step.corner_robustness
        rows = tj.sweep(ff.point_plan(plan, mass, corners[0]), execution=ONE_DEVICE)
        r = rows["robustness"].to_numpy()
        assert len(r) == 16 and ff.quantile_value(rows, q) == pytest.approx(np.quantile(r, q))
    assert worst[0.0] < worst[0.5]  # the noise realisations differ: the minimum is below the median


def test_bisection_of_a_predicate():
    first, _, last, _, steps = ff.bisect_mass(lambda m: (m >= 37.3, m), 0.5, 100.0, 0.25)
    assert 0 < first - 37.3 <= 0.25 and first - last <= 0.25 and last < 37.3
    assert [s[0] for s in steps[:2]] == [100.0, 0.5]
    assert ff.bisect_mass(lambda m: (False, None), 1.0, 2.0, 0.1)[0] is None
    first, _, last, _, _ = ff.bisect_mass(lambda m: (True, None), 1.0, 2.0, 0.1)
    assert first == 1.0 and last is None


@pytest.mark.parametrize("kwargs, message", [
    (dict(mass_range=(60.0, 5.0)), "empty or reversed"),
    (dict(mass_range=(5.0, 5.0)), "empty or reversed"),
    (dict(mass_range=(-1.0, 5.0)), "positive"),
    (dict(tol=0.0), "must be positive"),
    (dict(corners=0), "corners"),
    (dict(search=tj.Search(method="gradient", realisations=4, quantile=0.5)), "gradient"),
])
def test_bad_input_is_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        tj.first_fall(_plan(), **{"mass_range": (5.0, 60.0), **kwargs})


def test_a_mass_axis_in_the_box_is_refused():
    plan = _plan(plant=tj.PlantParams(Mp=Uniform(3.0, 40.0)))
    with pytest.raises(ValueError, match="do not give it as an axis"):
        tj.first_fall(plan, (5.0, 60.0))
    with pytest.raises(ValueError, match="budget"):
        tj.Search(budget=0)


BOX = ["first-fall", "--controller", "lqr", "--T", "3", "--torque-limit", "uniform:4:6",
       "--sensor-bias", "theta=uniform:-0.0087:0.0087", "--sensor-noise", "theta=uniform:0.0005:0.002"]


@pytest.mark.parametrize("extra, message", [
    (["--mass", "60:5"], "empty or reversed"),
    (["--mass", "5"], "--mass must be LO:HI"),
    (["--mass", "a:5"], "--mass"),
    (["--mp", "uniform:3:40"], "not --mp"),
    (["--budget", "0"], "budget"),
    (["--mass-tol", "0"], "positive"),
    (["--quantile", "1.5"], "quantile"),
    (["--method", "gradient"], "cem or random"),
    (["--scan", "10,200"], "outside the mass range"),
    (["--scan", "10,x"], "--scan"),
])
def test_cli_bad_input_one_line_exit_2(extra, message, capsys):
    assert main([*BOX, *extra]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("twsbr: error:") and message in err[0], err


def test_cli_writes_the_record_and_replayable_points(tmp_path, capsys):
    out = tmp_path / "ff"
    assert main([*BOX, "--mass", "5:60", "--mass-tol", "16", "--budget", "64", "--json",
                 "--out", str(out)]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec["first_falling_mass_kg"] is not None and rec["last_safe_mass_kg"] is not None
    assert rec["at_first"]["replay_robustness"] < 0 <= rec["last_safe"]["replay_robustness"]
    assert json.loads((out / "first_fall.json").read_text())["steps"] == rec["steps"]
    assert main(["replay", str(out / "at_first.csv"), "--sample", "0"]) == 0


@pytest.mark.parametrize("key, value", [("mass", '"60:5"'), ("mass-tol", "-1"), ("corners", "0")])
def test_a_study_files_bad_value_is_reported_on_its_own_line(key, value, tmp_path, capsys):
    # The job's other keys come first, so an error reported on the job's first line (the
    # controller's) would name the wrong key.
    f = tmp_path / "s.toml"
    f.write_text(f'[first-fall.a]\ncontroller = "lqr"\nT = 3\n{key} = {value}\n')
    assert main(["run", str(f)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and f"s.toml:4: [first-fall.a] {key}:" in err[0], err
