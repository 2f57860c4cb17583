"""Helpers shared by the tests."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import pathlib
import subprocess
import sys

import hardware_reference as hr
import jax
import numpy as np

import twsbr_jax as tj
from twsbr_jax.cli import main as cli_main
from twsbr_jax.model.hardware import noise_keys, program_settings
from twsbr_jax.model.params import Coefficients, PlantParams, paper_coefficients
from twsbr_jax.sim.batching import broadcast_tree, cast_tree

TESTS = pathlib.Path(__file__).resolve().parent  # this folder: helpers, hardware_reference
ROOT = TESTS.parent  # the repository
FAULTS = TESTS / "faults"  # the fault plugin (twsbr_test_faults) and its sitecustomize
if str(FAULTS) not in sys.path:
    sys.path.append(str(FAULTS))
import twsbr_test_faults  # noqa: E402

BASELINES = ROOT / "benchmarks" / "baselines.py"  # the independent LQR baselines (not a package)


def load_baselines(name: str = "twsbr_baselines"):
    """``benchmarks/baselines.py`` as a module (imported from its file, under ``name``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, BASELINES)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def eq5_matrices(k: Coefficients | None = None, p: PlantParams | None = None):
    """``(A, B)`` of eq. 5 built by hand from its coefficients (``k``, or eq. 7's at ``p``):
    ``x = [s, v, theta, theta', phi, phi']``, ``u = [C_theta, C_phi]``. float64 numpy."""
    k = paper_coefficients(PlantParams() if p is None else p) if k is None else k
    A = np.zeros((6, 6))
    A[0, 1] = A[2, 3] = A[4, 5] = 1.0
    A[1, 2], A[3, 2] = float(k.A23), float(k.A43)
    B = np.zeros((6, 2))
    B[1, 0], B[3, 0], B[5, 1] = float(k.B2), float(k.B4), float(k.B6)
    return A, B


def engine_metrics(controller, n, T, *, gains=None, hardware=None, signal=None, noise_seed=None, Mp=None,
                   **scenario) -> dict:
    """The engine's metrics (``tj.simulate_batch``, float64, Table 1's plant) of ``n`` samples of
    ``controller``, as numpy arrays by name (``metrics``: those of the reference simulator,
    ``hardware_reference.METRICS``): ``gains`` ``{field: value}`` over the controller's defaults,
    each value one set or a batch of ``n``; ``hardware`` (default: none); ``signal`` a
    ``tj.DisturbanceSignal`` whose points differ by sample; ``noise_seed``: each sample's sensor
    noise key drawn from it (``noise_keys``); ``Mp``: the samples' body masses (default Table
    1's); ``scenario``: the rest of the ``tj.Scenario``.
    What the reference-simulator comparisons run on the engine side."""
    ctrl = tj.get_controller(controller)
    dtype = np.float64
    batch = ctrl.default_gains() if gains is None else ctrl.default_gains()._replace(
        **{k: np.asarray(v) for k, v in gains.items()})
    hw = hardware or tj.Hardware()
    scen = broadcast_tree(tj.Scenario(hardware=hw, **scenario), n, dtype)
    if signal is not None:
        scen = scen._replace(disturbance_signal=signal)
    if noise_seed is not None:
        scen = scen._replace(hardware=scen.hardware._replace(noise_key=noise_keys(noise_seed, np.arange(n))))
    config = tj.make_config(T, **program_settings(hw))
    params = broadcast_tree(tj.PlantParams(), n, dtype)
    if Mp is not None:
        params = params._replace(Mp=np.broadcast_to(np.asarray(Mp, dtype), (n,)))
    m, _ = tj.simulate_batch(ctrl, config, broadcast_tree(batch, n, dtype, ctrl.default_gains()), params,
                             cast_tree(tj.PlantParams(), dtype), scen)
    m = jax.device_get(m)
    return {c: np.asarray(getattr(m, c)) for c in hr.METRICS}


#: A small sweep of the store and cluster tests: 20 samples in 5 chunks of 4.
SWEEP_ARGS = ["--controller", "lqr", "--mp", "2:20:10", "--disturbance", "0:0.5:2", "--T", "0.3",
              "--chunk", "4"]


def subprocess_env(env_extra=None, fault=None) -> dict:
    """The environment of a test's subprocess: this one's, with no fault unless ``fault`` names
    one (``twsbr_test_faults``), which is then installed in it and in every Python process it
    starts (its Dask workers), and ``env_extra``."""
    env = dict(os.environ)
    env.pop(twsbr_test_faults.ENV, None)
    if fault:
        env[twsbr_test_faults.ENV] = fault
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(FAULTS), env.get("PYTHONPATH")]))
    env.update(env_extra or {})
    return env


