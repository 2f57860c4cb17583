"""The typed library API: axis objects, the sample space of the model's pytrees, the plan and its
JSON, the same rows as the command line, and the width of the public signatures.

Covers: twsbr_jax.cli.sweep, twsbr_jax.control.lqr, twsbr_jax.control.pid, twsbr_jax.control.smc,
    twsbr_jax.io.store, twsbr_jax.model.hardware, twsbr_jax.model.kinematic, twsbr_jax.model.params,
    twsbr_jax.sim.rollout, twsbr_jax.study.axes, twsbr_jax.study.lowering, twsbr_jax.study.maps,
    twsbr_jax.study.plan, twsbr_jax.study.planning, twsbr_jax.study.sweep
"""

from __future__ import annotations

import inspect
import json

import numpy as np
import pandas as pd
import pytest
from helpers import run_twsbr, twsbr_here

import twsbr_jax as tj
from twsbr_jax.model.kinematic import KinematicGains
from twsbr_jax.study import axes
from twsbr_jax.study.axes import Grid, LogUniform, Normal, Uniform, Values


@pytest.mark.parametrize("make, needle", [
    (lambda: Grid(1.0, 1.0, 3), "needs lo < hi"),
    (lambda: Grid(0.0, 1.0, 0), "n must be a whole number >= 1"),
    (lambda: Grid(0.0, 1.0, 2.5), "n must be a whole number >= 1"),
    (lambda: Grid(0.0, float("inf"), 2), "hi must be finite"),
    (lambda: Values(), "at least one value"),
    (lambda: Values(1.0, float("nan")), "must be finite"),
    (lambda: Values("1"), "must be a number"),
    (lambda: Uniform(2.0, 1.0), "needs lo < hi"),
    (lambda: LogUniform(0.0, 1.0), "needs 0 < lo < hi"),
    (lambda: Normal(0.0, -1.0), "needs std >= 0"),
])
def test_axes_are_checked_when_built(make, needle):
    with pytest.raises(ValueError, match=needle):
        make()


@pytest.mark.parametrize("text, axis", [
    ("3", Values(3.0)), ("0,0.5", Values(0.0, 0.5)), ("-0.5:0.5:3", Grid(-0.5, 0.5, 3)),
    ("uniform:-1:1", Uniform(-1.0, 1.0)), ("loguniform:0.5:100", LogUniform(0.5, 100.0)),
    ("normal:-0.01:0.005", Normal(-0.01, 0.005)),
])
def test_text_grammar_reads_into_axis_objects_and_back(text, axis):
    assert axes.parse_axis("x", text) == axis
    assert axes.parse_axis("x", axis.text()) == axis
    assert axes.axis_from_json(json.loads(json.dumps(axis.to_json()))) == axis


def test_draws_depend_on_seed_column_and_sample_index_only():
    # a sample's value is the same whichever samples are drawn with it, and differs by column
    ax = Uniform(0.0, 1.0)
    whole = axes.draw(ax, 7, "R_m", np.arange(100))
    part = axes.draw(ax, 7, "R_m", np.arange(40, 60))
    np.testing.assert_array_equal(whole[40:60], part)
    assert not np.array_equal(whole, axes.draw(ax, 7, "L_m", np.arange(100)))
    assert not np.array_equal(whole, axes.draw(ax, 8, "R_m", np.arange(100)))
    assert 0.0 <= whole.min() and whole.max() < 1.0


def _space(**over):
    kw = dict(
        plant=tj.PlantParams(Mp=Grid(2.0, 8.0, 3), d=Uniform(0.42, 0.48)),
        scenario=tj.Scenario(disturbance=Values(0.0, 0.4), theta0=Values(-0.05, 0.05)),
        hardware=tj.Hardware(torque_limit=6.0, noise=tj.Channels(theta=2e-3)),
        gains={"k_scale": Grid(0.8, 1.2, 2)},
    )
    kw.update(over)
    return tj.Space(**kw)


