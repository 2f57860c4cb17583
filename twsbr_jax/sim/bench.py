"""Throughput benchmark of the batched closed loop (``twsbr bench``), compile apart from steady
state.

:func:`bench_engine` builds a batch of ``samples`` robots (Table 1 plants whose body mass is spread
over 2-10 kg, Table 2 gains of the chosen controller, the default scenario), shards it over
``devices`` as :func:`~twsbr_jax.sim.sharding.simulate_sharded` does, and measures

* ``compile_s``: tracing, lowering and XLA compilation of :func:`~twsbr_jax.sim.rollout.simulate_batch`
  (``jit(...).lower(...).compile()``), timed on its own;
* ``warmup_s``: the first call of the compiled program (page faults, thread-pool start);
* ``run_s``: the median over ``repeat`` further calls, each ended by ``block_until_ready``
  (``cpu_s_all``: the process CPU time of each, robust to other load on the machine).

``sample_steps_per_s = samples * steps / run_s`` (``steps = round(T / dt)``). Nothing here is a
test: wall-clock figures depend on the machine and on what else runs on it, which is why every
result carries :func:`machine_info`. Brax's ``test_utils.benchmark`` and trajax's benchmark names
(shape in the name) are the models.
"""

from __future__ import annotations

import functools
import os
import platform
import statistics
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.control import get_controller
from twsbr_jax.model.hardware import Channels, Hardware, noise_keys, program_settings
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim import sharding
from twsbr_jax.sim.batching import broadcast_tree, cast_tree
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.rollout import Scenario, make_config, rollout
from twsbr_jax.sim.sharding import local_devices, pad_batch, replicate, shard_batch

MP_RANGE = (2.0, 10.0)  # body masses of the benchmark batch [kg]: all stable under Table 2 LQR


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(devices=None) -> dict:
    """Where a figure was measured: CPU, cores, load, JAX and the devices used."""
    devices = local_devices() if devices is None else devices
    try:
        load = os.getloadavg()[0]
    except OSError:
        load = float("nan")
    try:
        import jaxlib

        jaxlib_version = jaxlib.__version__
    except (ImportError, AttributeError):
        jaxlib_version = None
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "loadavg_1min": load,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib_version,
        "backend": jax.default_backend(),
        "device_kind": devices[0].device_kind,
        "local_devices": len(jax.local_devices()),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def bench_mp(samples: int, dtype=jnp.float64) -> np.ndarray:
    """The batch's body masses: evenly spread over :data:`MP_RANGE` (the baselines get the same)."""
    return np.linspace(*MP_RANGE, samples).astype(np.dtype(dtype))


#: The hardware of ``--hardware`` benchmarks (docs/model.md §12): a torque limit, noise on every
#: channel and one period of delay, all on at once (plausible magnitudes; the cost does not
#: depend on them).
BENCH_HARDWARE = Hardware(torque_limit=5.0, delay_steps=1.0,
                          noise=Channels(0.001, 0.004, 0.01, 0.001, 0.002, 0.004, 0.002, 0.002),
                          bias=Channels(theta=0.0087))


def _batch(controller, samples, dtype, mp, hardware: bool = False):
    gains = broadcast_tree(controller.default_gains(), samples, dtype)
    params = broadcast_tree(PlantParams(), samples, dtype)._replace(Mp=jnp.asarray(mp, dtype))
    scenario = broadcast_tree(Scenario(hardware=BENCH_HARDWARE if hardware else Hardware()),
                              samples, dtype)
    if hardware:
        keys = jnp.asarray(noise_keys(0, np.arange(samples)))
        scenario = scenario._replace(hardware=scenario.hardware._replace(noise_key=keys))
    model = cast_tree(PlantParams(), dtype)
    return gains, params, model, scenario


class Prepared(NamedTuple):
    """A compiled batch program with its inputs on the devices: ``run()`` executes it once and
    blocks until its outputs are ready."""

    run: Callable[[], Any]
    compiled: Any
    config: Any
    controller: Any
    samples: int
    padded_samples: int
    devices: list
    compile_s: float


def prepare_engine(controller: str = "lqr", samples: int = 4096, T: float = 10.0,
                   dt: float = 1e-3, dtype=jnp.float64, devices=None, plant: str = "paper",
                   mp=None, hardware: bool = False) -> Prepared:
    """Build the benchmark batch on ``devices`` (padded and sharded as
    :func:`~twsbr_jax.sim.sharding.simulate_sharded` does) and compile its program, timed."""
    ctrl = get_controller(controller)
    devices = local_devices() if devices is None else list(devices)
    k = len(devices)
    config = make_config(T, dt, plant=plant,
                         **program_settings(BENCH_HARDWARE if hardware else Hardware()))
    mp = bench_mp(samples, dtype) if mp is None else np.asarray(mp)
    g, p, model, s = _batch(ctrl, samples, dtype, mp, hardware)
    g, p, s = (pad_batch(t, samples, k) for t in (g, p, s))
    if k > 1:
        g, p, s = (shard_batch(t, devices) for t in (g, p, s))
        model = replicate(model, devices)
    else:
        g, p, model, s = jax.device_put((g, p, model, s), devices[0])
    jax.block_until_ready((g, p, s, model))

    t0 = time.perf_counter()
    compiled = _program(ctrl, config, devices).lower(g, p, model, s).compile()
    compile_s = time.perf_counter() - t0
    return Prepared(lambda: jax.block_until_ready(compiled(g, p, model, s)), compiled, config,
                    ctrl, samples, int(jax.tree_util.tree_leaves(p)[0].shape[0]), devices,
                    compile_s)


