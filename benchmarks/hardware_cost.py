"""What the hardware model costs (docs/model.md §12), and a roofline estimate of the step.

For each controller and dtype, the same batch (``_bench``: 4,096 robots, 2-10 kg, T = 3 s at
1 kHz, all local devices) is compiled five ways: the ideal loop, and the hardware model with a
torque limit only, one period of delay only, noise on all eight channels only, and all of them
(``_bench.BENCH_HARDWARE``: 5 N m, noise on every channel, a tilt bias, 1 period). A sixth,
diagnostic program (``all_stand_in_normals``, not a model) is "all" with the eight standard
normals replaced by a cheap deterministic stand-in of the same shape: what the hardware model
costs apart from drawing the noise. The programs are timed in alternating order (reversed every
round), best of ``--rounds``; ratios are to the ideal loop of the same round robin, so machine
load that drifts over minutes cancels.

The roofline part reads XLA's cost analysis of each compiled program: ``flops`` and
``bytes accessed`` of one iteration of the time loop (XLA counts a loop body once), per sample,
and sets them against this machine's peak: cores x clock x vector lanes x 2 (FMA) x FMA units,
and the L2 bandwidth (64 bytes per cycle per core, the carry of a chunk lives in L2).

Writes ``results/bench_hardware.json``. Run: ``python benchmarks/hardware_cost.py``.
``--memory`` instead compiles the LQR batch (1,024 robots, float64) at T = 1, 10 and 100 s,
ideal and with everything on, and writes XLA's buffer plan to ``results/bench_hardware_memory.json``
(memory flat in T: the metrics are accumulated in the scan's carry).
``--sizes 1024,4096,...`` instead times the LQR ideal and all-on programs at each batch size
(same round robin, T scaled so every size runs the same robot-periods) and writes
``results/bench_hardware_sizes.json``: the ratio depends on how much of a step's data stays in
the caches.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent


def cpu_mhz() -> float | None:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("cpu MHz"):
                    return float(line.split(":")[1])
    except OSError:
        pass
    return None


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=4096)
    ap.add_argument("--T", type=float, default=3.0)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--controllers", default="lqr,smc,pid")
    ap.add_argument("--dtypes", default="float32,float64")
    ap.add_argument("--out", default=str(HERE.parent / "results" / "bench_hardware.json"))
    ap.add_argument("--memory", action="store_true", help="buffer sizes against T instead")
    ap.add_argument("--sizes", default="", help="comma-separated batch sizes: the LQR ideal and "
                    "all-on ratio against the batch size instead")
    args = ap.parse_args(argv)
    if args.memory:
        return memory(HERE.parent / "results" / "bench_hardware_memory.json")
    if args.sizes:
        return sizes([int(n) for n in args.sizes.split(",")], args,
                     HERE.parent / "results" / "bench_hardware_sizes.json")

    import jax

    import twsbr_jax

    twsbr_jax.configure_cpu()
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from twsbr_jax.model import hardware
    from twsbr_jax.model.hardware import Channels, Hardware
    from twsbr_jax.sim import bench

    variants = {"ideal": None, "torque_limit": Hardware(torque_limit=5.0),
                "delay_1": Hardware(delay_steps=1.0),
                "noise_8_channels": Hardware(noise=Channels(*([0.001] * 8))),
                "all": bench.BENCH_HARDWARE, "all_stand_in_normals": bench.BENCH_HARDWARE}
    lanes = {"float32": 16, "float64": 8} if "avx512f" in open("/proc/cpuinfo").read() else \
        {"float32": 8, "float64": 4}
    mhz = cpu_mhz()
    cores = os.cpu_count() or 1
    runs = []
    for dtype in args.dtypes.split(","):
        for ctrl in args.controllers.split(","):
            preps = {}
            for name, hw in variants.items():
                saved, draw = bench.BENCH_HARDWARE, hardware.standard_normals
                bench.BENCH_HARDWARE = hw or Hardware()
                if name == "all_stand_in_normals":
                    hardware.standard_normals = stand_in_normals
                try:
                    preps[name] = bench.prepare_engine(ctrl, args.samples, args.T, 1e-3,
                                                       getattr(jnp, dtype), hardware=hw is not None)
                finally:
                    bench.BENCH_HARDWARE, hardware.standard_normals = saved, draw
                preps[name].run()  # warm-up
            times = round_robin(preps, args.rounds)
            steps = preps["ideal"].config.n_steps
            base = min(times["ideal"])
            for name, prep in preps.items():
                ca = prep.compiled.cost_analysis()
                ca = ca[0] if isinstance(ca, list) else (ca or {})
                n = prep.padded_samples
                row = {"controller": ctrl, "dtype": dtype, "variant": name,
                       "sample_steps_per_s": args.samples * steps / min(times[name]),
                       "ratio_to_ideal": min(times[name]) / base,
                       "flops_per_sample_step": ca.get("flops", float("nan")) / n,
                       "bytes_per_sample_step": ca.get("bytes accessed", float("nan")) / n,
                       "run_s_all": times[name]}
                runs.append(row)
                print(f"{dtype} {ctrl:3s} {name:17s} {row['sample_steps_per_s']:.3g} sample-steps/s  "
                      f"x{row['ratio_to_ideal']:.2f}  {row['flops_per_sample_step']:.0f} flop, "
                      f"{row['bytes_per_sample_step']:.0f} B per sample-step", file=sys.stderr)
    peak = {dt: (cores * mhz * 1e6 * lanes[dt] * 2 * 2 if mhz else None) for dt in lanes}
    l2 = cores * mhz * 1e6 * 64 if mhz else None
    for row in runs:
        rate = row["sample_steps_per_s"]
        row["gflop_per_s"] = rate * row["flops_per_sample_step"] / 1e9
        row["fraction_of_peak_flops"] = (rate * row["flops_per_sample_step"] / peak[row["dtype"]]
                                         if peak[row["dtype"]] else None)
        row["gbyte_per_s"] = rate * row["bytes_per_sample_step"] / 1e9
        row["fraction_of_l2_bandwidth"] = rate * row["bytes_per_sample_step"] / l2 if l2 else None
    doc = {"method": __doc__, "machine": bench.machine_info(), "cpu_mhz": mhz,
           "peak_gflop_per_s": {k: v / 1e9 if v else None for k, v in peak.items()},
           "l2_gbyte_per_s": l2 / 1e9 if l2 else None, "runs": runs}
    pathlib.Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)


def round_robin(preps: dict, rounds: int) -> dict:
    """Wall seconds of each warmed-up program in ``preps`` (``_bench.Prepared``), one run per
    program per round, in the dict's order and reversed every other round."""
    from twsbr_jax.sim import bench

    times = {k: [] for k in preps}
    for r in range(rounds):
        for name in (list(preps) if r % 2 == 0 else list(preps)[::-1]):
            times[name].append(bench.timed(preps[name].run)[0])
    return times


