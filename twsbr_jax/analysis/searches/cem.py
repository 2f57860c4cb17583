"""``cem``: the cross-entropy method, a Gaussian in unit coordinates (clipped) refitted to the
best tenth of each generation; the first generation is the box's corners, its centre and
uniform draws."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from twsbr_jax.analysis.search import Generation, first_generation


class CrossEntropySearch:
    """Generations of ``population`` candidates from a Gaussian refitted to each one's elite."""

    def __init__(self, d: int, population: int, rng):
        self.d, self.population, self.rng = d, population, rng
        self.mu, self.sd = np.full(d, 0.5), np.full(d, 0.3)
        self.n_elite = max(2, population // 10)
        self.started = False

    def ask(self, affordable: Callable[[int], int]) -> Generation | None:
        if not self.started:
            self.started = True
            return first_generation(self.d, self.rng, affordable(self.population))
        m = affordable(self.population)
        if m == 0:
            return None
        U = np.clip(self.rng.normal(self.mu, self.sd, size=(m, self.d)), 0.0, 1.0 - 1e-12)
        return Generation(U, "cem")

    def tell(self, generation: Generation, values: np.ndarray, grad=None) -> None:
        elite = generation.U[np.argsort(values)[:self.n_elite]]
        self.mu = 0.3 * self.mu + 0.7 * elite.mean(axis=0)
        self.sd = np.maximum(0.3 * self.sd + 0.7 * elite.std(axis=0), 0.02)