def timed(fn):
    """``(wall_s, cpu_s, result)`` of one call; ``cpu_s`` is this process's CPU time over all its
    threads, a figure that other load on the machine disturbs much less than wall time."""
    t0, c0 = time.perf_counter(), time.process_time()
    res = fn()
    return time.perf_counter() - t0, time.process_time() - c0, res


def bench_engine(controller: str = "lqr", samples: int = 4096, T: float = 10.0, dt: float = 1e-3,
                 dtype=jnp.float64, devices=None, repeat: int = 5, plant: str = "paper",
                 mp=None, hardware: bool = False) -> dict:
    """Compile, warm up and time the batched closed loop; returns a JSON-able dict (see module
    docstring) with the per-sample metrics of the first and last sample for cross-checks."""
    prep = prepare_engine(controller, samples, T, dt, dtype, devices, plant, mp, hardware)
    warmup_s, _, out = timed(prep.run)
    times, cpu = [], []
    for _ in range(repeat):
        w, c, out = timed(prep.run)
        times.append(w)
        cpu.append(c)
    run_s = statistics.median(times)
    metrics = jax.device_get(out[0])
    steps = prep.config.n_steps
    return {
        "controller": prep.controller.name,
        "samples": samples,
        "padded_samples": prep.padded_samples,
        "steps": steps,
        "T": T,
        "dt": dt,
        "dtype": jnp.dtype(dtype).name,
        "plant": plant,
        "hardware": hardware,
        "devices": len(prep.devices),
        "repeat": repeat,
        "compile_s": prep.compile_s,
        "warmup_s": warmup_s,
        "run_s": run_s,
        "run_s_all": times,
        "cpu_s_all": cpu,
        "sample_steps_per_s": samples * steps / run_s,
        "sample_steps_per_cpu_s": samples * steps / statistics.median(cpu),
        "xla_memory_bytes": _memory_analysis(prep.compiled),
        "metrics_first_last": {name: [_item(getattr(metrics, name)[0]), _item(getattr(metrics, name)[samples - 1])]
                               for name in METRIC_NAMES},
        "machine": machine_info(prep.devices),
    }


def _program(ctrl, config, devices):
    """The jitted batch program that :func:`~twsbr_jax.sim.sharding.simulate_sharded` runs."""
    return sharding.batched_program(functools.partial(rollout, ctrl, config), list(devices))


def _item(x):
    x = np.asarray(x).item()
    return x if not isinstance(x, float) or np.isfinite(x) else None


def _memory_analysis(compiled) -> dict | None:
    """XLA's buffer plan of the compiled program, in bytes (per device), or None."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # not every backend / version provides it
        return None
    if m is None:
        return None
    keys = ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes",
            "generated_code_size_in_bytes", "alias_size_in_bytes")
    return {k: int(getattr(m, k)) for k in keys if hasattr(m, k)}


def format_table(res: dict) -> str:
    """A readable summary of one :func:`bench_engine` result."""
    mach = res["machine"]
    rows = [
        ("controller", res["controller"]),
        ("samples x steps", f"{res['samples']} x {res['steps']} (T = {res['T']:g} s, "
                            f"dt = {res['dt']:g} s)"),
        ("dtype / plant", f"{res['dtype']} / {res['plant']}" + (" / hardware model on" if res.get("hardware") else "")),
        ("devices", f"{res['devices']} x {mach['device_kind']} ({mach['backend']})"),
        ("compile", f"{res['compile_s']:.3f} s"),
        ("warm-up run", f"{res['warmup_s']:.3f} s"),
        ("run (median)", f"{res['run_s']:.4f} s  over {res['repeat']} runs "
                         f"[{min(res['run_s_all']):.4f} .. {max(res['run_s_all']):.4f}]"),
        ("throughput", f"{res['sample_steps_per_s']:.4g} sample-steps/s "
                       f"({res['sample_steps_per_cpu_s']:.4g} per CPU-second)"),
        ("machine", f"{mach['cpu']}, {mach['cores']} cores, load {mach['loadavg_1min']:.2f}, "
                    f"jax {mach['jax']}"),
    ]
    w = max(len(a) for a, _ in rows)
    return "\n".join(f"{a:<{w}}  {b}" for a, b in rows)


def load_baselines_module(name: str = "compare"):
    """``benchmarks/<name>.py`` of the source checkout this package runs from (the baselines are
    not part of the installed package)."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[2] / "benchmarks" / f"{name}.py"
    if not path.is_file():
        raise ValueError(f"{path} not found: --baselines needs a source checkout of twsbr_jax")
    spec = importlib.util.spec_from_file_location(f"twsbr_benchmarks_{name}", path)
    if spec is None or spec.loader is None:  # not for a .py file
        raise ValueError(f"{path} cannot be loaded as a module")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
