"""The engine against the independent baselines, in one run on one machine (issue 5, part 2).

Same closed loop for all: the paper's LQR loop (Table 2 gain), Table 1 plants with the body mass
spread over 2-10 kg (``twsbr_jax.sim.bench.bench_mp``), default scenario, T and dt as given. The
baselines (``baselines.py``, written from docs/model.md without ``twsbr_jax``):

* ``python``: one sample, plain Python floats (its throughput is per single core);
* ``numpy``: vectorised over the samples, Python loop over time;
* ``numba``: ``njit(parallel=True)``, each sample's time loop compiled, ``prange`` over the
  samples on every core (numba's own compile time is reported apart, like the engine's);
* ``numba_fastmath``: the same kernel compiled with LLVM's fast-math flags except no-NaN and
  no-infinity (``baselines.NUMBA_FASTMATH``). The engine uses no fast-math and the issue's target
  is against ``numba``; this row shows what a user who accepts reassociation and approximate
  functions would gain, so that the ratio is not read as more than it is.

The controllers' run times relative to LQR are also taken from runs that alternate between the
controllers (``ratios_to_lqr_interleaved``), like the baselines' ``engine_over_interleaved``.

Each baseline's metrics are asserted equal to the engine's for the same samples before its time
counts: ``rms_tracking_error_m`` and ``max_abs_theta_deg`` within :data:`RTOL` of the dtype, and
the same ``fell`` flags. Timing is the median of ``repeat`` runs after a warm-up, like the engine.

    python benchmarks/compare.py [--samples 4096] [--T 10] [--repeat 5]
                                 [--out results/bench_compare.json]

runs float64 and float32 and writes one JSON document; ``twsbr bench --baselines`` does the same
for one dtype and prints the ratios.
"""

from __future__ import annotations

import importlib.util
import json
import pathlib
import statistics
import sys
import time

import numpy as np

_HERE = pathlib.Path(__file__).resolve().parent

# Relative tolerance of the metric check, per dtype. float64: the engine and the baselines do the
# same operations, but the engine's sin/cos are its own polynomials (within 1-2 ulp of libm) and
# XLA may reassociate nothing but still rounds each op on its own, so agreement is ~1e-13; float32
# accumulates 10^4 .. 10^5 rounded steps in single precision (sums of e^2 in float32), so two
# correct float32 implementations differ by ~1e-5 relative.
RTOL = {"float64": 1e-9, "float32": 2e-3}
CHECKED = ("rms_tracking_error_m", "max_abs_theta_deg")


def _baselines():
    spec = importlib.util.spec_from_file_location("twsbr_baselines", _HERE / "baselines.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def check_metrics(name: str, base: dict, engine: dict, dtype: str, idx=slice(None)) -> dict:
    """Assert ``base`` (a baseline's metric dict) equals ``engine`` on the samples ``idx``;
    returns the largest relative difference of each checked metric."""
    out = {}
    for k in CHECKED:
        a = np.asarray(base[k], dtype=np.float64).reshape(-1)
        b = np.asarray(engine[k], dtype=np.float64)[idx].reshape(-1)
        rel = np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300))
        if not (rel <= RTOL[dtype]):
            raise AssertionError(f"{name} baseline ({dtype}): {k} differs from the engine's by "
                                 f"{rel:.3g} relative (tolerance {RTOL[dtype]:g})")
        out[k] = float(rel)
    fb = np.asarray(base["fell"]).reshape(-1)
    fe = np.asarray(engine["fell"])[idx].reshape(-1)
    if not np.array_equal(fb, fe):
        raise AssertionError(f"{name} baseline ({dtype}): fell flags differ from the engine's")
    return out


def _interleaved(baseline, engine_run, reps):
    """Alternate ``engine_run`` and ``baseline`` calls, so that both see the same load on the
    machine; returns per-call wall and CPU times of each and the baseline's last result."""
    from twsbr_jax.sim.bench import timed

    e_wall, e_cpu, b_wall, b_cpu, res = [], [], [], [], None
    for _ in range(reps):
        w, c, _ = timed(engine_run)
        e_wall.append(w)
        e_cpu.append(c)
        w, c, res = timed(baseline)
        b_wall.append(w)
        b_cpu.append(c)
    return e_wall, e_cpu, b_wall, b_cpu, res


