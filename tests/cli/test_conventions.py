"""Conventions of the command line and the package (issue 13, part 8): ``--help`` lists the
choices of every enumerated option; library messages are ``logging`` records that the command
line prints as ``twsbr: ...`` and ``--quiet`` silences; importing the package configures no
logging; the XLA options of ``configure_cpu`` are CPU-only and work under ``JAX_PLATFORMS=cpu``;
the packaging metadata.

Covers: twsbr_jax.cli.bench, twsbr_jax.cli.common, twsbr_jax.cli.messages, twsbr_jax.cli.paper,
    twsbr_jax.cli.sweep, twsbr_jax.model.params, twsbr_jax.runtime.config, twsbr_jax.study.lowering
"""

import logging
import os
import re
import subprocess
import sys
import tomllib

import pytest
from helpers import ROOT, fault_injected

from twsbr_jax.cli import build_parser, main
from twsbr_jax.cli.common import progress
from twsbr_jax.cli.messages import cli_logging
from twsbr_jax.control import CONTROLLERS
from twsbr_jax.control.design import LQR_OPTIONS
from twsbr_jax.core.validate import DTYPES
from twsbr_jax.model.hardware import CHANNELS
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.plant import PLANTS
from twsbr_jax.model.reference import PATHS
from twsbr_jax.runtime import config as _config
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.study.sweep import gain_axis_names
from twsbr_jax.tuning.parametrisation import TUNABLE


def _help(capsys, monkeypatch, *argv) -> str:
    monkeypatch.setenv("COLUMNS", "2000")  # no wrapping: a name is never split at its hyphen
    capsys.readouterr()
    assert main([*argv, "--help"]) == 0
    return capsys.readouterr().out


def _helps(command) -> dict:
    """``{option: help text}`` of a subcommand, as ``--help`` prints them."""
    options = build_parser().commands.declared[command].options.values()
    return {s: o.help or "" for o in options for s in o.flags}


def _gain_axis_words(controller):
    """The names ``--gain`` takes, as the help writes them (``c1..c3`` for a vector field)."""
    fields = {}
    for field, index in gain_axis_names(CONTROLLERS[controller]).values():
        fields[field] = 0 if index is None else max(fields.get(field, 0), index + 1)
    if controller == "lqr":
        return ["k_scale"]
    return [f if n == 0 else f"{f}1..{f}{n}" for f, n in fields.items()]


@pytest.mark.parametrize("command", ["sweep", "map", "tune", "paper", "bench"])
def test_help_lists_the_choices(command, capsys, monkeypatch):
    text = " ".join(_help(capsys, monkeypatch, command).split())
    helps = _helps(command)
    common = {"--dtype": list(DTYPES), "--plant": list(PLANTS)}
    uncertainty = {
        "--param": list(PlantParams._fields), "--model": list(PlantParams._fields),
        "--sensor-noise": list(CHANNELS), "--sensor-bias": list(CHANNELS),
        "--sensor-quantum": list(CHANNELS), "--reference": list(PATHS),
        "--reference-param": [w for cls in PATHS.values() for w in cls._fields] + list(PATHS),
    }
    expect = dict(common)
    if command in ("sweep", "map"):
        expect["--controller"] = list(CONTROLLERS)
        expect["--gains"] = ["paper", "search", "pid", *LQR_OPTIONS, "lqr"]
        expect["--gain"] = [w for c in ("lqr", "smc", "pid") for w in _gain_axis_words(c)]
    if command == "map":
        expect["--metric"] = [m for m in METRIC_NAMES if m != "fell"]
    if command == "tune":
        expect["--controller"] = list(CONTROLLERS)
        expect["--init"] = ["paper", "search"]
        expect["--fields"] = [f for fields in TUNABLE.values() for f in fields]
        expect["--schedule"] = ["constant", "cosine"]
        expect["--grad"] = ["forward", "reverse"]
        expect["--objective"] = ["mean", "cvar:ALPHA"]
    if command == "bench":
        expect["--controller"] = ["lqr", "smc", "pid"]  # the three it times
        for flag in ("--json", "--hardware", "--baselines", "--repeat", "--devices"):
            assert helps[flag] and flag in text
    else:
        expect.update(uncertainty)
    for option, words in expect.items():
        line = helps[option]
        missing = [w for w in words if w not in re.findall(r"[\w.:-]+", line)]
        assert not missing, (option, missing, line)
        assert " ".join(line.split()) in text  # and --help prints it
    assert "-q, --quiet" in text


def test_top_level_help_has_quiet_and_the_subcommands(capsys, monkeypatch):
    text = _help(capsys, monkeypatch)
    assert "-q, --quiet" in text
    for command in ("paper", "sweep", "map", "tune", "bench"):
        assert command in text


@pytest.mark.parametrize("argv,quiet", [
    (["bench"], False), (["--quiet", "bench"], True), (["-q", "bench"], True),
    (["bench", "--quiet"], True), (["bench", "-q"], True), (["-q", "bench", "-q"], True),
])
def test_quiet_before_or_after_the_subcommand(argv, quiet):
    assert build_parser().parse_args(argv).quiet is quiet


