"""The falsification scoreboard's accounting (benchmarks/worst_case_scoreboard.py): simulations to
the first violation with each gradient-step candidate before it counted at its cost, read from a
gradient search's history (its ``stage`` and ``robustness`` columns), and the seeds falsified
within a budget so counted.

Covers: twsbr_jax.analysis.search, twsbr_jax.analysis.worst
"""

import importlib.util

import pandas as pd
from helpers import ROOT

import twsbr_jax as tj
from twsbr_jax.study.axes import Uniform

spec = importlib.util.spec_from_file_location("twsbr_scoreboard", ROOT / "benchmarks" / "worst_case_scoreboard.py")
sb = importlib.util.module_from_spec(spec)
spec.loader.exec_module(sb)


def _history(rows):
    return pd.DataFrame([{"stage": s, "robustness": v} for s, v in rows])


def test_gradient_steps_before_the_first_violation_count_at_their_cost():
    hist = _history([("first", 0.3), ("first", 0.2), ("gradient", 0.1), ("gradient", 0.05), ("gradient", -0.01),
                     ("gradient", -0.2)])
    assert sb.weighted_first(hist, 2.5) == 2 + 3 * 2.5  # the violating step candidate counted too
    assert sb.weighted_first(hist, 1.0) == 5 == sb._sequential_first(hist)
    assert sb.weighted_first(_history([("first", 0.3)]), 2.5) is None
    runs = [dict(violated=True, simulations=9, first_violation_at=5, sequential=5, weighted_first=9.5, budget=9,
                 wall_s=1.0, backward=4, robustness=-0.01),
            dict(violated=True, simulations=9, first_violation_at=2, sequential=2, weighted_first=2.0, budget=9,
                 wall_s=1.0, backward=0, robustness=-0.02)]
    s = sb.summarise(runs)
    assert s["falsification_rate"] == 1.0 and s["falsified_within_budget_weighted"] == 1  # 9.5 > 9
    assert s["mean_first_violation_weighted"] == 5.75 and s["mean_first_violation_sequential"] == 3.5


def test_a_gradient_search_history_has_the_stages_the_weighting_reads():
    """A search that finds nothing (no-fall over 0.3 s of a light body): a first generation, then
    steps, and no first violation to weigh."""
    plan = tj.plan_sweep("lqr", tj.Space(plant=tj.PlantParams(Mp=Uniform(2.0, 4.0))), sim=tj.SimOptions(T=0.3))
    r = tj.worst_case(plan, tj.Search(method="gradient", budget=20, population=4, seed=0))
    stages = set(r.history["stage"])
    assert stages == {"first", "gradient"} and r.backward > 0
    assert sb.weighted_first(r.history, 2.0) is None and not r.violated
