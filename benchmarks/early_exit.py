"""Early exit and slot refill (issue 21): the slot program against the plain batched scan, same run.

Three pools of ``--samples`` samples at ``--T`` seconds, each simulated by both programs on the
same inputs, compile apart, ``--rounds`` interleaved rounds (the minimum reported):

* ``all fall``: Table 2's PID, which falls within 0.4-1.7 s everywhere;
* ``none fall``: the PID ``search`` set on the same masses, none of which falls;
* ``half fall``: the ``search`` PID, every other sample pushed over by a strong pulse (``--push``
  N m for 1 s) that starts at a time drawn uniformly over the horizon, so that half the samples
  fall at uniformly spread times (their fall times' quartiles are printed).

The scan is the engine before issue 21 (``jit(vmap(rollout))``, sharded over the devices, one
batch of ``chunk`` samples after another); the slot program is ``slots.run_slots`` as sweeps
run it (``Slots()``: 256 lanes per device, blocks of 500 steps). Writes
``results/bench_early_exit.json``. Run: ``python benchmarks/early_exit.py [--samples 8192]
[--T 150] [--chunk 4096] [--rounds 2]``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=8192)
    ap.add_argument("--T", type=float, default=150.0)
    ap.add_argument("--chunk", type=int, default=4096)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--push", type=float, default=3000.0,
                    help="the half-fall case's pulse [N m] (the paper's plant is linear: it takes ~1,500 N m to "
                         "tip a 1-20 kg robot past 90 deg)")
    ap.add_argument("--cases", default="all fall,none fall,half fall", help="comma-separated")
    ap.add_argument("--out", default="results/bench_early_exit.json")
    a = ap.parse_args(argv)

    import twsbr_jax as tj

    tj.configure_cpu()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from twsbr_jax.control.gainsets import named_gains
    from twsbr_jax.model.params import PlantParams
    from twsbr_jax.sim import batching as B
    from twsbr_jax.sim import rollout as R
    from twsbr_jax.sim import slots as S
    from twsbr_jax.sim.sharding import batched_program, local_devices, pool_program

    devices = local_devices()
    cfg = R.make_config(a.T, 1e-3)
    model = B.cast_tree(PlantParams(), jnp.float64)
    n = a.samples
    mp = np.linspace(1.0, 20.0, n)
    rng = np.random.default_rng(0)

    def pool(gains, push=None):
        g = B.broadcast_tree(gains, n, jnp.float64)
        p = B.broadcast_tree(PlantParams(), n, jnp.float64)._replace(Mp=jnp.asarray(mp))
        s = B.broadcast_tree(R.Scenario(), n, jnp.float64)
        if push is not None:
            amp = np.where(np.arange(n) % 2 == 0, push, 0.0)
            s = s._replace(disturbance=jnp.asarray(amp), disturbance_start=jnp.asarray(rng.uniform(0.0, a.T - 1.0, n)))
        return g, p, s

    search = named_gains(tj.PID, "search")
    cases = {"all fall": pool(tj.PID.default_gains()), "none fall": pool(search),
             "half fall": pool(search, a.push)}
    scan = batched_program(lambda g, p, m, s: R.rollout(tj.PID, cfg, g, p, m, s)[0], devices)
    slots = pool_program(tj.PID, cfg, devices, S.Slots())

    def chunks(f, g, p, s):
        out = []
        for i in range(0, n, a.chunk):
            part = jax.tree_util.tree_map(lambda x: x[i:i + a.chunk], (g, p, s))
            out.append(f(part[0], part[1], model, part[2]))
        return jax.block_until_ready(out)

    results = {}
    for name, (g, p, s) in cases.items():
        if name not in a.cases.split(","):
            continue
        for f in (scan, slots):
            chunks(f, g, p, s)  # compile
        times = {"scan": [], "slots": []}
        for _ in range(a.rounds):
            for label, f in (("scan", scan), ("slots", slots)):
                t = time.perf_counter()
                m = chunks(f, g, p, s)
                times[label].append(time.perf_counter() - t)
        fell = np.concatenate([np.asarray(x.fell) for x in m])
        at = np.concatenate([np.asarray(x.fell_at_s) for x in m])[fell]
        best = {k: min(v) for k, v in times.items()}
        quartiles = [float(q) for q in np.quantile(at, [0.25, 0.5, 0.75])] if len(at) else []
        results[name] = dict(scan_s=best["scan"], slots_s=best["slots"], ratio=best["slots"] / best["scan"],
                             fell=int(fell.sum()), fell_at_quartiles_s=quartiles)
        print(f"{name:10s} scan {best['scan']:7.2f} s  slots {best['slots']:7.2f} s  ratio "
              f"{best['slots'] / best['scan']:.3f}  fell {int(fell.sum())}/{n}"
              + (f", fall times quartiles {results[name]['fell_at_quartiles_s']}" if len(at) else ""),
              flush=True)
    rec = dict(samples=n, T=a.T, chunk=a.chunk, rounds=a.rounds, push_Nm=a.push, devices=len(devices),
               slots=S.Slots()._asdict(),
               machine=dict(platform=platform.platform(), processor=platform.processor() or None),
               results=results)
    pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    path = pathlib.Path(a.out)
    if path.exists():  # another --cases run: keep its cases
        rec["results"] = {**json.loads(path.read_text()).get("results", {}), **results}
    path.write_text(json.dumps(rec, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
