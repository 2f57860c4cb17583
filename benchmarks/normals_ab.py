"""The noise generator's alternatives that issue 12's third round tried (benchmarks/README.md).

``python benchmarks/normals_ab.py ab`` times, in one round robin (order reversed every other
round, best of ``--rounds``), the ``twsbr bench --hardware`` LQR program (4,096 robots, T = 3 s,
all local devices) with ``hardware.standard_normals`` replaced by each alternative, against the
ideal loop: the current generator, the stand-in of ``hardware_cost.py``, one radius for all
eight normals (chi-square 8 and Dirichlet shares), each pair its own chain, and the stacked sine.
``python benchmarks/normals_ab.py micro`` times the generator alone, and a 2^16-entry quantile
table indexed by the same hash, in a scan that adds the eight draws to eight carried values
(one device). ``--unroll2`` adds the loop unrolled twice to ``ab``. Prints ratios; writes nothing.
Every alternative except the stand-in draws exact N(0, 1) variates; only the current generator
is the model (docs/model.md §12.2).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np


def alternatives(H, jnp):
    U = np.uint32

    def base_of(key, k):
        return H._mix(key[0] ^ H._mix(key[1] + H._c(0x9E3779B9) * jnp.asarray(k).astype(U)))

    def bits(base, js):
        return H._mix(jnp.stack([base + H._c(0x632BE5AB * (j + 1)) for j in js])) >> 8

    def sin_turn(m):  # sin(2 pi m 2^-24), quadrant from the integer
        from twsbr_jax.core.trig import kernels

        q = (m + U(1 << 21)) >> 22
        x = (m - (q << 22)).astype(jnp.int32).astype(jnp.float32) * np.float32(2 * math.pi * 2.0 ** -24)
        s, c = kernels(x)
        v = jnp.where((q & U(1)) == U(1), c, s)
        return jnp.where((q & U(2)) == U(2), -v, v)

    def one_radius(key, k, channels=H.CHANNELS):
        base = base_of(key, k)

        def uni(j):
            return (H._mix(base + H._c(0x632BE5AB * (j + 1))) >> 8).astype(jnp.float32) * np.float32(2.0 ** -24)

        u = [uni(j) + np.float32(2.0 ** -24) for j in range(4)]
        r2 = np.float32(-2.0) * H._log32((u[0] * u[1]) * (u[2] * u[3]))  # chi-square, 8 dof
        a, b, c = uni(4), uni(5), uni(6)
        lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
        mid, top = jnp.minimum(hi, c), jnp.maximum(hi, c)
        bot, mid = jnp.minimum(lo, mid), jnp.maximum(lo, mid)
        shares = (bot, mid - bot, top - mid, 1.0 - top)  # Dirichlet(1, 1, 1, 1)
        s, cs = H._sincos_turn(bits(base, range(7, 11)) + U(1))
        out = {}
        for i in range(4):
            rho = jnp.sqrt(r2 * shares[i])
            out[H.CHANNELS[2 * i]], out[H.CHANNELS[2 * i + 1]] = rho * cs[i], rho * s[i]
        return {ch: out[ch] for ch in channels}

    def per_pair(key, k, channels=H.CHANNELS):
        base = base_of(key, k)
        out = {}
        for i in range(4):
            b0 = H._mix(base + H._c(0x632BE5AB * (2 * i + 1))) >> 8
            b1 = H._mix(base + H._c(0x632BE5AB * (2 * i + 2))) >> 8
            r = jnp.sqrt(np.float32(-2.0) * H._log32((b0.astype(jnp.float32) + 1.0) * np.float32(2.0 ** -24)))
            out[H.CHANNELS[2 * i]] = r * sin_turn(b1 + U(1) + U(1 << 22))
            out[H.CHANNELS[2 * i + 1]] = r * sin_turn(b1 + U(1))
        return {ch: out[ch] for ch in channels}

    def stacked_sine(key, k, channels=H.CHANNELS):
        base = base_of(key, k)
        u = (bits(base, [0, 2, 4, 6]).astype(jnp.float32) + 1.0) * np.float32(2.0 ** -24)
        r = jnp.sqrt(np.float32(-2.0) * H._log32(u))
        m = bits(base, [1, 3, 5, 7]) + U(1)
        n8 = jnp.concatenate([r, r]) * sin_turn(jnp.concatenate([m + U(1 << 22), m]))
        out = {}
        for i in range(4):
            out[H.CHANNELS[2 * i]], out[H.CHANNELS[2 * i + 1]] = n8[i], n8[4 + i]
        return {ch: out[ch] for ch in channels}

    return dict(one_radius=one_radius, per_pair=per_pair, stacked_sine=stacked_sine)


def ab(args) -> None:
    import jax

    import twsbr_jax

    twsbr_jax.configure_cpu()
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from hardware_cost import round_robin, stand_in_normals

    from twsbr_jax.model import hardware as H
    from twsbr_jax.sim import bench

    alts = alternatives(H, jnp)
    draws = {"current": H.standard_normals, "stand_in": stand_in_normals, **alts}
    dtype = getattr(jnp, args.dtype)
    preps = {"ideal": bench.prepare_engine("lqr", 4096, 3.0, 1e-3, dtype)}
    original, make_config = H.standard_normals, bench.make_config
    runs = [(name, draw, False) for name, draw in draws.items()]
    if args.unroll2:
        runs.append(("current_unroll2", original, True))
    for name, draw, unroll2 in runs:
        H.standard_normals = draw
        if unroll2:
            bench.make_config = lambda T, dt, **kw: make_config(T, dt, unroll=2, **kw)
        try:
            preps[name] = bench.prepare_engine("lqr", 4096, 3.0, 1e-3, dtype, hardware=True)
        finally:
            H.standard_normals, bench.make_config = original, make_config
    for p in preps.values():
        p.run()
    times = round_robin(preps, args.rounds)
    for name, p in preps.items():
        ca = p.compiled.cost_analysis()
        ca = ca[0] if isinstance(ca, list) else ca
        print(f"{name:16s} x{min(times[name]) / min(times['ideal']):.3f}  "
              f"{ca.get('flops', 0) / p.padded_samples:.0f} XLA flops per robot-period")


def micro(args) -> None:
    from statistics import NormalDist

    import jax

    import twsbr_jax

    twsbr_jax.configure_cpu()
    import jax.numpy as jnp

    from twsbr_jax.model import hardware as H

    n, T = 4096, 3000
    table = jnp.asarray([NormalDist().inv_cdf((i + 0.5) / 2 ** 16) for i in range(2 ** 16)], jnp.float32)

    def current(key, k):
        d = H.standard_normals(key, k)
        return [d[c] for c in H.CHANNELS]

    def quantile_table(key, k):
        base = H._mix(key[0] ^ H._mix(key[1] + H._c(0x9E3779B9) * k.astype(np.uint32)))
        h = H._mix(jnp.stack([base + H._c(0x632BE5AB * (j + 1)) for j in range(8)]))
        z = jnp.take(table, (h >> 16).astype(jnp.int32), mode="clip")
        return [z[j] for j in range(8)]

    def program(draw):
        def one(key, x0):
            def body(c, k):
                z = draw(key, k)
                return tuple(c[j] * 0.999 + 0.001 * z[j] + 1e-3 * c[(j + 1) % 8] for j in range(8)), None
            return jax.lax.scan(body, x0, jnp.arange(T))[0]
        return jax.jit(jax.vmap(one))

    keys = jnp.asarray(np.random.default_rng(0).integers(0, 2 ** 31, (n, 2)).astype(np.uint32))
    x0 = tuple(jnp.zeros((n,), jnp.float32) for _ in range(8))
    fns = {"current": program(current), "quantile_table": program(quantile_table)}
    for f in fns.values():
        jax.block_until_ready(f(keys, x0))
    best = {k: math.inf for k in fns}
    for r in range(args.rounds):
        for name, f in (fns.items() if r % 2 == 0 else reversed(fns.items())):
            t = time.perf_counter()
            jax.block_until_ready(f(keys, x0))
            best[name] = min(best[name], time.perf_counter() - t)
    for name, t in best.items():
        print(f"{name:16s} {t / (n * T) * 1e9:.1f} ns per robot-period for eight normals (one device)")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("ab", "micro"))
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--unroll2", action="store_true")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
    (ab if args.what == "ab" else micro)(args)


if __name__ == "__main__":
    main()
