"""What a worst-case search costs (issue 22), same process, compile apart, interleaved rounds:

* one generation of ``--n`` candidates (``twsbr_jax.analysis.search.Objective.evaluate``) against a sweep of
  the same ``--n`` samples (``tj.sweep`` of a plan with ``--n`` Monte-Carlo draws of the box);
* one step of the gradient method (the gradient of the smooth robustness of ``--n`` candidates
  in the mode the search picks, ``evaluator.gradient_mode``: forward mode for this 4-dim box)
  against the forward scan of the same candidates (``jit(vmap(rollout))``), both on the same
  devices; and, for the profile, the same step in reverse mode (``value_and_grad``, the scan
  rematerialised in blocks of ``--checkpoint`` steps, and of each of ``--blocks``), and the forward scan with the
  smooth robustness computed too (``temperature > 0``);
* the gradient program's temporary memory (XLA's ``memory_analysis`` of the compiled program) at
  several horizons, with and without the checkpointed blocks, and in forward mode.

Every time is the best of ``--rounds`` interleaved rounds, wall time and the process's CPU time
(the machine is shared: ratios are taken within this one process, CPU time the steadier).

Writes ``results/bench_worst_case_cost.json``. Run:
``python benchmarks/worst_case_cost.py [--n 256] [--T 20] [--rounds 3]``.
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
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--checkpoint", type=int, default=500)
    ap.add_argument("--blocks", default="100,250,1000,2000", help="other checkpoint blocks to profile")
    ap.add_argument("--memory-T", default="5,10,20", help="horizons of the memory analysis [s]")
    ap.add_argument("--out", default="results/bench_worst_case_cost.json")
    a = ap.parse_args(argv)

    import twsbr_jax as tj

    tj.configure_cpu()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from twsbr_jax.analysis.evaluator import Evaluator, box_bounds, gradient_mode
    from twsbr_jax.analysis.inputs import plan_inputs
    from twsbr_jax.analysis.search import Objective
    from twsbr_jax.analysis.worst import Search
    from twsbr_jax.sim import rollout as R
    from twsbr_jax.sim.sharding import batched_program
    from twsbr_jax.study.axes import Uniform

    def plan_of(T, samples=1):
        space = tj.Space(plant=tj.PlantParams(Mp=Uniform(3.0, 40.0)),
                         scenario=tj.Scenario(theta0=Uniform(-0.05, 0.05)),
                         hardware=tj.Hardware(torque_limit=Uniform(4.0, 6.0),
                                              bias=tj.Channels(theta=Uniform(-0.0087, 0.0087))))
        return tj.plan_sweep("lqr", space, sim=tj.SimOptions(T=T), samples=samples,
                             requirements=["no-fall"])

    n = a.n
    plan = plan_of(a.T)
    inp = plan_inputs(plan)
    dims, fixed = inp.box(), inp.fixed
    search = Search(population=n, checkpoint=a.checkpoint)
    ev = Evaluator(plan, fixed, dims)
    ob = Objective(ev, dims, search)
    rng = np.random.default_rng(0)
    U = rng.uniform(size=(n, len(dims)))
    sweep_plan = plan_of(a.T, samples=n)
    ex = tj.Execution(chunk=n)
    mode = gradient_mode(dims)
    grad = ev.gradient_program(dims, n, search.temperature, search.checkpoint, mode=mode)
    rev = {ce: ev.gradient_program(dims, n, search.temperature, ce, mode="reverse")
           for ce in [search.checkpoint] + [int(b) for b in a.blocks.split(",") if b]}
    Uj = jnp.asarray(U)
    lo, hi = (jnp.asarray(b) for b in box_bounds(dims))
    # the forward scan of the same candidates, the gradient's forward half without the tape
    p = ev.prep
    cfg = ev.config
    fwd = batched_program(lambda g, pp, m, s: R.rollout(p.ctrl, cfg, g, pp, m, s)[0].robustness.value,
                          ev.devices)
    cfg_soft = cfg._replace(temperature=search.temperature)
    fwd_soft = batched_program(lambda g, pp, m, s: R.rollout(p.ctrl, cfg_soft, g, pp, m, s)[0].robustness.soft,
                               ev.devices)
    from twsbr_jax.study.batch import chunk_inputs

    inputs = chunk_inputs(p.job._replace(config=cfg), ob.rows(U), size=n)
    g_, pp_, s_, m_ = inputs

    def step(prog):
        return lambda: jax.block_until_ready(prog(Uj, {}, lo, hi))

    jobs = {
        "generation": lambda: ob.evaluate(U),
        "sweep": lambda: tj.sweep(sweep_plan, execution=ex),
        "gradient step": step(grad),
        "forward scan": lambda: jax.block_until_ready(fwd(g_, pp_, m_, s_)),
        "forward scan, smooth robustness too": lambda: jax.block_until_ready(fwd_soft(g_, pp_, m_, s_)),
        **{f"reverse step, blocks of {ce}": step(prog) for ce, prog in rev.items()},
    }
    for f in jobs.values():
        f()  # compile
    times = {k: [] for k in jobs}
    cpu = {k: [] for k in jobs}
    for _ in range(a.rounds):
        for k, f in jobs.items():
            t, c = time.perf_counter(), time.process_time()
            f()
            times[k].append(time.perf_counter() - t)
            cpu[k].append(time.process_time() - c)
    best = {k: min(v) for k, v in times.items()}
    best_cpu = {k: min(v) for k, v in cpu.items()}
    for k, v in best.items():
        print(f"{k:56s} {v:8.3f} s  ({n / v:8.1f} simulations/s)  cpu {best_cpu[k]:8.3f} s  "
              f"{v / best['forward scan']:5.2f} / {best_cpu[k] / best_cpu['forward scan']:5.2f} x forward",
              flush=True)
    print(f"generation / sweep      {best['generation'] / best['sweep']:.3f}")
    print(f"gradient ({mode}) / forward scan {best['gradient step'] / best['forward scan']:.3f} "
          f"(cpu {best_cpu['gradient step'] / best_cpu['forward scan']:.3f})")

    memory = []
    for T in [float(x) for x in a.memory_T.split(",")]:
        evT = Evaluator(plan_of(T), fixed, dims)
        for ce in (0, a.checkpoint, "forward"):
            if ce == "forward":
                prog = evT.gradient_program(dims, n, search.temperature, 0, mode="forward")
            else:
                prog = evT.gradient_program(dims, n, search.temperature, ce, mode="reverse") if ce \
                    else _no_checkpoint(evT, dims, n)
            mem = prog.fn.lower(Uj, {}, lo, hi).compile().memory_analysis()
            memory.append(dict(T=T, checkpoint=ce, temp_bytes=int(mem.temp_size_in_bytes)))
            print(f"memory T={T:g} s checkpoint={ce}: {mem.temp_size_in_bytes / 2**20:.1f} MiB", flush=True)

    rec = dict(n=n, T=a.T, rounds=a.rounds, checkpoint=a.checkpoint, devices=len(ev.devices),
               machine=dict(platform=platform.platform(), processor=platform.processor() or None),
               load_average=list(os.getloadavg()), gradient_mode=mode,
               best_s=best, best_cpu_s=best_cpu, simulations_per_s={k: n / v for k, v in best.items()},
               ratios={"generation/sweep": best["generation"] / best["sweep"],
                       "gradient/forward": best["gradient step"] / best["forward scan"],
                       "gradient/forward, cpu": best_cpu["gradient step"] / best_cpu["forward scan"],
                       "reverse/forward": best[f"reverse step, blocks of {search.checkpoint}"] / best["forward scan"],
                       "reverse/forward, cpu": best_cpu[f"reverse step, blocks of {search.checkpoint}"]
                       / best_cpu["forward scan"]},
               memory=memory)
    path = pathlib.Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec, indent=1) + "\n")
    return 0


def _no_checkpoint(ev, dims, n):
    """The gradient program without rematerialised blocks (the tape of every step)."""
    return ev.gradient_program(dims, n, 0.01, 10**9, mode="reverse")


if __name__ == "__main__":
    raise SystemExit(main())
