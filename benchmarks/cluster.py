"""A sweep on a Dask ``LocalCluster`` against the same sweep in-process (issue 14, the speed figure).

The same 16-chunk sweep (``--controller``, ``--samples`` samples of a mass grid, ``--T``) runs
in-process (this process, one JAX host device per core: the chunk sharded over both cores) and on
``--scheduler local:W`` (W worker processes, each one host device), both writing a CSV through
the store. Compilation is paid first on both (a warm-up run of each), then the two are run
alternately ``--reps`` times, so that a load from other jobs on the machine falls on both alike;
each pair gives a ratio ``cluster / in-process`` of wall times, and the JSON reports their median
(the figure to compare) beside the times. Each run's output is checked byte-identical to the
first in-process run.

Per-task overhead: from Dask's task stream, ``(wall time x W - time the workers spent
computing tasks) / 16`` for each cluster run: what a task costs the workers beyond its compute
(the round trip through the scheduler, unpickling the rows, pickling the result, waiting for the
driver). The same sweep with a horizon of two steps (compute ~ nothing) is run the same way;
``cluster / 16`` there is the driver's time per chunk (store write included). Every run is also
made in-process on one device, for context.

    python benchmarks/cluster.py [--reps 5] [--workers 2] [--T 10] [--out results/bench_cluster.json]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import tempfile
import time


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="smc")
    ap.add_argument("--samples", type=int, default=1024, help="samples in all (16 chunks)")
    ap.add_argument("--T", type=float, default=10.0)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="results/bench_cluster.json")
    a = ap.parse_args(argv)

    import jax

    import twsbr_jax

    twsbr_jax.configure_cpu()  # as the CLI: a host device per core, the XLA:CPU options
    jax.config.update("jax_enable_x64", True)
    import distributed

    import twsbr_jax as tj
    from twsbr_jax.runtime.cluster import open_executor
    from twsbr_jax.study.axes import Grid

    chunks = 16
    chunk = a.samples // chunks
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="bench_cluster_"))

    def plan(T):
        space = tj.Space(plant=tj.PlantParams(Mp=Grid(1.0, 60.0, a.samples)))
        return tj.plan_sweep(a.controller, space, sim=tj.SimOptions(T=T))

    def timed(T, executor, name, devices=None):
        out = tmp / f"{name}.csv"
        t = time.perf_counter()
        if executor is None:
            tj.sweep(plan(T), out=out, execution=tj.Execution(chunk=chunk, devices=devices), fresh=True)
            dt = time.perf_counter() - t
        else:
            with distributed.get_task_stream(client=executor._client) as ts:
                tj.sweep(plan(T), out=out, execution=tj.Execution(chunk=chunk, executor=executor), fresh=True)
                dt = time.perf_counter() - t
            computing = sum(s["stop"] - s["start"] for task in ts.data for s in task["startstops"]
                            if s["action"] == "compute")
            worker_s.append((dt * a.workers - computing) / chunks)
        data = out.read_bytes()
        out.unlink()
        return dt, data

    rows = {}
    worker_s: list = []  # per cluster run: worker time per task not spent computing it
    t0 = time.perf_counter()
    with open_executor(f"local:{a.workers}") as ex:
        start_s = time.perf_counter() - t0
        for label, T in (("compute", a.T), ("overhead", 0.002)):
            warm_in, ref = timed(T, None, "in")
            warm_cl, data = timed(T, ex, "cl")
            assert data == ref, "the cluster's output differs from the in-process one"
            timed(T, None, "in1", devices=1)
            ins, cls, one = [], [], []
            worker_s.clear()
            for _ in range(a.reps):
                d, data = timed(T, None, "in")
                assert data == ref
                ins.append(d)
                d, data = timed(T, ex, "cl")
                assert data == ref
                cls.append(d)
                d, data = timed(T, None, "in1", devices=1)
                assert data == ref
                one.append(d)
            ratios = [c / i for c, i in zip(cls, ins)]
            rows[label] = dict(T=T, steps=int(round(T / 1e-3)), warmup_in_process_s=warm_in,
                               warmup_cluster_s=warm_cl, in_process_s=ins, cluster_s=cls,
                               in_process_one_device_s=one,
                               ratio_cluster_over_in_process=ratios,
                               median_ratio=statistics.median(ratios),
                               median_ratio_over_one_device=statistics.median(
                                   [c / i for c, i in zip(cls, one)]),
                               median_in_process_s=statistics.median(ins),
                               median_in_process_one_device_s=statistics.median(one),
                               median_cluster_s=statistics.median(cls),
                               worker_overhead_s_per_task=list(worker_s),
                               median_worker_overhead_s_per_task=statistics.median(worker_s))
    o = rows["overhead"]
    per_task = rows["compute"]["median_worker_overhead_s_per_task"]
    doc = dict(
        method=__doc__.split("\n\n")[1].replace("\n", " ") + " " + __doc__.split("\n\n")[2].replace("\n", " "),
        command=f"python benchmarks/cluster.py --reps {a.reps} --workers {a.workers} --T {a.T:g} --out {a.out}",
        machine=dict(cpu_cores=os.cpu_count(), processor=platform.processor() or platform.machine(),
                     load_average_at_end=list(os.getloadavg()),
                     note="shared with other jobs while measured: compare the same-run ratios"),
        versions=dict(jax=jax.__version__, distributed=distributed.__version__, twsbr=twsbr_jax.__version__),
        sweep=dict(controller=a.controller, samples=a.samples, chunks=chunks, chunk=chunk, dtype="float64"),
        workers=a.workers, cluster_start_s=start_s, byte_identical=True, **rows,
        per_task_overhead_s=per_task, driver_s_per_chunk=o["median_cluster_s"] / chunks,
    )
    path = pathlib.Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1) + "\n")
    c = rows["compute"]
    print(f"compute: in-process {c['median_in_process_s']:.2f} s (one device "
          f"{c['median_in_process_one_device_s']:.2f} s), cluster {c['median_cluster_s']:.2f} s, "
          f"median ratio {c['median_ratio']:.3f}; per-task overhead {per_task * 1e3:.1f} ms -> {path}")


if __name__ == "__main__":
    main()
