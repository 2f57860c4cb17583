"""The inputs of a plan (twsbr_jax.analysis.inputs): every varying axis with its column's one
declared domain, the fixed columns, grids refused in one wording where distributions are needed.

Covers: twsbr_jax.analysis.inputs, twsbr_jax.model.params, twsbr_jax.sim.rollout,
    twsbr_jax.study.axes, twsbr_jax.study.plan, twsbr_jax.study.planning
"""

from __future__ import annotations

import numpy as np
import pytest

import twsbr_jax as tj
from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.model.params import PlantParams
from twsbr_jax.study.axes import Grid, Normal, Uniform

SIM = tj.SimOptions(T=1.0)


def test_the_inputs_of_a_plan_carry_their_columns_domains():
    plan = tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Normal(1.0, 1.0), R=Uniform(0.09, 0.11)),
                                         scenario=tj.Scenario(theta0=Grid(-0.1, 0.1, 3))), sim=SIM)
    p = plan_inputs(plan)
    assert p.columns == ["Mp_kg", "R_m", "theta0_rad"] and p.fixed["disturbance_Nm"] == 0.0 and not p.noisy
    mass = p.inputs[0]
    assert mass.domain.strict and mass.domain.lower == 0.0  # the body mass's spec
    box = {d.column: d for d in p.box()}
    assert box["Mp_kg"].lo > 0 and box["theta0_rad"].kind == "lin"  # a normal's box clipped to it
    random = p._replace(inputs=p.inputs[:2])
    X = random.from_normal(np.array([[-10.0, 0.0]]))  # far below 0 kg: clipped into the domain
    assert X.shape == (1, 2) and 0 < X[0, 0] < 1e-8 and X[0, 1] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="not a distribution"):
        p.from_normal(np.zeros((1, 3)))


@pytest.mark.parametrize("analysis", ["a fall probability", "a sensitivity analysis"])
def test_a_grid_is_refused_in_one_wording_where_distributions_are_needed(analysis):
    plan = tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Grid(1.0, 3.0, 3))), sim=SIM)
    with pytest.raises(ValueError, match=f"Mp_kg: '1:3:3' is a grid or a set of values; {analysis} is over "
                                         "random axes only: run one estimate per grid point"):
        plan_inputs(plan, random_only=analysis)
