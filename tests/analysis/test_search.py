"""The worst-case search's loop and strategies (twsbr_jax.analysis.search, .searches) on a closed
form instead of the simulator: ask/tell, the budget, the history's best and first violation.

Covers: twsbr_jax.analysis.search, twsbr_jax.analysis.searches.cem,
    twsbr_jax.analysis.searches.random
"""

from __future__ import annotations

import numpy as np

from twsbr_jax.analysis.search import History, run_search
from twsbr_jax.analysis.searches.cem import CrossEntropySearch
from twsbr_jax.analysis.searches.random import RandomSearch
from twsbr_jax.analysis.worst import Search


class Bowl:
    """An objective whose value is ``|u - (0.9, 0.1)| - 0.05`` (negative: a violation)."""

    def __init__(self, search: Search):
        self.search, self.simulations, self.per = search, 0, 1

    def affordable(self, n: int) -> int:
        return max(0, min(n, self.search.budget - self.simulations))

    def evaluate(self, U):
        self.simulations += len(U)
        return np.linalg.norm(U - np.array([0.9, 0.1]), axis=1) - 0.05

    def point(self, u):
        return {"a": float(u[0]), "b": float(u[1])}


def _search(strategy, search):
    ob = Bowl(search)
    history = History(ob, "test")
    ticks = []
    run_search(strategy, ob, history, lambda: ticks.append(ob.simulations))
    return ob, history, ticks


def test_cem_finds_the_violation_within_its_budget_and_records_every_candidate():
    search = Search(method="cem", budget=200, population=20)
    ob, history, ticks = _search(CrossEntropySearch(2, 20, np.random.default_rng(0)), search)
    assert ob.simulations == 200 and len(history.rows) == 200 and ticks[-1] == 200
    assert history.rows[0]["stage"] == "first" and history.rows[-1]["stage"] == "cem"
    assert history.best[0] < 0 and np.allclose(history.best[1], [0.9, 0.1], atol=0.05)
    first = history.first
    assert first is not None and history.rows[first - 1]["robustness"] < 0
    assert all(r["robustness"] >= 0 for r in history.rows[:first - 1])


def test_a_search_stops_at_the_first_violation_when_asked():
    search = Search(method="random", budget=10_000, population=10, stop_at_violation=True)
    ob, history, _ = _search(RandomSearch(2, 10, np.random.default_rng(1)), search)
    assert history.best[0] < 0 and ob.simulations < 10_000
    assert ob.simulations - history.first < 10  # the generation of the first violation ended it


def test_the_budget_cuts_the_last_generation():
    search = Search(method="random", budget=25, population=10)
    ob, history, ticks = _search(RandomSearch(2, 10, np.random.default_rng(2)), search)
    assert ticks == [10, 20, 25] and len(history.rows) == 25