def stand_in_normals(key, k, channels=None):
    """Diagnostic only: what ``hardware.standard_normals`` returns, made by two operations per
    channel from the period and the key (not random, not normal), so that a program with it
    costs what the hardware model costs apart from drawing the noise."""
    import jax.numpy as jnp

    from twsbr_jax.model.hardware import CHANNELS

    x = jnp.asarray(k).astype(jnp.float32) * 1e-7 + key[0].astype(jnp.float32) * 1e-9
    return {ch: x + 1e-3 * i for i, ch in enumerate(CHANNELS if channels is None else channels)}


def sizes(ns, args, path) -> None:
    import jax

    import twsbr_jax

    twsbr_jax.configure_cpu()
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from twsbr_jax.sim import bench

    rows = []
    for dtype in args.dtypes.split(","):
        for n in ns:
            T = args.T * args.samples / n
            preps = {hw: bench.prepare_engine("lqr", n, T, 1e-3, getattr(jnp, dtype), hardware=hw)
                     for hw in (False, True)}
            for p in preps.values():
                p.run()
            times = round_robin(preps, args.rounds)
            steps = preps[False].config.n_steps
            row = {"dtype": dtype, "samples": n, "T": T,
                   "ideal_ns_per_sample_step": min(times[False]) / (n * steps) * 1e9,
                   "all_ns_per_sample_step": min(times[True]) / (n * steps) * 1e9,
                   "ratio_all_to_ideal": min(times[True]) / min(times[False])}
            rows.append(row)
            print(row, file=sys.stderr)
    doc = {"method": __doc__, "machine": bench.machine_info(), "rounds": args.rounds, "rows": rows}
    pathlib.Path(path).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {path}", file=sys.stderr)


def memory(path) -> None:
    import jax

    import twsbr_jax

    twsbr_jax.configure_cpu(devices=1)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from twsbr_jax.sim import bench

    rows = []
    for hardware in (False, True):
        for T in (1.0, 10.0, 100.0):
            prep = bench.prepare_engine("lqr", 1024, T, 1e-3, jnp.float64, hardware=hardware)
            m = prep.compiled.memory_analysis()
            rows.append({"hardware": hardware, "T": T, "samples": 1024,
                         "temp_MiB": m.temp_size_in_bytes / 2**20,
                         "argument_MiB": m.argument_size_in_bytes / 2**20,
                         "output_MiB": m.output_size_in_bytes / 2**20})
            print(rows[-1], file=sys.stderr)
    pathlib.Path(path).write_text(json.dumps({"method": __doc__, "rows": rows}, indent=1) + "\n")
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
