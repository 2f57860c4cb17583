"""The fall-probability estimators' loop, written once: an estimator (``mc``, ``subset``,
``ce``) is a generator in the ask/tell shape: it yields a batch of standard-normal rows (``ask``),
is sent their robustness (``tell``), and returns its :class:`~.options.Estimate`; the
simulations spent so far (the budget's count, a pilot's included) it reads from ``spent()``."""

from __future__ import annotations

from collections.abc import Callable, Generator

import numpy as np

from twsbr_jax.analysis.estimators.options import Estimate

#: An estimator: yields batches ``Z``, is sent their robustness, returns its estimate.
Draws = Generator[np.ndarray, np.ndarray, Estimate]
#: The simulations spent so far.
Spent = Callable[[], int]


def estimate(draws: Generator[np.ndarray, np.ndarray, object], value: Callable[[np.ndarray], np.ndarray]):
    """Run an estimator: each batch it asks for valued by ``value`` and told back, until it
    returns; its return value."""
    try:
        Z = next(draws)
        while True:
            Z = draws.send(value(Z))
    except StopIteration as stop:
        return stop.value
