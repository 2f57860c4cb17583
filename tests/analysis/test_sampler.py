"""The fall-probability estimators' sampler: rows of standard-normal coordinates mapped to the
plan's random inputs and simulated, each on a fresh sample index, counted; the same coordinates at
the same sample indices give the same robustness.

Covers: twsbr_jax.analysis.estimators.sampler
"""

import numpy as np

import twsbr_jax as tj
from twsbr_jax.analysis.estimators.sampler import NormalSampler
from twsbr_jax.analysis.evaluator import plan_requirements
from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.model.params import PlantParams
from twsbr_jax.study.axes import Normal


def test_the_sampler_counts_simulations_and_is_reproducible():
    plan = tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Normal(2.0, 0.5))), sim=tj.SimOptions(T=0.2))
    plan, _ = plan_requirements(plan)
    inputs = plan_inputs(plan, random_only="a fall probability")
    s = NormalSampler(plan, inputs, batch=2, offset=5)
    ticks = []
    s.tick = ticks.append
    Z = np.array([[0.0], [1.0], [-1.0]])
    g = s(Z)
    assert g.shape == (3,) and np.all(np.isfinite(g)) and s.spent() == 3 and ticks == [2, 1]
    assert s.next == 8 and len(s(np.zeros((0, 1)))) == 0
    again = NormalSampler(plan, inputs, batch=2, offset=5)(Z)
    assert np.array_equal(g, again)