def run_python(code, args=(), env_extra=None, fault=None, timeout=600):
    """``python -c CODE ARGS`` in a fresh process (environment: :func:`subprocess_env`), to the end."""
    return subprocess.run([sys.executable, "-c", code, *map(str, args)],
                          env=subprocess_env(env_extra, fault), capture_output=True, text=True,
                          timeout=timeout)


def start_python(code, args=(), env_extra=None, fault=None, **popen) -> subprocess.Popen:
    """``python -c CODE ARGS`` started (a ``Popen`` in text mode, ``popen`` its pipes)."""
    return subprocess.Popen([sys.executable, "-c", code, *map(str, args)],
                            env=subprocess_env(env_extra, fault), text=True, **popen)


def _cli(pre: str) -> str:
    return f"import sys; {pre}from twsbr_jax.cli import main; sys.exit(main(sys.argv[1:]))"


def run_twsbr(args, env_extra=None, pre="", timeout=600, fault=None):
    """``twsbr ARGS`` in a fresh process (no fault point unless ``fault`` names one, see
    :func:`subprocess_env`); ``pre``: Python run before the CLI starts (e.g. to hide a module)."""
    return run_python(_cli(pre), args, env_extra, fault, timeout)


def start_twsbr(args, env_extra=None, pre="", fault=None, **popen) -> subprocess.Popen:
    """``twsbr ARGS`` started, as :func:`run_twsbr` runs it."""
    return start_python(_cli(pre), args, env_extra, fault, **popen)


def twsbr_here(args) -> subprocess.CompletedProcess:
    """``twsbr ARGS`` run in this process (``twsbr_jax.cli.main``, its stdout and stderr
    captured), as :func:`run_twsbr` reports it: for a run whose test is about what it writes or
    refuses, not about its process (a kill, a fault, a fresh interpreter); it shares this
    process's compiled programs instead of importing JAX and compiling again."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli_main([str(a) for a in args])
    return subprocess.CompletedProcess(["twsbr", *map(str, args)], code, out.getvalue(), err.getvalue())


#: ``with fault_injected(SPEC):`` the fault SPEC (``twsbr_test_faults``) in this process
fault_injected = twsbr_test_faults.installed


def leftovers(root: pathlib.Path) -> list[str]:
    """Temporary and lock files anywhere under ``root`` (a finished or failed write leaves none)."""
    return sorted(p.name for p in root.rglob("*") if p.name.endswith((".tmp", ".lock")))


_EXECUTION = ("chunk", "devices", "executor", "max_in_flight", "slots")
_RUN = ("out", "progress", "fresh", "invocation")


def text_plan(controller, **text):
    """A sweep's plan from the command line's texts (``--mp 2:6:3`` is ``mp="2:6:3"``), through
    the CLI's own translation: the tests of the engine's behaviour read as its command lines."""
    from twsbr_jax.study.text import plan_from_text

    return plan_from_text(controller, **text)


def text_sweep(controller, **kw):
    """``twsbr_jax.sweep`` of :func:`text_plan`; ``chunk, devices, executor, max_in_flight`` go to
    its :class:`~twsbr_jax.Execution`, ``out, progress, fresh, invocation`` to ``sweep``."""
    import twsbr_jax as tj

    execution = tj.Execution(**{k: kw.pop(k) for k in _EXECUTION if k in kw})
    run = {k: kw.pop(k) for k in _RUN if k in kw}
    return tj.sweep(text_plan(controller, **kw), execution=execution, **run)


def same(a, b) -> bool:
    """Equal objects, field by field (a gains pytree's arrays compared by value): what a study
    job and its command line build, what a command line and the library build."""
    if type(a) is not type(b):
        return False
    if dataclasses.is_dataclass(a):
        return all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if hasattr(a, "shape"):
        return bool(np.array_equal(a, b))
    return bool(a == b)


def tilt_threshold(plan_of) -> float:
    """The fall threshold theta* [rad] of ``plan_of(theta0_axis, requirements=...)`` (the
    rare-event and certificate tests' closed-form case): bisection by grids of 17 points over
    [0.3, 1] rad (4 rounds: to 1e-5 rad, a relative error of P(fall) below 1e-3 there).
    Robustness falls monotonically to 0 and every larger tilt falls (a fallen sample's robustness
    is its small negative margin at the fall)."""
    lo, hi = 0.3, 1.0
    for _ in range(4):
        grid = np.linspace(lo, hi, 17)
        r = tj.sweep(plan_of(tj.Grid(lo, hi, 17), requirements=("no-fall",)))["robustness"].to_numpy()
        i = int(np.argmax(r < 0))
        assert r[0] > 0 and i > 0 and np.all(r[i:] < 0) and np.all(np.diff(r[:i]) < 0)
        lo, hi = float(grid[i - 1]), float(grid[i])
    return 0.5 * (lo + hi)
