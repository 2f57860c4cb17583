"""What a sweep costs per sample beyond the simulation (issue 24, item 5), measured part by part.

One LQR plan of ``--samples`` samples (a mass x pulse grid) at a horizon so short (``--T``, 2
steps by default) that the simulation itself is negligible; each part of the driver's work timed
apart, after a warm-up call that compiles its programs, the minimum of ``--rounds``:

* ``table``: the sample table (``sample_table``: the grid's rows from their indices);
* ``inputs``: the rows made into the programs' pytrees (``chunk_inputs``, every chunk);
* ``simulate``: the simulation program alone (``run_chunk(..., with_linear=False)`` less the
  inputs and the rows' assembly: what remains of it at this horizon is its fixed cost a chunk);
* ``linear``: the linear-stability program and its columns (``run_chunk`` with and without it);
* ``csv`` / ``parquet``: the rows formatted as the store writes them (``to_csv_bytes``, the
  Parquet bytes with provenance);
* ``sweep to csv``: the whole ``tj.sweep(plan, out=...csv)``, store and assembly included;
* ``sweep to a dataset``: the whole ``tj.sweep`` of the plan with one metric and no linear
  stability to a partitioned Parquet dataset (``out=DIR/``), at chunks of ``--chunk``, 4,096 and
  16,384 samples.

Prints microseconds per sample and writes ``results/bench_sweep_overhead.json``. Run:
``python benchmarks/sweep_overhead.py [--samples 100000] [--chunk 1024] [--T 0.002]``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import sys
import tempfile
import time


def _best(fn, rounds: int) -> float:
    fn()  # compile / warm
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--chunk", type=int, default=1024)
    ap.add_argument("--T", type=float, default=0.002)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default="results/bench_sweep_overhead.json")
    a = ap.parse_args(argv)

    import pandas as pd

    import twsbr_jax as tj
    from twsbr_jax.io.provenance import parquet_bytes
    from twsbr_jax.io.store import to_csv_bytes
    from twsbr_jax.sim.sharding import local_devices
    from twsbr_jax.study.batch import chunk_inputs, run_chunk
    from twsbr_jax.study.sweep import plan_axes, prepare, sample_table

    n_mp = 1000
    n_d = max(a.samples // n_mp, 1)
    space = tj.Space(plant=tj.PlantParams(Mp=tj.Grid(1.0, 2.0, n_mp)),
                     scenario=tj.Scenario(disturbance=tj.Grid(0.0, 1.0, n_d)))
    plan = tj.plan_sweep("lqr", space, sim=tj.SimOptions(T=a.T))
    prep = prepare(plan)
    table, job, devs, k = prep.table, prep.job, local_devices(), a.chunk
    n = len(table)
    chunks = [table.iloc[i:i + k] for i in range(0, n, k)]
    size = max(-(-k // len(devs)), 2) * len(devs)

    parts = {}
    axes = plan_axes(plan)
    parts["table"] = _best(lambda: sample_table(axes, 1, 0), a.rounds)
    parts["inputs"] = _best(lambda: [chunk_inputs(job, c, size=size) for c in chunks], a.rounds)
    no_lin = _best(lambda: [run_chunk(job, c, chunk=k, devices=devs, with_linear=False) for c in chunks], a.rounds)
    with_lin = _best(lambda: [run_chunk(job, c, chunk=k, devices=devs) for c in chunks], a.rounds)
    parts["simulate (fixed cost at this T), rows back"] = no_lin - parts["inputs"]
    parts["linear"] = with_lin - no_lin
    rows = pd.concat([run_chunk(job, c, chunk=k, devices=devs) for c in chunks], ignore_index=True)
    parts["csv"] = _best(lambda: to_csv_bytes(rows), a.rounds)
    parts["parquet"] = _best(lambda: parquet_bytes(rows, {"bench": True}), a.rounds)
    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "s.csv"

        def whole():
            tj.sweep(plan, out=out, execution=tj.Execution(chunk=k), fresh=True)
        parts["sweep to csv"] = _best(whole, a.rounds)
        # a dataset of few columns, without the linear-stability ones, at several chunk sizes
        lean = tj.plan_sweep("lqr", space, sim=tj.SimOptions(T=a.T), metrics=["rms_tracking_error_m"],
                             linear=False)
        for chunk in sorted({k, 4096, 16384}):
            def to_dataset(chunk=chunk):
                tj.sweep(lean, out=f"{d}/ds{chunk}/", execution=tj.Execution(chunk=chunk), fresh=True)
            parts[f"sweep to a dataset, --columns rms_tracking_error_m --no-linear, chunk {chunk}"] = \
                _best(to_dataset, a.rounds)

    per = {name: 1e6 * t / n for name, t in parts.items()}
    for name, us in per.items():
        print(f"{name:45s} {us:8.2f} us/sample", flush=True)
    rec = {"samples": n, "chunk": k, "T": a.T, "columns": rows.shape[1], "us_per_sample": per,
           "seconds": parts, "machine": {"cpu": _cpu(), "cores": _cores(), "python": platform.python_version(),
                                         "devices": len(devs)},
           "argv": ["python", "benchmarks/sweep_overhead.py", *(sys.argv[1:] if argv is None else argv)]}
    pathlib.Path(a.out).write_text(json.dumps(rec, indent=1) + "\n")
    print(f"-> {a.out}")
    return 0


def _cpu() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _cores() -> int:
    import os

    return len(os.sched_getaffinity(0))


if __name__ == "__main__":
    import jax

    import twsbr_jax as tj

    tj.configure_cpu()
    jax.config.update("jax_enable_x64", True)
    raise SystemExit(main())