def time_baselines(mp, T, dt, dtype: str, repeat: int, engine: dict, engine_run,
                   engine_samples: int) -> dict:
    """Time every available baseline on the masses ``mp``, each run alternating with a run of
    the engine (``engine_run``, ``engine_samples`` samples of the same loop), and check its
    metrics against ``engine`` (arrays of the engine's metrics for ``mp``)."""
    bl = _baselines()
    npdt = np.dtype(dtype).type
    n = int(round(T / dt))
    N = len(mp)
    runs = {}
    if dtype == "float64":  # Python floats are doubles: one sample, the first
        bl.python_loop(float(mp[0]), T=min(T, 0.01), dt=dt)
        runs["python"] = (1, lambda: bl.python_loop(float(mp[0]), T=T, dt=dt), min(repeat, 3),
                          slice(0, 1), {})
    bl.numpy_batch(mp[:2], min(T, 0.01), dt, npdt)
    runs["numpy"] = (N, lambda: bl.numpy_batch(mp, T, dt, npdt), min(repeat, 3), slice(None), {})
    if bl.numba_available():
        import numba

        t0 = time.perf_counter()
        bl.numba_batch(mp[:2], min(T, 0.01), dt, npdt)  # compiles this dtype's specialisation
        compile_s = time.perf_counter() - t0
        bl.numba_batch(mp, T, dt, npdt)  # warm-up at full size
        runs["numba"] = (N, lambda: bl.numba_batch(mp, T, dt, npdt), repeat, slice(None),
                         {"threads": numba.get_num_threads(), "compile_s": compile_s,
                          "version": numba.__version__})
        t0 = time.perf_counter()
        bl.numba_batch(mp[:2], min(T, 0.01), dt, npdt, fastmath=True)
        compile_fm = time.perf_counter() - t0
        bl.numba_batch(mp, T, dt, npdt, fastmath=True)
        runs["numba_fastmath"] = (
            N, lambda: bl.numba_batch(mp, T, dt, npdt, fastmath=True), repeat, slice(None),
            {"threads": numba.get_num_threads(), "compile_s": compile_fm,
             "fastmath": sorted(bl.NUMBA_FASTMATH)})
    out = {}
    for name, (samples, fn, reps, idx, extra) in runs.items():
        e_wall, e_cpu, b_wall, b_cpu, r = _interleaved(fn, engine_run, reps)
        diff = check_metrics(name, r, engine, dtype, idx)
        e_rate = [engine_samples * n / w for w in e_wall]
        b_rate = [samples * n / w for w in b_wall]
        out[name] = dict(extra, samples=samples, repeat=reps, run_s=statistics.median(b_wall),
                         run_s_all=b_wall, cpu_s_all=b_cpu,
                         sample_steps_per_s=samples * n / statistics.median(b_wall),
                         sample_steps_per_cpu_s=samples * n / statistics.median(b_cpu),
                         engine_run_s_all=e_wall, engine_cpu_s_all=e_cpu,
                         engine_over_interleaved=statistics.median(
                             [a / b for a, b in zip(e_rate, b_rate)]),
                         max_rel_diff=diff)
    out.setdefault("numba", None)  # not installed
    return out


def compare(res: dict, repeat: int = 5) -> dict:
    """Add ``baselines`` and the throughput ratios to a ``twsbr_jax.sim.bench.bench_engine`` result:
    ``engine_over`` from the medians of the separate runs, ``engine_over_interleaved`` (per
    baseline) from runs that alternate with the engine's."""
    import jax
    import jax.numpy as jnp

    from twsbr_jax.sim import bench

    dtype = res["dtype"]
    mp = bench.bench_mp(res["samples"], jnp.dtype(dtype))
    prep = bench.prepare_engine("lqr", res["samples"], res["T"], res["dt"], jnp.dtype(dtype),
                                jax.local_devices()[:res["devices"]], res["plant"], mp)
    metrics, _ = prep.run()
    engine = {k: np.asarray(v)[:res["samples"]]
              for k, v in jax.device_get(metrics)._asdict().items()}
    base = time_baselines(mp, res["T"], res["dt"], dtype, repeat, engine, prep.run,
                          res["samples"])
    res = dict(res)
    res["baselines"] = base
    res["engine_over"] = {k: res["sample_steps_per_s"] / v["sample_steps_per_s"]
                          for k, v in base.items() if v is not None}
    return res


