"""The forward engine's scheduling (``slots.run_slots``): early exit of fallen samples, lanes
refilled with the next sample, and a sample's bits independent of how the work is split.

Covers: twsbr_jax.control.lqr, twsbr_jax.control.pid, twsbr_jax.io.store, twsbr_jax.model.params,
    twsbr_jax.sim.batching, twsbr_jax.sim.metrics, twsbr_jax.sim.rollout, twsbr_jax.sim.slots,
    twsbr_jax.study.plan
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import text_sweep

import twsbr_jax as tj
from twsbr_jax.io.store import to_csv_bytes
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim import batching as B
from twsbr_jax.sim import rollout as R
from twsbr_jax.sim import slots as S


def _pool(ctrl, mp, **scen):
    n = len(mp)
    g = B.broadcast_tree(ctrl.default_gains(), n, jnp.float64)
    p = B.broadcast_tree(PlantParams(), n, jnp.float64)._replace(Mp=jnp.asarray(mp, jnp.float64))
    s = B.broadcast_tree(R.Scenario(**scen), n, jnp.float64)
    return g, p, s


@pytest.mark.parametrize("ctrl", [tj.LQR, tj.PID])
def test_slots_agree_with_the_scan_and_with_each_other(ctrl):
    """Table 2's PID falls within 2 s everywhere, the LQR falls above 69.5 kg: falls, refills and
    survivors. Every scheduling gives the same bits; the plain scan of rollout the same metrics
    to round-off (another compiled program: measured 4e-16; 1e-12 leaves room, a real change
    of the loop moves them by far more)."""
    mp = np.linspace(1.0, 120.0, 24)
    cfg = R.make_config(2.5, 1e-3)
    model = B.cast_tree(PlantParams(), jnp.float64)
    g, p, s = _pool(ctrl, mp)
    ref, _ = R.simulate_batch(ctrl, cfg, g, p, model, s)
    runs = [jax.jit(lambda g, p, s, sl=sl: S.run_slots(ctrl, cfg, g, p, model, s, sl))(g, p, s)
            for sl in (S.Slots(8, 500), S.Slots(16, 250), S.Slots(8, 7))]  # 7: a guarded block
    for m in runs[1:]:
        for k in tj.METRIC_NAMES:
            np.testing.assert_array_equal(np.asarray(getattr(m, k)), np.asarray(getattr(runs[0], k)))
    for k in tj.METRIC_NAMES:
        np.testing.assert_allclose(np.asarray(getattr(runs[0], k)), np.asarray(getattr(ref, k)),
                                   rtol=1e-12, atol=0, equal_nan=True)
    # a pool of the first 7 samples alone: the same bits for them (no dependence on neighbours)
    g7, p7, s7 = _pool(ctrl, mp[:7])
    few = jax.jit(lambda g, p, s: S.run_slots(ctrl, cfg, g, p, model, s, S.Slots(8, 500)))(g7, p7, s7)
    for k in tj.METRIC_NAMES:
        np.testing.assert_array_equal(np.asarray(getattr(few, k)), np.asarray(getattr(runs[0], k))[:7])


def test_sweep_rows_do_not_depend_on_chunks_devices_or_slots():
    """A noisy, saturated Monte-Carlo sweep with falls: the same CSV bytes whatever the chunk
    size, the devices and the slots (the old engine differed at 8e-15 between chunk 4 and 16)."""
    kw = dict(mp="2:90:5", samples=3, seed=4, T=1.5, sensor_noise={"theta": "0.01"},
              torque_limit="uniform:2:8", theta0="normal:0:0.3")
    ref = to_csv_bytes(text_sweep("lqr", chunk=16, devices=1, **kw))
    assert to_csv_bytes(text_sweep("lqr", chunk=4, devices=2, **kw)) == ref
    # two samples a device, as in chunks of 4: their compiled programs (each device's pool filled
    # to its 16 lanes, as the chunk of 16's is: sim.slots.pool_size), the samples split otherwise
    assert to_csv_bytes(text_sweep("lqr", chunk=3, devices=2, **kw)) == ref
    # a pool of 20 (the 15 samples and 5 copies of the last) on 16 lanes, refilled, in blocks of 100
    assert to_csv_bytes(text_sweep("lqr", chunk=20, slots=tj.Slots(16, 100), **kw)) == ref


def test_execution_checks_its_slots():
    with pytest.raises(ValueError, match="slots must be at least 1"):
        tj.Execution(slots=tj.Slots(0, 100))
    with pytest.raises(ValueError, match="slots must be a twsbr_jax.Slots"):
        tj.Execution(slots=8)
