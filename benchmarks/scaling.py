"""Throughput and peak memory of the engine against batch size N and horizon T (issue 5, part 3).

Every configuration runs in its own subprocess (``--one``), so that its peak resident memory is
its own: ``peak_rss_mib`` is the child's ``ru_maxrss`` at exit (Python, JAX and XLA included),
``rss_increase_mib`` the growth of that high-water mark from just before compilation to the end
(compiled program, its buffers and the runs), ``xla_temp_mib`` / ``xla_args_mib`` XLA's own
buffer plan of the program (per device). Timing is ``twsbr_jax.sim.bench.bench_engine``: compile
timed apart, one warm-up run, the median of ``--repeat`` runs, each ended by
``block_until_ready``. The horizon shrinks with N (``T = min(T_max, budget / N)`` in sample-
steps) so that the whole sweep stays within a few minutes; throughput (sample-steps/s) is
comparable across T because it does not depend on T once the run is long against the per-call
overhead (the T sweep shows that).

    python benchmarks/scaling.py [--out results/bench_scaling.csv]
                                 [--plot results/bench_scaling.png]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import subprocess
import sys
import time

_HERE = pathlib.Path(__file__).resolve().parent
N_SWEEP = (1, 4, 16, 64, 256, 1024, 4096, 16384)
T_SWEEP = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0)
T_SWEEP_N = 1024
BUDGET = 2e7  # sample-steps per timed run in the N sweep
T_MAX = 10.0


def _one(cfg: dict) -> dict:
    """Run one configuration in this process (a child of :func:`main`); returns its row."""
    import jax

    import twsbr_jax

    twsbr_jax.configure_cpu()  # as the CLI does: a host device a core, the XLA:CPU options
    jax.config.update("jax_enable_x64", True)
    from twsbr_jax.sim import bench

    devices = jax.local_devices()[:cfg["devices"]]
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    r = bench.bench_engine(cfg["controller"], cfg["samples"], cfg["T"], cfg["dt"],
                           dtype=cfg["dtype"], devices=devices, repeat=cfg["repeat"])
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    mem = r["xla_memory_bytes"] or {}
    return {
        "sweep": cfg["sweep"], "controller": r["controller"], "dtype": r["dtype"],
        "samples": r["samples"], "T": r["T"], "steps": r["steps"], "devices": r["devices"],
        "compile_s": r["compile_s"], "warmup_s": r["warmup_s"], "run_s": r["run_s"],
        "sample_steps_per_s": r["sample_steps_per_s"],
        "sample_steps_per_cpu_s": r["sample_steps_per_cpu_s"], "peak_rss_mib": rss1,
        "rss_before_compile_mib": rss0, "rss_increase_mib": rss1 - rss0,
        "xla_temp_mib": mem.get("temp_size_in_bytes", float("nan")) / 2**20,
        "xla_args_mib": mem.get("argument_size_in_bytes", float("nan")) / 2**20,
        "loadavg_1min": r["machine"]["loadavg_1min"],
    }


def configurations(devices: int, repeat: int, dtypes=("float64", "float32")):
    base = dict(controller="lqr", dt=1e-3, repeat=repeat)
    for dtype in dtypes:
        for n in N_SWEEP:
            T = min(T_MAX, round(BUDGET * base["dt"] / n, 1))
            yield dict(base, sweep="N", dtype=dtype, samples=n, T=max(T, 0.5),
                       devices=min(devices, n))
        for T in T_SWEEP:
            yield dict(base, sweep="T", dtype=dtype, samples=T_SWEEP_N, T=T, devices=devices)
        for k in range(1, devices + 1):
            yield dict(base, sweep="devices", dtype=dtype, samples=4096, T=2.0, devices=k)


def plot(df, path):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 4.2))
    ax = fig.subplots(1, 3)
    for dtype, mk, col in (("float64", "o-", "C0"), ("float32", "s-", "C1")):
        d = df[(df.sweep == "N") & (df.dtype == dtype)].sort_values("samples")
        ax[0].loglog(d.samples, d.sample_steps_per_s, mk, color=col, label=dtype)
        ax[1].loglog(d.samples, d.peak_rss_mib, mk, color=col, label=f"{dtype}: process peak RSS")
        ax[1].loglog(d.samples, d.xla_temp_mib + d.xla_args_mib, mk.replace("-", ":"),
                     color=col, alpha=0.6, label=f"{dtype}: XLA buffers / device")
        t = df[(df.sweep == "T") & (df.dtype == dtype)].sort_values("T")
        ax[2].semilogx(t["T"], t.sample_steps_per_s, mk, color=col, label=dtype)
    ax[0].set(xlabel="samples N", ylabel="sample-steps / s", title="throughput vs N (LQR, 1 kHz)")
    ax[1].set(xlabel="samples N", ylabel="MiB", title="peak memory vs N")
    ax[2].set(xlabel="horizon T [s]", ylabel="sample-steps / s",
              title=f"throughput vs T (N = {T_SWEEP_N})")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(_HERE.parent / "results" / "bench_scaling.csv"))
    ap.add_argument("--plot", default=str(_HERE.parent / "results" / "bench_scaling.png"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--plot-only", action="store_true", help="redraw the plot from --out")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.one is not None:
        print(json.dumps(_one(json.loads(args.one))))
        return
    import pandas as pd

    if args.plot_only:
        plot(pd.read_csv(args.out), args.plot)
        return

    rows, t0 = [], time.perf_counter()
    for cfg in configurations(args.devices, args.repeat):
        r = subprocess.run([sys.executable, __file__, "--one", json.dumps(cfg)],
                           capture_output=True, text=True, check=True)
        row = json.loads(r.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{row['sweep']:7s} {row['dtype']} N={row['samples']:6d} T={row['T']:5g} "
              f"dev={row['devices']}: {row['sample_steps_per_s']:.3g} sample-steps/s, compile "
              f"{row['compile_s']:.2f} s, peak RSS {row['peak_rss_mib']:.0f} MiB "
              f"(+{row['rss_increase_mib']:.0f}), load {row['loadavg_1min']:.2f}", file=sys.stderr)
    df = pd.DataFrame(rows)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(out, index=False, float_format="%.6g")
    plot(df, args.plot)
    print(f"wrote {out} and {args.plot} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)


if __name__ == "__main__":
    main()
