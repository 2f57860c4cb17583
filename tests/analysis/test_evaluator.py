"""The batched evaluation the analyses share: unit coordinates to column values, the box's bounds
as the gradient program takes them, a plan's requirements, and a short run of table rows on the
sweep's slot program.

Covers: twsbr_jax.analysis.evaluator
"""

import math

import numpy as np
import pytest

import twsbr_jax as tj
from twsbr_jax.analysis.evaluator import Evaluator, box_bounds, plan_requirements, unit_values
from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.model.params import PlantParams
from twsbr_jax.study.axes import Uniform
from twsbr_jax.study.box import Dim

DIMS = [Dim("Mp_kg", "lin", 1.0, 5.0), Dim("R_m", "log", 0.05, 0.2),
        Dim("delay_steps", "set", 0.0, 2.0, (0.0, 2.0))]


def test_unit_values_and_box_bounds():
    U = np.array([[0.0, 0.0, 0.1], [0.5, 1.0, 0.9]])
    v = unit_values(DIMS, U)
    assert v["Mp_kg"].tolist() == [1.0, 3.0] and v["delay_steps"].tolist() == [0.0, 2.0]
    assert v["R_m"] == pytest.approx([0.05, 0.2])
    lo, hi = box_bounds(DIMS)  # set dims left out, log dims as logarithms
    assert lo.tolist() == [1.0, math.log(0.05)] and hi.tolist() == [5.0, math.log(0.2)]


def _plan(**kw):
    return tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Uniform(1.0, 3.0))),
                         sim=tj.SimOptions(T=0.2), **kw)


def test_plan_requirements_default_to_no_fall():
    plan, texts = plan_requirements(_plan())
    assert texts == ("no-fall",) and tuple(plan.requirements) == ("no-fall",)


def test_rows_run_in_chunks_with_every_metric_and_the_robustness():
    plan, _ = plan_requirements(_plan())
    ev = Evaluator(plan, plan_inputs(plan).fixed)  # the columns not searched: fixed
    rows = ev.rows(3, {"Mp_kg": np.array([1.0, 2.0, 3.0])}, sample=np.arange(3))
    assert len(rows) == 3 and rows["Mp_kg"].tolist() == [1.0, 2.0, 3.0]
    seen = []
    out = ev.run(rows, 2, lambda df, start: seen.append((len(df), start)))
    assert seen == [(2, 0), (1, 2)] and len(out) == 3
    assert np.all(np.isfinite(out["robustness"])) and not out["fell"].any()