def test_plan_round_trips_through_json():
    plan = tj.plan_sweep(tj.LQR, _space(), gains="paper", samples=2, seed=4,
                         sim=tj.SimOptions(T=0.1, dtype="float32"))
    again = tj.SweepPlan.from_json(plan.to_json())
    assert again == plan and again.to_json() == plan.to_json()
    assert tj.plan_sweep(tj.LQR, _space(), samples=3, seed=4, sim=tj.SimOptions(T=0.1)) != plan
    # gain values given as a pytree round-trip as values
    g = tj.SMC.default_gains()._replace(eta=np.asarray([5.0, 6.0, 7.0]))
    smc = tj.plan_sweep(tj.SMC, tj.Space(gains={"c1": Values(1.0, 2.0)}), gains=g, sim=tj.SimOptions(T=0.1))
    assert tj.SweepPlan.from_json(smc.to_json()) == smc


def test_user_controller_is_recorded_by_name_and_passed_back():
    mine = tj.LQR._replace(name="mine")
    plan = tj.plan_sweep(mine, tj.Space(), sim=tj.SimOptions(T=0.1))
    with pytest.raises(ValueError, match="user's own Controller object"):
        tj.SweepPlan.from_json(plan.to_json())
    assert tj.SweepPlan.from_json(plan.to_json(), controller=mine) == plan


@pytest.mark.parametrize("make, needle", [
    (lambda: tj.Space(scenario=tj.Scenario(theta_fall=Grid(1.0, 1.5, 2))), "scenario.theta_fall: an axis"),
    (lambda: tj.Space(scenario=tj.Scenario(divergence_bound=Values(1e5, 1e6))),
     "scenario.divergence_bound: an axis"),
    (lambda: tj.Space(scenario=tj.Scenario(kinematic=KinematicGains(kx=Values(1.0, 2.0)))),
     "scenario.kinematic.kx: an axis"),
    (lambda: tj.Space(hardware=tj.Hardware(noise_key=np.ones(2, np.uint32))), "noise_key"),
    (lambda: tj.Space(scenario=tj.Scenario(hardware=tj.Hardware(torque_limit=5.0)),
                      hardware=tj.Hardware(delay_steps=1.0)), "the hardware is given twice"),
    (lambda: tj.Space(plant=tj.PlantParams(R="0.1")), "plant.R: expected a number or an axis"),
    (lambda: tj.Space(gains={"c1": "1:2:3"}), "expected a number or an axis"),
])
def test_space_refuses_what_has_no_column(make, needle):
    with pytest.raises(ValueError, match=needle):
        make()


@pytest.mark.parametrize("kw, needle", [
    (dict(space=tj.Space(gains={"zeta": Values(1.0)})), "unknown gain axis zeta"),
    (dict(space=tj.Space(plant=tj.PlantParams(Mp=Grid(-1.0, 2.0, 3)))), "mp: values must be > 0"),
    (dict(space=tj.Space(hardware=tj.Hardware(delay_steps=Values(0.5)))), "whole number of periods"),
    (dict(gains="nonesuch"), "no gain set 'nonesuch'"),
    (dict(gains=tj.PID.default_gains()), "must be a gain-set name, a gains file or a LQRGains"),
    (dict(samples=0), "samples must be at least 1"),
])
def test_plan_sweep_checks_before_anything_is_compiled(kw, needle):
    kw = dict(dict(space=tj.Space(), sim=tj.SimOptions(T=0.1)), **kw)
    with pytest.raises(ValueError, match=needle):
        tj.plan_sweep(tj.LQR, kw.pop("space"), **kw)


