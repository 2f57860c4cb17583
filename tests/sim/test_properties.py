"""Property tests (issue 7): random valid parameters and gains give finite metrics or a flagged
fall, never a NaN in a summary; a vmapped batch equals the loop of single samples.

Covers: twsbr_jax.control.linear, twsbr_jax.control.smc, twsbr_jax.model.params,
    twsbr_jax.sim.batching, twsbr_jax.sim.rollout, twsbr_jax.study.maps
"""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from hypothesis import example, given, settings
from hypothesis import strategies as st

import twsbr_jax as tj
from twsbr_jax.control.linear import linear_stability
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import broadcast_tree, cast_tree
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.rollout import Scenario, make_config, simulate_batch
from twsbr_jax.study.maps import mc_summary

N, T = 4, 0.5
CFG = make_config(T, 1e-3)
pos = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def smc_batch(draw):
    mp = [draw(pos(0.2, 500.0)) for _ in range(N)]
    c = [[draw(pos(0.05, 50.0)) for _ in range(3)] for _ in range(N)]
    eta = [[draw(pos(0.01, 100.0)) for _ in range(3)] for _ in range(N)]
    kv = [draw(pos(0.1, 200.0)) for _ in range(N)]
    dist = [draw(st.floats(-20.0, 20.0)) for _ in range(N)]
    return mp, c, eta, kv, dist


def _inputs(mp, c, eta, kv, dist):
    f = jnp.float64
    g = broadcast_tree(tj.SMC.default_gains(), N, f)
    g = g._replace(c=jnp.asarray(c, f), eta=jnp.asarray(eta, f), k_v=jnp.asarray(kv, f))
    p = PlantParams(*(jnp.broadcast_to(jnp.asarray(x, f), (N,)) for x in PlantParams(Mp=np.asarray(mp))))
    s = broadcast_tree(Scenario(disturbance_start=0.1, disturbance_duration=0.2), N, f)
    s = s._replace(disturbance=jnp.asarray(dist, f))
    return g, p, s


@settings(max_examples=12, deadline=None)
@given(smc_batch())
def test_random_samples_are_finite_or_flagged(batch):
    g, p, s = _inputs(*batch)
    m, _ = simulate_batch(tj.SMC, CFG, g, p, cast_tree(PlantParams(), jnp.float64), s)
    m = jax.device_get(m)
    for name in METRIC_NAMES:
        x = np.asarray(getattr(m, name), float)
        if name == "fell_at_s":
            assert np.array_equal(np.isfinite(x), np.asarray(m.fell))
        else:
            assert np.all(np.isfinite(x)), name
    df = pd.DataFrame({k: np.asarray(getattr(m, k)) for k in METRIC_NAMES})
    df["controller"], df["gains"] = "smc", "random"
    summary = mc_summary(df)
    if (~df.fell).any():
        assert np.all(np.isfinite(summary.drop(columns=["controller", "gains"]).to_numpy(float)))


CHATTER_LIMIT = 1e3  # [N m/s] total variation of C_theta per second: above, a switching limit cycle


@settings(max_examples=4, deadline=None)
@given(smc_batch())
# found by hypothesis: sample 1 (k_v = 89, eta_2 = 18 at 1 kg) is digitally unstable (rho = 3.09)
# and chatters at 1.2e8 N m/s; its rms differed by 2e-4 between the batch and the loop on one
# commit and by 0.7 % on another (bit-equal on others). Samples 0, 2, 3 take the strict branch,
# so every run checks it at least there.
@example(([1.0] * 4, [[1.0, 1.0, 1.0], [1.0, 2.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]],
          [[1.0, 1.0, 1.0], [1.0, 18.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]],
          [1.0, 89.0, 1.0, 1.0], [0.0] * 4))
def test_batch_equals_loop(batch):
    g, p, s = _inputs(*batch)
    model = cast_tree(PlantParams(), jnp.float64)
    m, _ = simulate_batch(tj.SMC, CFG, g, p, model, s)
    for i in range(N):
        pick = lambda tree: jax.tree_util.tree_map(lambda x: x[i], tree)
        one, _ = tj.simulate(tj.SMC, pick(g), pick(p), scenario=pick(s), T=T)
        mi = pick(m)
        rho = float(linear_stability(tj.SMC, pick(g), pick(p), model, CFG.dt).spectral_radius)
        chatter = max(float(mi.chattering_Nm_per_s), float(one.chattering_Nm_per_s))
        if rho < 1.0 and chatter < CHATTER_LIMIT:
            for name in METRIC_NAMES:
                # same per-sample arithmetic; vectorised code may differ by round-off only
                np.testing.assert_allclose(np.asarray(getattr(mi, name)),
                                           np.asarray(getattr(one, name)),
                                           rtol=1e-9, atol=1e-12, err_msg=name)
        else:
            # a digitally unstable loop, or one locked in a switching limit cycle, is chaotic:
            # round-off grows by up to rho per step (README, Reliability), so the batch and the
            # single-sample program (compiled apart, fused differently) agree only in kind; what
            # must hold in each is finite, consistently flagged output
            for res in (mi, one):
                assert np.isfinite(float(res.fell_at_s)) == bool(res.fell)
                for name in METRIC_NAMES:
                    if name != "fell_at_s":
                        assert np.isfinite(float(getattr(res, name))), name
