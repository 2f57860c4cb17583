"""``twsbr bench``: throughput of the batched closed loop, compile time apart."""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any

from twsbr_jax.cli.common import add_simulation_args
from twsbr_jax.core import validate
from twsbr_jax.model.plant import check_plant
from twsbr_jax.sim.bench import bench_engine, format_table, load_baselines_module
from twsbr_jax.sim.sharding import local_devices

BENCH_T = "10"  # default horizon of the benchmark [s] (the throughput targets are at T = 10 s)


def register(commands) -> None:
    p = commands.add("bench", help="time the batched closed loop (compile, warm-up, median run)")
    p.add("--controller", default="lqr", help="lqr, smc or pid (default lqr)")
    p.add("--samples", default="4096", help="batch size (default 4096)")
    p.add("--devices", default=None,
          help="how many local devices to shard over (default all: one per CPU core)")
    p.add("--repeat", default="5", help="timed runs after the warm-up; the median is "
          "reported (default 5)")
    p.add("--json", action="store_true", help="print one JSON object instead of a table")
    p.add("--hardware", action="store_true",
          help="with the hardware model on: a torque limit, noise on every channel and a "
               "one-period delay (docs/model.md §12)")
    p.add("--baselines", action="store_true",
          help="also time the python / numpy / numba baselines of benchmarks/baselines.py "
               "on the same LQR loop and check their metrics against the engine's")
    add_simulation_args(p, T_default=BENCH_T)
    p.job(build, run)


@dataclasses.dataclass(frozen=True)
class BenchJob:
    """``twsbr bench``: what is timed, how often, and what is printed."""

    controller: str
    samples: int
    T: float
    dt: float
    dtype: Any
    plant: str
    devices: Any
    repeat: int
    hardware: bool = False
    baselines: bool = False
    json: bool = False


def build(v) -> BenchJob:
    """The benchmark from its values (the flags' or a study job's), every value checked."""
    T, dt = v.check(None, validate.horizon, v.text("T"), v.text("dt"))
    dtype = v.one("dtype", validate.dtype)
    plant = v.one("plant", check_plant)
    samples = v.one("samples", lambda t: validate.count("samples", t))
    repeat = v.one("repeat", lambda t: validate.count("repeat", t))
    controller = v.text("controller")
    if controller not in ("lqr", "smc", "pid"):
        raise v.fail("controller", f"controller must be lqr, smc or pid, got {controller!r}")
    if v.flag("baselines") and (controller != "lqr" or plant != "paper"):
        raise v.fail("baselines", "--baselines exist for the paper's LQR loop only (--controller lqr "
                                  "--plant paper)")
    devices = v.one("devices", lambda t: local_devices(validate.count("devices", t)))
    if devices is None:
        devices = local_devices(None)
    if v.flag("baselines") and v.flag("hardware"):
        raise v.fail("hardware", "--baselines time the ideal loop; leave out --hardware")
    return BenchJob(controller, samples, T, dt, dtype, plant, devices, repeat, v.flag("hardware"),
                    v.flag("baselines"), v.flag("json"))


def run(job: BenchJob, *, invocation=None, check_only: bool = False) -> None:
    if check_only:
        return
    repeat = job.repeat
    res = bench_engine(job.controller, job.samples, job.T, job.dt, job.dtype, job.devices, repeat,
                       job.plant, hardware=job.hardware)
    if job.baselines:
        compare = load_baselines_module("compare")
        res = compare.compare(res, repeat=repeat)
    if job.json:
        print(json.dumps(res))
    else:
        print(format_table(res))
        if job.baselines:
            print(compare.format_comparison(res))
    sys.stdout.flush()
