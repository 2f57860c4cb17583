"""What a Sobol' sensitivity analysis costs (issue 25): first-order and total indices of 6
parameters (body mass, wheel radius, body height, initial tilt, torque limit, tilt-sensor bias;
LQR, the hardware model) at ``--samples`` N base samples, without second-order indices:
N (D + 2) = 8 N simulations at T = ``--T`` s (N = 4,096: 32,768 simulations; the issue's
57,344 is N (2D + 2), with second-order indices, 1.75 times as many), in batches of ``--batch``
(one compiled program), the output the robustness of ``--require``.

Writes ``results/bench_sensitivity.json`` (wall time, the compile-and-first-batch time apart,
simulations per second against one batch of a plain sweep of the same program, the indices with their intervals). Run:
``python benchmarks/sensitivity.py [--samples 4096] [--T 20] [--batch 2048]``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=4096)
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--batch", type=int, default=2048)
    ap.add_argument("--require", default="no-fall")
    ap.add_argument("--out", default="results/bench_sensitivity.json")
    a = ap.parse_args(argv)

    import twsbr_jax as tj

    tj.configure_cpu()
    import jax

    jax.config.update("jax_enable_x64", True)

    from twsbr_jax.analysis.sensitivity import Sobol, sensitivity
    from twsbr_jax.study.axes import Uniform

    space = tj.Space(plant=tj.PlantParams(Mp=Uniform(3.0, 40.0), R=Uniform(0.095, 0.105), d=Uniform(0.40, 0.50)),
                     scenario=tj.Scenario(theta0=Uniform(-0.05, 0.05)),
                     hardware=tj.Hardware(torque_limit=Uniform(4.0, 6.0),
                                          bias=tj.Channels(theta=Uniform(-0.0087, 0.0087))))
    plan = tj.plan_sweep("lqr", space, sim=tj.SimOptions(T=a.T), requirements=[a.require])
    # the compile and one batch, timed apart (a run of the smallest N on the same program)
    t0 = time.perf_counter()
    sensitivity(plan, "robustness", Sobol(samples=8, batch=a.batch, resamples=10))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = sensitivity(plan, "robustness", Sobol(samples=a.samples, batch=a.batch),
                    progress=True)
    wall = time.perf_counter() - t0
    # the same program's rate in a plain Monte-Carlo sweep of the space (no linear stability, as here)
    from twsbr_jax.study.batch import run_chunk
    from twsbr_jax.study.sweep import prepare

    mc = tj.plan_sweep("lqr", space, sim=tj.SimOptions(T=a.T), samples=a.batch, requirements=[a.require])
    prep = prepare(mc)
    devices = jax.devices()
    run_chunk(prep.job, prep.table, chunk=a.batch, devices=devices, with_linear=False)  # compiled
    t0 = time.perf_counter()
    run_chunk(prep.job, prep.table, chunk=a.batch, devices=devices, with_linear=False)
    sweep_rate = a.batch / (time.perf_counter() - t0)
    rec = {
        "samples": a.samples, "inputs": list(r.inputs), "simulations": r.simulations, "T": a.T,
        "steps_per_simulation": round(a.T / 1e-3), "batch": a.batch, "requirement": a.require,
        "wall_s": wall, "simulations_per_s": r.simulations / wall,
        "compile_and_first_batch_s": first,
        "sweep_simulations_per_s": sweep_rate,  # one batch of a plain Monte-Carlo sweep, same program
        "fell_share": r.fell_share, "S1": r.S1, "ST": r.ST, "S1_conf": r.S1_conf, "ST_conf": r.ST_conf,
        "second_order_equivalent": {"simulations": a.samples * (2 * len(r.inputs) + 2),
                                    "wall_s_extrapolated": wall * (2 * len(r.inputs) + 2) / (len(r.inputs) + 2)},
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "jax": jax.__version__,
                    "devices": len(jax.devices())},
    }
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rec, indent=1) + "\n")
    print(json.dumps({k: rec[k] for k in ("simulations", "wall_s", "simulations_per_s",
                                                  "sweep_simulations_per_s", "ST")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
