"""The gradient worst-case search's strategy (ask / tell, no simulation here): the first
generation, the best of it as the starts, set dims enumerated over the starts, and Adam steps that
stay in the unit box and go down the gradient.

Covers: twsbr_jax.analysis.searches.gradient
"""

import numpy as np

from twsbr_jax.analysis.searches.gradient import GradientSearch
from twsbr_jax.study.box import Dim

DIMS = [Dim("Mp_kg", "lin", 1.0, 5.0), Dim("delay_steps", "set", 0.0, 2.0, (0.0, 1.0, 2.0))]


def test_the_starts_are_the_best_of_the_first_generation_and_adam_goes_downhill():
    s = GradientSearch(DIMS, starts=3, first=8, lr=0.05, rng=np.random.default_rng(0))
    g0 = s.ask(lambda n: n)
    assert g0.stage == "first" and g0.U.shape == (8, 2) and g0.sets is None
    values = g0.U[:, 0].copy()
    s.tell(g0, values)
    g1 = s.ask(lambda n: n)
    assert g1.stage == "gradient" and g1.U.shape == (3, 2)
    assert np.allclose(np.sort(np.asarray(g1.U[:, 0])), np.sort(g0.U[:, 0])[:3])
    assert sorted(np.asarray(g1.sets["delay_steps"]).tolist()) == [0.0, 1.0, 2.0]  # the sets enumerated
    before = np.asarray(g1.U).copy()
    s.tell(g1, None, grad=np.tile([1.0, 0.0], (3, 1)))
    after = np.asarray(s.U)
    assert np.all(after[:, 0] <= before[:, 0]) and np.all((after >= 0.0) & (after < 1.0))
    assert np.array_equal(after[:, 1], before[:, 1])  # no gradient, no move


def test_a_search_out_of_budget_stops():
    s = GradientSearch(DIMS, starts=4, first=4, lr=0.1, rng=np.random.default_rng(1))
    g0 = s.ask(lambda n: n)
    s.tell(g0, np.arange(4.0))
    assert s.ask(lambda n: n - 1) is None
