"""``twsbr bench``: throughput of the batched closed loop, compile time apart."""

from __future__ import annotations

import json
import sys

from twsbr_jax.cli.common import add_simulation_args
from twsbr_jax.core import validate
from twsbr_jax.model.plant import check_plant
from twsbr_jax.sim.bench import bench_engine, format_table, load_baselines_module
from twsbr_jax.sim.sharding import local_devices

BENCH_T = "10"  # default horizon of the benchmark [s] (the throughput targets are at T = 10 s)


def register(sub) -> None:
    p = sub.add_parser("bench", help="time the batched closed loop (compile, warm-up, median run)")
    p.add_argument("--controller", default="lqr", help="lqr, smc or pid (default lqr)")
    p.add_argument("--samples", default="4096", help="batch size (default 4096)")
    p.add_argument("--devices", default=None,
                   help="how many local devices to shard over (default all: one per CPU core)")
    p.add_argument("--repeat", default="5", help="timed runs after the warm-up; the median is "
                   "reported (default 5)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--hardware", action="store_true",
                   help="with the hardware model on: a torque limit, noise on every channel and a "
                        "one-period delay (docs/model.md §12)")
    p.add_argument("--baselines", action="store_true",
                   help="also time the python / numpy / numba baselines of benchmarks/baselines.py "
                        "on the same LQR loop and check their metrics against the engine's")
    add_simulation_args(p, T_default=BENCH_T)
    p.set_defaults(func=run)


def run(args) -> None:
    T, dt = validate.horizon(args.T, args.dt)
    dtype = validate.dtype(args.dtype)
    plant = check_plant(args.plant)
    samples = validate.count("samples", args.samples)
    repeat = validate.count("repeat", args.repeat)
    if args.controller not in ("lqr", "smc", "pid"):
        raise ValueError(f"controller must be lqr, smc or pid, got {args.controller!r}")
    if args.baselines and (args.controller != "lqr" or plant != "paper"):
        raise ValueError("--baselines exist for the paper's LQR loop only (--controller lqr "
                         "--plant paper)")
    devices = local_devices(None if args.devices is None
                            else validate.count("devices", args.devices))
    if args.baselines and args.hardware:
        raise ValueError("--baselines time the ideal loop; leave out --hardware")
    res = bench_engine(args.controller, samples, T, dt, dtype, devices, repeat, plant,
                       hardware=args.hardware)
    if args.baselines:
        compare = load_baselines_module("compare")
        res = compare.compare(res, repeat=repeat)
    if args.json:
        print(json.dumps(res))
    else:
        print(format_table(res))
        if args.baselines:
            print(compare.format_comparison(res))
    sys.stdout.flush()
