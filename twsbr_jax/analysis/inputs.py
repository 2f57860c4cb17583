"""The inputs of a plan as the analyses see them: each axis that varies under its result column
with the column's physical domain (declared beside the column, ``uncertainty.column_domains``),
the fixed columns' values, and whether sensor noise makes every simulation a realisation.

One function, :func:`plan_inputs`, reads them from a :class:`~twsbr_jax.SweepPlan`; an analysis
that integrates over distributions (a fall probability, a sensitivity analysis) asks for random
axes only and a grid is refused in one wording. What an analysis does with an input is the
axis's own (``twsbr_jax.study.axes``): its search box (``dims``), its quantile function
(``ppf``), its map from standard-normal space (``from_normal``)."""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from twsbr_jax.study import uncertainty
from twsbr_jax.study.axes import Values
from twsbr_jax.study.box import ANY, Dim, Domain
from twsbr_jax.study.plan import Space
from twsbr_jax.study.sweep import parse_plan

#: The grouped noise key's ``sample`` indices: ``[0, NOISE_KEYS)``.
NOISE_KEYS = 2**31


class Input(NamedTuple):
    """One input of an analysis: an axis under its result column with the column's domain
    (``axis`` None: a grouped noise key, its ``sample`` index)."""

    column: str
    axis: Any
    domain: Domain = ANY

    def values(self, q: np.ndarray) -> np.ndarray:
        """The input's values at unit samples ``q`` (the axis's quantile function; the noise
        key's ``sample`` index ``floor(q 2**31)``)."""
        if self.axis is None:
            return np.minimum(np.floor(np.asarray(q) * NOISE_KEYS), NOISE_KEYS - 1).astype(np.int64)
        return np.asarray(self.axis.ppf(np.asarray(q, np.float64)), np.float64)

    def dims(self) -> tuple[Dim, ...]:
        """The search box over the input's column(s)."""
        return self.axis.dims(self.column, self.domain)

    def gradient_dims(self) -> tuple[Dim, ...]:
        """The gradient program's coordinate(s) of the input."""
        return self.axis.gradient_dims(self.column, self.domain)


class PlanInputs(NamedTuple):
    """The inputs of a plan (:func:`plan_inputs`): the axes that vary, in the table's column
    order; the fixed columns' values; ``noisy``: sensor noise (a realisation per sample index)."""

    inputs: tuple[Input, ...]
    fixed: dict
    noisy: bool

    @property
    def columns(self) -> list[str]:
        return [i.column for i in self.inputs]

    def box(self) -> list[Dim]:
        """The worst-case search's box: every input's dims, checked non-empty."""
        dims = [d for i in self.inputs for d in i.dims()]
        if not dims:
            raise ValueError("the box is empty: give at least one axis a range (a grid, a range or "
                             "several values) to search over")
        for d in dims:
            if d.kind != "set" and not d.lo < d.hi:
                raise ValueError(f"{d.column}: the box's range {d.text()} is empty or reversed")
        return dims

    def from_normal(self, Z: np.ndarray) -> np.ndarray:
        """Rows of standard-normal coordinates as rows of values, clipped to the domains."""
        X = np.column_stack([i.axis.from_normal(Z[:, j]) for j, i in enumerate(self.inputs)]) \
            if self.inputs else np.zeros((len(Z), 0))
        for j, i in enumerate(self.inputs):
            X[:, j] = i.domain.clip_array(X[:, j])
        return X


def plan_inputs(plan, *, random_only: str | None = None) -> PlanInputs:
    """The inputs of ``plan``. ``random_only``: the analysis (``"a fall probability"``) that
    integrates over distributions: an axis that is a grid or a set of several values is then a
    ``ValueError``."""
    p = parse_plan(plan)
    domains = uncertainty.column_domains(p.axes)
    inputs, fixed = [], {}
    for col, ax in p.columns.items():
        if ax.fixed:
            fixed[col] = float(ax.points()[0])
            continue
        if random_only is not None and not ax.random:
            raise ValueError(f"{col}: {ax.text()!r} is a grid or a set of values; {random_only} is over "
                             "random axes only: run one estimate per grid point (give the axis one value)")
        inputs.append(Input(col, ax, uncertainty.domain_of(domains, col)))
    return PlanInputs(tuple(inputs), fixed, uncertainty.needs_noise_replicates(p.axes))


def fixed_plan(plan, point: dict, requirements=()):
    """``plan`` with each searched axis held at ``point``'s value (a one-value axis, so its
    column stays), one sample, and ``requirements``: the worst point as a sweep, replayable."""
    space = plan.space
    plant, scen = space.plant, space.scenario
    hw = space.hardware_
    gains = dict(space.gains)
    targets = {spec.column: spec.target for spec, _ in parse_plan(plan).axes}
    for col, v in point.items():
        ax = Values(float(v))
        if col == "Mp_kg":
            plant = plant._replace(Mp=ax)
        elif col == "disturbance_Nm":
            scen = scen._replace(disturbance=ax)
        elif col in targets:
            kind, field = targets[col]
            if kind == "params":
                plant = plant._replace(**{field: ax})
            elif kind == "scenario":
                scen = scen._replace(**{field: ax})
            elif kind == "trajectory":
                scen = scen._replace(trajectory=scen.trajectory._replace(**{field: ax}))
            elif kind == "hardware":
                hw = hw._replace(**{field: ax})
            elif kind == "signal":  # one coordinate of the signal axis
                scen = scen._replace(disturbance_signal=scen.disturbance_signal.with_coordinate(field, ax))
            else:
                hw = hw._replace(**{kind: getattr(hw, kind)._replace(**{field: ax})})
        else:
            gains[col] = ax

    if space.hardware is not None:
        new = Space(plant=plant, scenario=scen, hardware=hw, gains=gains)
    else:
        new = Space(plant=plant, scenario=scen._replace(hardware=hw), gains=gains)
    return dataclasses.replace(plan, space=new, samples=1,
                               requirements=tuple(r.text if hasattr(r, "text") else r for r in requirements))
