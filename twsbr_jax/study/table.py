"""A sweep's sample table: one row per sample, a column per axis, each row a function of its
index alone (so a part of the table is the same rows as the whole's, and no sweep builds it
whole). :class:`TableLayout` is the table without its rows."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.study import uncertainty
from twsbr_jax.study.axes import Axis, check_positive, draw
from twsbr_jax.study.lowering import LoweredPlan


def _layout(axes: dict[str, Axis], samples: int, replicate: bool):
    """``(grid columns, their sizes, random columns, repeats per grid point)`` of a table."""
    grid_cols = [c for c in axes if not axes[c].random]
    rand_cols = [c for c in axes if axes[c].random]
    n_mc = samples if rand_cols or replicate else 1
    return grid_cols, [len(axes[c].points()) for c in grid_cols], rand_cols, n_mc


def sample_count(axes: dict[str, Axis], samples: int, replicate: bool = False) -> int:
    """The number of rows of :func:`sample_table`, without building it (exact, any size)."""
    _, shape, _, n_mc = _layout(axes, samples, replicate)
    return math.prod(shape) * n_mc


def plan_count(low: LoweredPlan, samples: int) -> int:
    """The number of samples of a plan from its lowered form (:func:`~twsbr_jax.study.lowering.parse_plan`:
    sensor noise replicates the grid points ``samples`` times, as any random axis does)."""
    return sample_count(low.columns, samples, uncertainty.needs_noise_replicates(low.axes))


def sample_table(axes: dict[str, Axis], samples: int, seed: int,
                 replicate: bool = False, start: int = 0, stop: int | None = None) -> pd.DataFrame:
    """One row per sample, a column per axis (``{column: axis}``, in the columns' order): the
    product of the deterministic axes (the last varying fastest), each point repeated
    ``samples`` times when any axis is random or ``replicate`` (sensor noise: each sample its own
    realisation). A random axis's value is drawn per sample from ``seed``, its column and the
    sample index (:func:`twsbr_jax.study.axes.draw`). ``start, stop``: only those rows (each
    row is a function of its index alone, so a part of the table is the same rows as the whole's)."""
    grid_cols, shape, rand_cols, n_mc = _layout(axes, samples, replicate)
    n = math.prod(shape) * n_mc
    index = np.arange(start, n if stop is None else min(stop, n))
    points = np.unravel_index(index // n_mc, shape) if shape else ()
    data = {c: axes[c].points()[i] for c, i in zip(grid_cols, points)}
    for c in rand_cols:
        data[c] = draw(axes[c], seed, c, index)
    df = pd.DataFrame({c: data[c] for c in axes})
    df.insert(0, "seed", seed)
    df.insert(0, "sample", index)
    return df


class TableLayout(NamedTuple):
    """A sweep's sample table without its rows: its axes (``columns``), Monte-Carlo ``samples``
    per grid point, ``seed``, ``replicate`` (sensor noise), the controller and gain-set names of
    every row, and the drawn columns whose values need a range check (``checks``: ``(column,
    axis text, spec)``, a spec None for the body mass)."""

    columns: dict
    samples: int
    seed: int
    replicate: bool
    controller: str
    gains: str
    checks: tuple = ()

    @property
    def n_samples(self) -> int:
        return sample_count(self.columns, self.samples, self.replicate)

    def rows(self, start: int = 0, stop: int | None = None) -> pd.DataFrame:
        table = sample_table(self.columns, self.samples, self.seed, self.replicate, start, stop)
        self._check(table)
        table.insert(2, "controller", self.controller)
        table.insert(3, "gains", self.gains)
        return table

    def _check(self, table) -> None:
        for column, text, spec in self.checks:
            if spec is None:
                check_positive("mp", table[column].to_numpy(), text)
            else:
                uncertainty.check_lower(spec, table[column].to_numpy(), text)

    def check_all(self, stop: int | None = None, block: int = 10**6) -> None:
        """Range-check every drawn value (of the first ``stop`` rows) that can leave its range,
        ``block`` rows at a time (only those columns are drawn; memory bounded by ``block``);
        the first block with a bad value raises, with that block's count."""
        if not self.checks:
            return
        n = self.n_samples if stop is None else min(stop, self.n_samples)
        for start in range(0, n, block):
            index = np.arange(start, min(start + block, n))
            part = pd.DataFrame({c: draw(self.columns[c], self.seed, c, index) for c, _, _ in self.checks})
            self._check(part)

