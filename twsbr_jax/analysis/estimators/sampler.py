"""The robustness of rows of standard-normal coordinates: what every fall-probability estimator
draws (``twsbr_jax.analysis.rare``)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from twsbr_jax.analysis.evaluator import Evaluator
from twsbr_jax.analysis.inputs import PlanInputs


class NormalSampler:
    """Robustness of rows of standard-normal coordinates (a column per random input of
    ``inputs``, mapped by each axis's ``from_normal``), each simulation with its own fresh sample
    index (its noise realisation) from ``offset`` on: ``batch`` rows a compiled program. A
    non-finite robustness is a violation (-1)."""

    def __init__(self, plan, inputs: PlanInputs, batch: int, offset: int):
        self.ev = Evaluator(plan, inputs.fixed)
        self.inputs, self.batch, self.next = inputs, batch, offset
        self.simulations = 0
        self.tick: Callable[[int], object] = lambda n: None

    def spent(self) -> int:
        """The simulations run so far."""
        return self.simulations

    def _counted(self, df, start: int) -> None:
        self.simulations += len(df)
        self.tick(len(df))

    def __call__(self, Z: np.ndarray) -> np.ndarray:
        n = len(Z)
        idx = (self.next + np.arange(n)) % 2**32
        self.next += n
        X = self.inputs.from_normal(Z)
        rows = self.ev.rows(n, {c: X[:, j] for j, c in enumerate(self.inputs.columns)}, sample=idx)
        g = self.ev.run(rows, self.batch, self._counted)["robustness"].to_numpy() if n else np.zeros(0)
        return np.where(np.isfinite(g), g, -1.0)