def format_comparison(res: dict) -> str:
    lines = [f"{'':14s} {'sample-steps/s':>15s} {'engine / this':>14s} {'(interleaved)':>14s} "
             f"{'max rel diff':>13s}",
             f"{'engine':14s} {res['sample_steps_per_s']:15.4g} {1.0:14.2f}"]
    for k, v in res["baselines"].items():
        if v is None:
            lines.append(f"{k:14s} {'(not installed)':>15s}")
            continue
        d = max(v["max_rel_diff"].values())
        lines.append(f"{k:14s} {v['sample_steps_per_s']:15.4g} {res['engine_over'][k]:14.2f} "
                     f"{v['engine_over_interleaved']:14.2f} {d:13.2g}")
    return "\n".join(lines)


def controller_ratios(ctrls, samples, T, dt, dtype, repeat) -> dict:
    """Run time of each controller's program over LQR's, from runs that alternate between the
    controllers (``repeat`` rounds after a warm-up, the order reversed every round, median of the
    per-round ratios): separate runs minutes apart see different load on a shared machine,
    alternating ones the same."""
    import jax.numpy as jnp

    from twsbr_jax.sim import bench

    preps = {c: bench.prepare_engine(c, samples, T, dt, jnp.dtype(dtype)) for c in ctrls}
    for p in preps.values():
        p.run()
    rounds = []
    for k in range(repeat):  # the order reverses every round: no controller always runs first
        order = list(preps) if k % 2 == 0 else list(preps)[::-1]
        rounds.append({c: bench.timed(preps[c].run)[0] for c in order})
    return {f"{dtype}/{c}": statistics.median(r[c] / r["lqr"] for r in rounds) for c in ctrls}


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=4096)
    ap.add_argument("--T", type=float, default=10.0)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--dtypes", default="float64,float32")
    ap.add_argument("--controllers", default="lqr,smc,pid",
                    help="engine controllers to time (the baselines exist for lqr only)")
    ap.add_argument("--out", default=str(_HERE.parent / "results" / "bench_compare.json"))
    args = ap.parse_args(argv)
    import jax

    import twsbr_jax

    twsbr_jax.configure_cpu()  # as the CLI does: a host device a core, the XLA:CPU options
    jax.config.update("jax_enable_x64", True)
    from twsbr_jax.sim import bench

    doc = {"method": __doc__, "runs": []}
    for dtype in args.dtypes.split(","):
        for ctrl in args.controllers.split(","):
            r = bench.bench_engine(ctrl, args.samples, args.T, args.dt, dtype=dtype,
                                   repeat=args.repeat)
            if ctrl == "lqr":
                r = compare(r, args.repeat)
                print(f"{dtype} lqr engine vs baselines\n{format_comparison(r)}", file=sys.stderr)
            else:
                print(f"{dtype} {ctrl}: {r['sample_steps_per_s']:.4g} sample-steps/s, compile "
                      f"{r['compile_s']:.2f} s", file=sys.stderr)
            doc["runs"].append(r)
    lqr = {r["dtype"]: r for r in doc["runs"] if r["controller"] == "lqr"}
    doc["ratios_to_lqr"] = {f"{r['dtype']}/{r['controller']}":
                            lqr[r["dtype"]]["sample_steps_per_s"] / r["sample_steps_per_s"]
                            for r in doc["runs"] if r["dtype"] in lqr}
    ctrls = args.controllers.split(",")
    if "lqr" in ctrls and len(ctrls) > 1:
        doc["ratios_to_lqr_interleaved"] = {}
        for dtype in args.dtypes.split(","):
            rat = controller_ratios(ctrls, args.samples, args.T, args.dt, dtype, args.repeat)
            doc["ratios_to_lqr_interleaved"].update(rat)
            print(f"{dtype} time / LQR time, interleaved: "
                  + ", ".join(f"{k.split('/')[1]} {v:.3f}" for k, v in rat.items()),
                  file=sys.stderr)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