def test_library_rows_equal_the_command_lines(tmp_path):
    """The same space through the typed API and through ``twsbr sweep`` (two processes, both
    configured as the CLI configures itself): the same CSV bytes."""
    script = tmp_path / "lib.py"
    script.write_text(f"""
import twsbr_jax as tj
tj.configure_cpu()
import jax
jax.config.update("jax_enable_x64", True)
from twsbr_jax.study.axes import Grid, Uniform, Values
space = tj.Space(
    plant=tj.PlantParams(Mp=Grid(2.0, 8.0, 3), d=Uniform(0.42, 0.48)),
    scenario=tj.Scenario(disturbance=Values(0.0, 0.4), theta0=Grid(-0.05, 0.05, 2)),
    hardware=tj.Hardware(torque_limit=6.0, noise=tj.Channels(theta=2e-3)),
    gains={{"k_scale": Grid(0.8, 1.2, 2)}},
)
plan = tj.plan_sweep(tj.LQR, space, gains="paper", samples=2, seed=3, sim=tj.SimOptions(T=0.3))
tj.sweep(plan, out={str(tmp_path / "lib.csv")!r}, execution=tj.Execution(chunk=16))
""")
    import subprocess
    import sys

    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    r = run_twsbr(["sweep", "--controller", "lqr", "--mp", "2:8:3", "--param", "d=uniform:0.42:0.48",
                   "--disturbance", "0,0.4", "--theta0", "-0.05:0.05:2", "--torque-limit", "6",
                   "--sensor-noise", "theta=2e-3", "--gain", "k_scale=0.8:1.2:2", "--samples", "2",
                   "--seed", "3", "--T", "0.3", "--chunk", "16", "--out", str(tmp_path / "cli.csv")])
    assert r.returncode == 0, r.stderr
    lib = pd.read_csv(tmp_path / "lib.csv")
    assert len(lib) == 3 * 2 * 2 * 2 * 2 and lib["d_m"].nunique() == len(lib)
    assert (tmp_path / "lib.csv").read_bytes() == (tmp_path / "cli.csv").read_bytes()


def test_finished_output_is_never_overwritten_by_accident(tmp_path):
    out = tmp_path / "x.csv"  # every run in this process (cli.main): the test is about the file
    # the two plans are the sweeps of test_robustness_map_is_a_library_function_the_cli_calls
    # (the LQR's) and of test_a_plan_is_lowered_once_and_its_controller_resolved_once (the PID's):
    # their compiled programs
    plan = ["sweep", "--controller", "lqr", "--mp", "2:80:4", "--disturbance", "0,0.5", "--T", "0.3",
            "--out", str(out)]
    another = ["sweep", "--controller", "pid", "--gains", "search", "--mp", "2:4:2", "--gain", "kp1=uniform:0.9:1.1",
               "--samples", "2", "--T", "0.05", "--chunk", "4", "--out", str(out)]
    assert twsbr_here(plan).returncode == 0
    first, stamp = out.read_bytes(), out.stat().st_mtime_ns
    again = twsbr_here(plan)  # the same plan: complete, nothing rewritten
    assert again.returncode == 0 and "is complete" in again.stderr, again.stderr
    assert out.stat().st_mtime_ns == stamp
    other = twsbr_here(another)
    assert other.returncode == 2 and other.stderr.count("\n") == 1, other.stderr
    assert "holds a finished sweep of another plan" in other.stderr and "--fresh" in other.stderr
    assert out.read_bytes() == first
    assert twsbr_here([*another, "--fresh"]).returncode == 0
    assert pd.read_csv(out)["controller"].eq("pid").all()


def test_public_signatures_are_narrow():
    """No public function of the package (its top level and every module but the command line's)
    takes more than 12 parameters."""
    import importlib
    import pkgutil

    wide = {}
    modules = [tj] + [importlib.import_module(m.name) for m in pkgutil.walk_packages(tj.__path__, "twsbr_jax.")
                      if not m.name.startswith("twsbr_jax.cli") and not m.name.endswith("dask_worker")]
    for mod in modules:
        for name, obj in vars(mod).items():
            if name.startswith("_") or not inspect.isfunction(obj) or not obj.__module__.startswith("twsbr_jax"):
                continue
            n = len(inspect.signature(obj).parameters)
            if n > 12:
                wide[f"{obj.__module__}.{name}"] = n
    assert not wide, wide


