"""``gradient``: multi-start projected Adam in unit coordinates with exact gradients of the
smooth robustness through the closed loop (forward or reverse mode, the cheaper for the box:
``twsbr_jax.analysis.evaluator.gradient_mode``); the starts are the best of a first generation
as ``cem``'s; set dims are held at each start's values, which enumerate the sets' product where
it fits. A step is asked only while it leaves one simulation of the budget: the worst point's
forward re-run (``twsbr_jax.analysis.worst``), so the search never spends more than its budget."""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np

from twsbr_jax.analysis.search import Generation, first_generation
from twsbr_jax.study.box import Dim


class GradientSearch:
    """``starts`` candidates (a multiple of the devices) moved by Adam with step ``lr``; the first
    generation holds ``first`` candidates."""

    def __init__(self, dims: list[Dim], starts: int, first: int, lr: float, rng):
        self.dims, self.n, self.first, self.lr, self.rng = dims, starts, first, lr, rng
        self.U: Any = None
        self.sets: dict = {}
        self.opt: Any = None
        self.state: Any = None

    def ask(self, affordable: Callable[[int], int]) -> Generation | None:
        if self.U is None:
            return first_generation(len(self.dims), self.rng, affordable(self.first))
        if affordable(self.n + 1) < self.n + 1:  # the step and the worst point's re-run
            return None
        return Generation(self.U, "gradient", self.sets)

    def tell(self, generation: Generation, values: np.ndarray, grad=None) -> None:
        import jax.numpy as jnp

        if generation.sets is None:  # the first generation: the best of it start
            self._start(generation.U, values)
            return
        grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
        upd, self.state = self.opt.update(grad, self.state)
        self.U = jnp.clip(self.U + upd, 0.0, 1.0 - 1e-12)

    def _start(self, U0: np.ndarray, v0: np.ndarray) -> None:
        import jax.numpy as jnp
        import optax

        n, dims = self.n, self.dims
        starts = U0[np.argsort(v0)[:n]]
        if len(starts) < n:
            starts = np.vstack([starts, self.rng.uniform(size=(n - len(starts), len(dims)))])
        set_dims = [j for j, d in enumerate(dims) if d.kind == "set"]
        if set_dims:  # enumerate the sets' product over the starts where it fits
            combos = list(itertools.product(*[range(len(dims[j].values)) for j in set_dims]))
            if len(combos) <= n:
                for i in range(n):
                    for j, c in zip(set_dims, combos[i % len(combos)]):
                        starts[i, j] = (c + 0.5) / len(dims[j].values)
        self.opt = optax.adam(self.lr)
        self.U = jnp.asarray(starts)
        self.state = self.opt.init(self.U)
        self.sets = {dims[j].column: jnp.asarray(dims[j].to_values(np.asarray(self.U[:, j]))) for j in set_dims}
