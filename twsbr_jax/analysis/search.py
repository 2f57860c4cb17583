"""The worst-case search's loop, written once for every method: a strategy (``random``, ``cem``,
``gradient``: ``twsbr_jax.analysis.searches``) proposes a generation of candidates (``ask``), the
:class:`Objective` values them on the :class:`~twsbr_jax.analysis.evaluator.Evaluator` and
counts the simulations against the budget, the strategy takes the values (``tell``), and the
:class:`History` records every candidate, the best found and the first violation."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import numpy as np
import pandas as pd

from twsbr_jax.analysis.evaluator import Evaluator, box_bounds, gradient_mode, unit_values
from twsbr_jax.core import validate
from twsbr_jax.study.box import Dim

METHODS = ("auto", "gradient", "cem", "random")


@dataclasses.dataclass(frozen=True)
class Search:
    """How a worst case is searched (``twsbr_jax.analysis.worst``). Checked when built."""

    method: str = "auto"
    budget: int = 1500  # forward simulations of one candidate
    population: int = 64  # candidates per generation (gradient: starts)
    temperature: float = 0.01  # of the smooth robustness the gradient follows
    lr: float = 0.05  # Adam's step in unit coordinates
    realisations: int = 1  # noise realisations per candidate
    quantile: float | None = None  # with realisations > 1: the chance-constrained value
    spread: int = 16  # realisations at the worst point (with sensor noise)
    seed: int = 0  # of the search's own draws
    stop_at_violation: bool = False
    checkpoint: int = 500  # steps per rematerialised block of the gradient

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        object.__setattr__(self, "budget", validate.count("budget", self.budget))
        object.__setattr__(self, "population", validate.count("population", self.population))
        object.__setattr__(self, "realisations", validate.count("realisations", self.realisations))
        object.__setattr__(self, "spread", validate.count("spread", self.spread))
        object.__setattr__(self, "seed", validate.integer("seed", self.seed, minimum=0))
        object.__setattr__(self, "checkpoint", validate.count("checkpoint", self.checkpoint))
        object.__setattr__(self, "temperature", validate.positive("temperature", self.temperature))
        object.__setattr__(self, "lr", validate.positive("lr", self.lr))
        if self.quantile is not None:
            q = validate.finite("quantile", self.quantile)
            if not 0.0 <= q <= 1.0:
                raise ValueError(f"quantile must be in [0, 1], got {self.quantile!r}")
            object.__setattr__(self, "quantile", q)
            if self.budget < self.realisations:
                raise ValueError(f"a budget of {self.budget} does not pay for one candidate valued "
                                 f"over {self.realisations} realisations")


class Generation(NamedTuple):
    """Candidates proposed by a strategy: ``U`` in unit coordinates, the ``stage`` the history
    records; ``sets`` (a gradient step): the set dims' values, valued with their gradient."""

    U: Any
    stage: str
    sets: dict | None = None


class Strategy(Protocol):
    """A search in the ask/tell shape: ``ask(affordable)`` proposes the next generation (None:
    the search is over), ``affordable(n)`` being how many of ``n`` candidates the budget still
    pays for; ``tell`` takes its values (and gradients, for a gradient generation)."""

    def ask(self, affordable: Callable[[int], int]) -> Generation | None: ...

    def tell(self, generation: Generation, values: np.ndarray, grad: Any = None) -> None: ...


