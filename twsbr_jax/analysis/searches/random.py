"""``random``: uniform draws in unit coordinates (log-uniform on log dims), ``population`` at a
time: the search whose failure to find a violation bounds the violating share (rule of three)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from twsbr_jax.analysis.search import Generation


class RandomSearch:
    """Uniform generations of ``population`` candidates in ``[0, 1]^d``."""

    def __init__(self, d: int, population: int, rng):
        self.d, self.population, self.rng = d, population, rng

    def ask(self, affordable: Callable[[int], int]) -> Generation | None:
        m = affordable(self.population)
        if m == 0:
            return None
        return Generation(self.rng.uniform(size=(m, self.d)), "random")

    def tell(self, generation: Generation, values: np.ndarray, grad=None) -> None:
        pass
