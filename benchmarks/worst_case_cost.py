"""What a worst-case search costs (issue 22), same process, compile apart, interleaved rounds:

* one generation of ``--n`` candidates (``twsbr_jax.analysis.search.Objective.evaluate``) against a sweep of
  the same ``--n`` samples (``tj.sweep`` of a plan with ``--n`` Monte-Carlo draws of the box);
* one step of the gradient method (``value_and_grad`` of the smooth robustness of ``--n``
  candidates, the scan rematerialised in blocks of ``--checkpoint`` steps) against the forward
  scan of the same candidates (``jit(vmap(rollout))``), both on the same devices;
* the gradient program's temporary memory (XLA's ``memory_analysis`` of the compiled program) at
  several horizons, with and without the checkpointed blocks: it grows as ``T / checkpoint``.

Writes ``results/bench_worst_case_cost.json``. Run:
``python benchmarks/worst_case_cost.py [--n 256] [--T 20] [--rounds 3]``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--checkpoint", type=int, default=500)
    ap.add_argument("--memory-T", default="5,10,20", help="horizons of the memory analysis [s]")
    ap.add_argument("--out", default="results/bench_worst_case_cost.json")
    a = ap.parse_args(argv)

    import twsbr_jax as tj

    tj.configure_cpu()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from twsbr_jax.analysis.evaluator import Evaluator, box_bounds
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
    grad = ev.gradient_program(dims, n, search.temperature, search.checkpoint)
    Uj = jnp.asarray(U)
    lo, hi = (jnp.asarray(b) for b in box_bounds(dims))
    # the forward scan of the same candidates, the gradient's forward half without the tape
    p = ev.prep
    cfg = ev.config
    fwd = batched_program(lambda g, pp, m, s: R.rollout(p.ctrl, cfg, g, pp, m, s)[0].robustness.value,
                          ev.devices)
    from twsbr_jax.study.batch import chunk_inputs

    inputs = chunk_inputs(p.job._replace(config=cfg), ob.rows(U), size=n)
    g_, pp_, s_, m_ = inputs

    jobs = {
        "generation": lambda: ob.evaluate(U),
        "sweep": lambda: tj.sweep(sweep_plan, execution=ex),
        "gradient step": lambda: jax.block_until_ready(grad(Uj, {}, lo, hi)),
        "forward scan": lambda: jax.block_until_ready(fwd(g_, pp_, m_, s_)),
    }
    for f in jobs.values():
        f()  # compile
    times = {k: [] for k in jobs}
    for _ in range(a.rounds):
        for k, f in jobs.items():
            t = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t)
    best = {k: min(v) for k, v in times.items()}
    for k, v in best.items():
        print(f"{k:14s} {v:8.3f} s  ({n / v:8.1f} simulations/s)", flush=True)
    print(f"generation / sweep      {best['generation'] / best['sweep']:.3f}")
    print(f"gradient / forward scan {best['gradient step'] / best['forward scan']:.3f}")

    memory = []
    for T in [float(x) for x in a.memory_T.split(",")]:
        for ce in (0, a.checkpoint):
            evT = Evaluator(plan_of(T), fixed, dims)
            prog = evT.gradient_program(dims, n, search.temperature, max(ce, 1)) if ce else _no_checkpoint(evT, dims, n)
            mem = prog.lower(Uj, {}, lo, hi).compile().memory_analysis()
            memory.append(dict(T=T, checkpoint=ce, temp_bytes=int(mem.temp_size_in_bytes)))
            print(f"memory T={T:g} s checkpoint={ce}: {mem.temp_size_in_bytes / 2**20:.1f} MiB", flush=True)

    rec = dict(n=n, T=a.T, rounds=a.rounds, checkpoint=a.checkpoint, devices=len(ev.devices),
               machine=dict(platform=platform.platform(), processor=platform.processor() or None),
               best_s=best, simulations_per_s={k: n / v for k, v in best.items()},
               ratios={"generation/sweep": best["generation"] / best["sweep"],
                       "gradient/forward": best["gradient step"] / best["forward scan"]},
               memory=memory)
    path = pathlib.Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec, indent=1) + "\n")
    return 0


def _no_checkpoint(ev, dims, n):
    """The gradient program without rematerialised blocks (the tape of every step)."""
    return ev.gradient_program(dims, n, 0.01, 10**9)


if __name__ == "__main__":
    raise SystemExit(main())