def test_import_configures_no_logging():
    """A fresh interpreter: the package adds a NullHandler to its logger and nothing else, and a
    record of the library is printed nowhere unless the application asks (no lastResort)."""
    code = """
import logging, sys
import twsbr_jax
lg = logging.getLogger("twsbr_jax")
assert [type(h).__name__ for h in lg.handlers] == ["NullHandler"], lg.handlers
assert lg.level == logging.NOTSET and lg.propagate
assert logging.getLogger().handlers == []
logging.getLogger("twsbr_jax.io.store").warning("must not be printed")
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok" and r.stderr == ""


def test_cli_handler_levels_and_quiet(capsys):
    lg = logging.getLogger("twsbr_jax.io.store")
    before = (list(logging.getLogger("twsbr_jax").handlers), logging.getLogger("twsbr_jax").level)
    capsys.readouterr()
    with cli_logging(quiet=False):
        lg.info("a note")
        lg.warning("a warning")
        lg.debug("a debug record")
    assert capsys.readouterr().err.splitlines() == ["twsbr: a note", "twsbr: a warning"]
    with cli_logging(quiet=True):
        lg.info("a note")
        lg.warning("a warning")
    assert capsys.readouterr().err.splitlines() == ["twsbr: a warning"]
    lg.warning("after the command line")  # its handler is gone again
    assert capsys.readouterr().err == ""
    after = (list(logging.getLogger("twsbr_jax").handlers), logging.getLogger("twsbr_jax").level)
    assert after == before


def test_progress_bars_only_on_a_terminal_and_not_quiet(monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    assert progress()
    with cli_logging(quiet=True):
        assert not progress()
    assert progress()
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)
    assert not progress()


_SWEEP = ["sweep", "--controller", "lqr", "--mp", "2:4:4", "--T", "0.01", "--chunk", "2"]


@pytest.mark.parametrize("quiet", [[], ["--quiet"]], ids=["notes", "quiet"])
def test_quiet_suppresses_the_librarys_notes(quiet, tmp_path, capsys):
    """A sweep that failed on its second chunk (the fault plugin's full disk) resumes: the
    library's note "resuming ..." is printed as `twsbr: ...`, or not under --quiet; the result
    line stays either way."""
    out = tmp_path / "s.csv"
    with fault_injected("enospc:1"):
        assert main([*_SWEEP, "--out", str(out)]) == 1
    capsys.readouterr()
    assert main([*quiet, *_SWEEP, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    note = f"twsbr: resuming {out}: 1/2 chunks on disk"
    assert (note in err.splitlines()) is not bool(quiet), err
    assert f"twsbr sweep: 4 samples, 0 fell -> {out}" in err


def test_cpu_options_are_cpu_only():
    """What configure_cpu adds to XLA_FLAGS touches only the CPU client (XLA:CPU flags and
    options, the host platform's device count), so a GPU backend compiles as it would without."""
    flags = _config.xla_flags_with_options("", devices=3).split()
    assert "--xla_force_host_platform_device_count=3" in flags
    for f in flags:
        name, _, value = f.lstrip("-").partition("=")
        if name == "xla_backend_extra_options":
            assert all(o.startswith("xla_cpu_") for o in value.split(","))
        else:
            assert name.startswith("xla_cpu_") or name == "xla_force_host_platform_device_count"


def test_configure_cpu_under_jax_platforms_cpu():
    code = """
import os, jax, jax.numpy as jnp
import twsbr_jax as tj
tj.configure_cpu(devices=3)
jax.config.update("jax_enable_x64", True)
assert "xla_cpu_prefer_vector_width" in os.environ["XLA_FLAGS"]
assert jax.default_backend() == "cpu" and len(jax.devices()) == 3, jax.devices()
m, _ = tj.simulate(tj.LQR, T=0.01)
print(bool(jnp.isfinite(m.rms_tracking_error_m)))
"""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "True"


def test_packaging_metadata():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["license"] == "MIT" and (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert "twsbr_jax developers" in (ROOT / "LICENSE").read_text()
    extras = meta["optional-dependencies"]
    assert any(d.startswith("control") for d in extras["control"])
    assert any(d.startswith("control") for d in extras["test"])  # CI runs tests/analysis/test_interop.py
    assert any(d.startswith("jax[cuda12]") for d in extras["gpu"])
    assert "Typing :: Typed" in meta["classifiers"] and meta["urls"]["Source"]
    assert (ROOT / "twsbr_jax" / "py.typed").exists()


def test_cli_configures_the_process_before_anything_starts_jax(tmp_path):
    """``twsbr`` sets the host device count and the XLA:CPU options before its parser (whose help
    texts read the library's tables) can start JAX: a fresh ``twsbr sweep`` runs configured."""
    script = ("import sys, jax; from twsbr_jax.cli import main; "
              f"s = main(['sweep', '--controller', 'lqr', '--mp', '3', '--T', '0.01', '--out', "
              f"{str(tmp_path / 'a.csv')!r}]); "
              "print(jax.local_device_count(), jax.config.jax_enable_x64); sys.exit(s)")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "JAX had started" not in r.stderr, r.stderr
    assert r.stdout.split() == [str(os.cpu_count() or 1), "True"]