def test_robustness_map_is_a_library_function_the_cli_calls(tmp_path):
    """``tj.robustness_map`` (data and a Figure) writes what ``twsbr map`` writes, byte for byte."""
    space = tj.Space(plant=tj.PlantParams(Mp=Grid(2.0, 80.0, 4)), scenario=tj.Scenario(disturbance=Values(0.0, 0.5)))
    plan = tj.plan_sweep(tj.LQR, space, sim=tj.SimOptions(T=0.3))
    r = tj.robustness_map(plan, "max_abs_theta_deg", out=tmp_path / "lib")
    assert (r.x, r.y) == ("Mp_kg", "disturbance_Nm") and len(r.table) == 8
    assert r.figure.axes and set(r.summary["controller"]) == {"lqr"}
    cli = twsbr_here(["map", "--controller", "lqr", "--mp", "2:80:4", "--disturbance", "0,0.5", "--T", "0.3",
                      "--metric", "max_abs_theta_deg", "--out", str(tmp_path / "cli")])
    assert cli.returncode == 0, cli.stderr
    for f in r.files:
        if f.suffix == ".csv":
            assert f.read_bytes() == (tmp_path / "cli" / f.name).read_bytes(), f.name
        else:
            assert (tmp_path / "cli" / f.name).is_file()
    with pytest.raises(ValueError, match="unknown metric 'fell'"):
        tj.robustness_map(plan, "fell")
    mem = tj.robustness_map(plan, "rms_tracking_error_m")  # in memory: nothing written
    from twsbr_jax.io.store import to_csv_bytes

    assert mem.files == () and to_csv_bytes(mem.table) == to_csv_bytes(r.table)


def _count_calls(monkeypatch, name: str, func) -> list:
    """Every binding of ``func`` in the package's modules replaced by one that counts its calls."""
    import sys

    calls = []

    def counting(*a, **k):
        calls.append(a)
        return func(*a, **k)

    for mod in list(sys.modules.values()):
        if getattr(mod, "__name__", "").startswith("twsbr_jax") and getattr(mod, name, None) is func:
            monkeypatch.setattr(mod, name, counting)
    return calls


def test_a_plan_is_lowered_once_and_its_controller_resolved_once(monkeypatch):
    """``plan_sweep`` resolves the controller (a built-in name here) and lowers the plan once;
    ``sweep`` takes the resolved objects and the lowered form the plan carries."""
    from twsbr_jax.control import resolve_controller
    from twsbr_jax.study import lowering

    resolved = _count_calls(monkeypatch, "resolve_controller", resolve_controller)
    lowered = _count_calls(monkeypatch, "lower_plan", lowering.lower_plan)
    space = tj.Space(plant=tj.PlantParams(Mp=Grid(2.0, 4.0, 2)), gains={"kp1": Uniform(0.9, 1.1)})
    plan = tj.plan_sweep("pid", space, gains="search", samples=2, sim=tj.SimOptions(T=0.05))
    rows = tj.sweep(plan, execution=tj.Execution(chunk=4))
    assert len(rows) == 4 and (rows["gains"] == "search").all()
    assert len(resolved) == 1 and resolved[0] == ("pid",)
    assert len(lowered) == 1


def test_a_plan_changed_by_replace_is_lowered_again():
    import dataclasses

    plan = tj.plan_sweep(tj.LQR, tj.Space(plant=tj.PlantParams(Mp=Grid(2.0, 4.0, 3))), sim=tj.SimOptions(T=0.1))
    assert plan.lowered is not None and len(plan.lowered.columns["Mp_kg"].points()) == 3
    other = dataclasses.replace(plan, space=tj.Space(plant=tj.PlantParams(Mp=Values(5.0))))
    assert other.lowered is None  # not carried over: another space
    from twsbr_jax.study.lowering import plan_axes

    assert list(plan_axes(other)["Mp_kg"].points()) == [5.0]
    assert tj.SweepPlan.from_json(plan.to_json()) == plan  # the lowered form is no part of the plan


def test_a_space_refuses_a_disturbance_signal_and_encodes_as_before_without_one():
    """A signal of fixed points (``DisturbanceSignal``) is not a leaf of sweeps (a ``SignalAxis``
    is, tests/study/test_signal_axes.py): refused in one line; a space without one encodes as it
    did before ``Scenario.disturbance_signal`` existed."""
    sig = tj.DisturbanceSignal(1.0, 2.0, [0.5, -0.5])
    with pytest.raises(ValueError, match="disturbance_signal") as e:
        tj.Space(scenario=tj.Scenario(disturbance_signal=sig))
    assert "\n" not in str(e.value)
    assert "disturbance_signal" not in tj.Space().to_dict()["scenario"]