class Objective:
    """Candidates valued on the evaluator: a candidate's robustness on noise realisation 0, or
    the ``quantile`` of it over ``realisations`` (each counted as a simulation); gradient steps
    on the gradient program. Counts ``simulations`` and ``backward`` passes."""

    def __init__(self, ev: Evaluator, dims: list[Dim], search: Search):
        self.ev, self.dims, self.search = ev, dims, search
        self.simulations = 0
        self.backward = 0
        self.per = search.realisations if search.quantile is not None else 1  # simulations a candidate
        self._programs: dict[int, Any] = {}

    def affordable(self, n: int) -> int:
        """How many of ``n`` candidates the budget still pays for."""
        return max(0, min(n, (self.search.budget - self.simulations) // self.per))

    def rows(self, U: np.ndarray, sample: int | np.ndarray = 0) -> pd.DataFrame:
        return self.ev.rows(len(U), unit_values(self.dims, U), sample)

    def point(self, u: np.ndarray) -> dict:
        """``{column: value}`` of a candidate."""
        return {c: float(v[0]) for c, v in unit_values(self.dims, u[None, :]).items()}

    def _run(self, rows: pd.DataFrame) -> np.ndarray:
        return self.ev.run(rows, self.search.population * self.search.realisations)["robustness"].to_numpy()

    def evaluate(self, U: np.ndarray) -> np.ndarray:
        """Each candidate's value (class docstring)."""
        return self.evaluate_values(len(U), unit_values(self.dims, U))

    def evaluate_values(self, n: int, values: dict[str, np.ndarray]) -> np.ndarray:
        """The values of ``n`` candidates given by their columns' ``values`` (as :meth:`evaluate`)."""
        K, q = self.search.realisations, self.search.quantile
        if K == 1 or q is None:
            r = self._run(self.ev.rows(n, values, 0))
            self.simulations += n
            return r
        rows = pd.concat([self.ev.rows(n, values, k) for k in range(K)], ignore_index=True)
        r = self._run(rows)
        self.simulations += len(rows)
        return np.quantile(r.reshape(K, n), q, axis=0)

    def gradient(self, U, sets: dict):
        """``(exact robustness, d smooth robustness / dU)`` of the candidates ``U`` (a jax array),
        in the cheaper mode for the box (:func:`~twsbr_jax.analysis.evaluator.gradient_mode`)."""
        import jax.numpy as jnp

        n = len(U)
        if n not in self._programs:
            s = self.search
            lo, hi = (jnp.asarray(b) for b in box_bounds(self.dims))
            program = self.ev.gradient_program(self.dims, n, s.temperature, s.checkpoint,
                                               mode=gradient_mode(self.dims))
            self._programs[n] = (program, lo, hi)
        program, lo, hi = self._programs[n]
        (_, exact), grad = program(U, sets, lo, hi)
        self.simulations += n
        self.backward += n
        return np.asarray(exact), grad

    def spread(self, u: np.ndarray) -> dict:
        """The robustness over ``spread`` noise realisations at ``u`` (a report on the chosen point,
        outside the budget: not counted in ``simulations``)."""
        K = self.search.spread
        r = self._run(self.rows(np.repeat(u[None, :], K, axis=0), np.arange(K)))
        return dict(realisations=K, min=float(r.min()), q10=float(np.quantile(r, 0.1)),
                    median=float(np.median(r)), max=float(r.max()),
                    violated_share=float(np.mean(r < 0)))


class History:
    """Every candidate valued (``rows``), the best value and point (``best``) and the simulations
    up to the first violation (``first``)."""

    def __init__(self, objective: Objective, method: str):
        self.objective, self.method = objective, method
        self.rows: list[dict] = []
        self.best: tuple[float, np.ndarray | None] = (math.inf, None)  # value and point
        self.first: int | None = None
        self.generation = 0

    def add(self, U, values, stage: str) -> None:
        ob = self.objective
        start = ob.simulations - ob.per * len(U)  # before this generation
        for i, (u, v) in enumerate(zip(U, values)):
            v = float(v)
            if v < self.best[0] or self.best[1] is None:
                self.best = (v, np.array(u))
            if v < 0 and self.first is None:  # counted in the generation's order, one at a time
                self.first = start + ob.per * (i + 1)
            self.rows.append(dict(method=self.method, stage=stage, generation=self.generation,
                                  simulations=ob.simulations, robustness=v,
                                  best=self.best[0], **ob.point(np.asarray(u))))
        self.generation += 1

    def done(self) -> bool:
        s = self.objective.search
        return self.objective.simulations >= s.budget or (s.stop_at_violation and self.best[0] < 0)


def run_search(strategy: Strategy, objective: Objective, history: History,
               each: Callable[[], None] | None = None) -> None:
    """Ask, value, tell and record until the budget is spent, the strategy has no more to ask,
    or (``stop_at_violation``) a violation is found; ``each()`` after every generation."""
    while not history.done():
        gen = strategy.ask(objective.affordable)
        if gen is None:
            break
        if gen.sets is None:
            values, grad = objective.evaluate(gen.U), None
        else:
            values, grad = objective.gradient(gen.U, gen.sets)
        history.add(np.asarray(gen.U), values, gen.stage)
        strategy.tell(gen, values, grad)
        if each is not None:
            each()


def corners(d: int, rng, limit: int) -> np.ndarray:
    """The box's centre and its corners (``limit`` random ones where there are more)."""
    lo_hi = [(0.0, 1.0 - 1e-12) for _ in range(d)]
    if 2 ** d <= limit:
        pts = np.asarray(list(itertools.product(*lo_hi)), float)
    else:
        pts = rng.integers(0, 2, size=(limit, d)).astype(float) * (1.0 - 1e-12)
    return np.vstack([np.full((1, d), 0.5), pts])


def first_generation(d: int, rng, size: int) -> Generation:
    """``size`` candidates: the box's centre and corners, then uniform draws."""
    C = corners(d, rng, max(size // 2, 1))[:size]
    return Generation(np.vstack([C, rng.uniform(size=(max(size - len(C), 0), d))]), "first")
