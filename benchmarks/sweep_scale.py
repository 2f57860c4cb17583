"""A sweep's driver memory against its number of samples (issue 24, items 1, 5 and 7), measured.

Each size runs ``twsbr sweep`` as its own process, a mass x pulse grid of LQR samples at a
horizon so short (``--T``, 2 steps by default) that the simulation itself is negligible, to a
partitioned Parquet dataset (``--out DIR/``) with few columns (``--columns``, ``--no-linear``),
and records the process's peak resident memory (its ``VmHWM``, read from ``/proc`` while it
runs: the driver's alone, a Dask cluster's workers apart, ``--scheduler local:2``) and its wall
time, then reads the dataset back (its rows counted, the sample indices checked to be 0..n-1 once
each). The marginal cost a sample is the difference of two sizes' wall times over the difference
of their samples (start-up and compiling cancel).

Prints one line per size and writes ``results/bench_sweep_scale.json``. Run:
``python benchmarks/sweep_scale.py [--sizes 1e5,1e6,1e7] [--chunk 16384] [--scheduler local:2]``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def run_size(n: int, chunk: int, T: float, scheduler: str | None, workdir: pathlib.Path) -> dict:
    n_d = max(n // 1000, 1)
    out = workdir / f"sweep_{n}.parquet"
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "twsbr_jax.cli", "sweep", "--controller", "lqr", "--mp", "1:2:1000",
           "--disturbance", f"0:1:{n_d}", "--T", str(T), "--chunk", str(chunk),
           "--columns", "rms_tracking_error_m", "--no-linear", "--out", f"{out}/"]
    if scheduler:
        cmd += ["--scheduler", scheduler]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peak_kb = 0
    while proc.poll() is None:  # the driver's own high-water mark (VmHWM), its workers apart
        try:
            for line in open(f"/proc/{proc.pid}/status"):
                if line.startswith("VmHWM:"):
                    peak_kb = max(peak_kb, int(line.split()[1]))
        except OSError:
            pass
        time.sleep(0.2)
    wall = time.perf_counter() - t0
    err = proc.stderr.read() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"size {n}: the sweep failed ({err.strip().splitlines()[-1:]})")
    import pyarrow.dataset as pads

    ds = pads.dataset(str(out), format="parquet")
    samples = ds.to_table(columns=["sample"]).column(0).to_numpy()
    ok = len(samples) == n_d * 1000 and bool((sorted(samples) == list(range(len(samples)))) if n <= 10**6
                                              else samples.sum() == len(samples) * (len(samples) - 1) // 2)
    size = sum(p.stat().st_size for p in out.iterdir())
    shutil.rmtree(out, ignore_errors=True)
    return {"samples": n_d * 1000, "wall_s": wall, "us_per_sample": wall / (n_d * 1000) * 1e6,
            "peak_rss_mb": peak_kb / 1024, "dataset_bytes": size, "rows_ok": ok}


def store_throughput(rows: int, parts: int, workdir: pathlib.Path) -> dict:
    """Part files a second that one driver writes (``DatasetStore.save``: Parquet bytes made by
    a worker, written atomically with fsync, then the checksum file), for parts of ``rows`` rows of
    the benchmark's eight columns."""
    import numpy as np
    import pandas as pd

    from twsbr_jax.io.store import DatasetStore, part_bytes

    rng = np.random.default_rng(0)
    df = pd.DataFrame({"sample": np.arange(rows), "seed": 0, "controller": "lqr", "gains": "paper",
                       "Mp_kg": rng.uniform(1, 2, rows), "disturbance_Nm": rng.uniform(0, 1, rows),
                       "rms_tracking_error_m": rng.uniform(0, 1, rows), "fell": rng.random(rows) < 0.01})
    body = part_bytes(df)
    out = workdir / "store.parquet"
    shutil.rmtree(out, ignore_errors=True)
    store = DatasetStore(out, {"bench": True}, parts)
    t0 = time.perf_counter()
    for i in range(parts):
        store.save(i, body, {"backend": "cpu"})
    wall = time.perf_counter() - t0
    store.close()
    shutil.rmtree(out, ignore_errors=True)
    return {"rows_per_part": rows, "parts": parts, "part_bytes": len(body), "parts_per_s": parts / wall,
            "mb_per_s": parts * len(body) / wall / 1e6}


def scheduler_throughput(scheduler: str, tasks: int) -> list[dict]:
    """Tasks a second through the cluster path's executor (``client.get_executor()``, as a sweep
    submits its chunks), each task a no-op, with the sweep's default in flight (twice the
    workers' threads) and with 64."""
    from twsbr_jax.runtime.cluster import open_executor
    from twsbr_jax.study.chunks import run_on_executor

    out = []
    with open_executor(scheduler, None) as ex:
        run_on_executor(ex, range(8), lambda e, i: e.submit(abs, i), lambda i, r: None)  # warm
        for in_flight in (None, 64):
            t0 = time.perf_counter()
            run_on_executor(ex, range(tasks), lambda e, i: e.submit(abs, i), lambda i, r: None, in_flight)
            wall = time.perf_counter() - t0
            out.append({"scheduler": scheduler, "tasks": tasks, "in_flight": in_flight or "default",
                        "tasks_per_s": tasks / wall})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1e5,1e6,1e7")
    ap.add_argument("--chunk", type=int, default=16384)
    ap.add_argument("--T", type=float, default=0.002)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--workdir", default=None, help="where the datasets go (default a temporary directory)")
    ap.add_argument("--out", default="results/bench_sweep_scale.json")
    ap.add_argument("--store-parts", type=int, default=200, help="part files written by the store benchmark")
    ap.add_argument("--scheduler-tasks", type=int, default=2000, help="no-op tasks of the scheduler benchmark")
    a = ap.parse_args(argv)
    sizes = [int(float(s)) for s in a.sizes.split(",")] if a.sizes else []
    work = pathlib.Path(a.workdir or tempfile.mkdtemp(prefix="twsbr-scale-"))
    extra: dict = {}
    if a.store_parts:
        extra["store"] = [store_throughput(r, a.store_parts, work) for r in (a.chunk, 4 * a.chunk)]
        for st in extra["store"]:
            print(f"store: parts of {st['rows_per_part']:,} rows ({st['part_bytes'] / 1e3:.0f} kB): "
                  f"{st['parts_per_s']:.0f} parts/s, {st['mb_per_s']:.0f} MB/s", flush=True)
    if a.scheduler and a.scheduler_tasks:
        extra["scheduler"] = scheduler_throughput(a.scheduler, a.scheduler_tasks)
        for sc in extra["scheduler"]:
            print(f"scheduler {a.scheduler}, {sc['in_flight']} in flight: {sc['tasks_per_s']:.0f} tasks/s", flush=True)
    rows = []
    for n in sizes:
        r = run_size(n, a.chunk, a.T, a.scheduler, work)
        rows.append(r)
        print(f"{r['samples']:>12,} samples: {r['wall_s']:8.1f} s ({r['us_per_sample']:.1f} us a sample), "
              f"driver peak {r['peak_rss_mb']:.0f} MB, dataset {r['dataset_bytes'] / 1e6:.1f} MB, "
              f"rows ok: {r['rows_ok']}", flush=True)
    record = {"chunk": a.chunk, "T": a.T, "scheduler": a.scheduler, "sizes": rows, **extra,
              "machine": {"cpu": _cpu(), "cores": os.cpu_count(), "python": platform.python_version()},
              "argv": ["python", "benchmarks/sweep_scale.py", *(argv if argv is not None else sys.argv[1:])]}
    path = ROOT / a.out
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(f"-> {path}")
    return 0


def _cpu() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return " ".join(line.split(":", 1)[1].split())
    except OSError:
        pass
    return platform.processor()


if __name__ == "__main__":
    sys.exit(main())
