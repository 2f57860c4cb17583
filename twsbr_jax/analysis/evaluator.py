"""The batched evaluation every analysis shares: rows of a plan's table (an analysis's candidates
or points, on a noise realisation each) run on the sweep's slot program in chunks of one compiled
size (:meth:`Evaluator.run`), and the gradient program of the smooth robustness through the
closed loop (:meth:`Evaluator.gradient_program`). The worst-case searches, the margins, the fall
probabilities and the sensitivity analyses stand on it."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from twsbr_jax.model.hardware import delay_capacity
from twsbr_jax.sim.batching import sample_axes
from twsbr_jax.sim.programs import cached
from twsbr_jax.sim.requirements import parse_requirements
from twsbr_jax.sim.rollout import rollout
from twsbr_jax.sim.sharding import SAMPLE, SHARED, local_devices, over_samples, sample_specs
from twsbr_jax.study import uncertainty
from twsbr_jax.study.batch import chunk_inputs, run_chunk
from twsbr_jax.study.box import Dim
from twsbr_jax.study.sweep import prepare

#: the most continuous dims for which the gradient program runs in forward mode
#: (:func:`gradient_mode`). Measured (``benchmarks/worst_case_cost.py``, 256 candidates, T = 20 s,
#: 2 CPU devices): forward mode with ``d`` tangents costs about ``1.9 + 0.28 d`` forward scans,
#: reverse mode (blocks of 500 steps rematerialised) about 5.7 whatever ``d``; they meet near
#: ``d = 13``, and 8 keeps forward mode clear of it.
FORWARD_DIMS = 8

GRADIENT_MODES = ("forward", "reverse")


def plan_requirements(plan, default: tuple[str, ...] = ("no-fall",)):
    """``(plan, texts)``: ``plan`` with its requirements (``plan.requirements``, checked here),
    ``default`` where it has none, and their texts."""
    reqs = tuple(plan.requirements) or default
    parse_requirements(reqs, plan.sim.T)
    return dataclasses.replace(plan, requirements=reqs), reqs


def unit_values(dims: Sequence[Dim], U: np.ndarray) -> dict[str, np.ndarray]:
    """``{column: values}`` of the points ``U`` (rows of unit coordinates, a column per dim)."""
    return {d.column: np.asarray(d.to_values(U[:, j]), float) for j, d in enumerate(dims)}


def box_bounds(dims: Sequence[Dim]) -> tuple[np.ndarray, np.ndarray]:
    """The continuous dims' ``(lo, hi)`` as the gradient program takes them (log dims'
    logarithms)."""
    lo = [math.log(d.lo) if d.kind == "log" else d.lo for d in dims if d.kind != "set"]
    hi = [math.log(d.hi) if d.kind == "log" else d.hi for d in dims if d.kind != "set"]
    return np.asarray(lo, float), np.asarray(hi, float)


def gradient_mode(dims: Sequence[Dim]) -> str:
    """``"forward"`` (a tangent per continuous dim, no tape) for a box of at most
    :data:`FORWARD_DIMS` continuous dims, else ``"reverse"`` (one backward pass whatever the
    dims): the cheaper of the two (:data:`FORWARD_DIMS`). Both give the same gradient up to
    rounding."""
    return "forward" if sum(d.kind != "set" for d in dims) <= FORWARD_DIMS else "reverse"


class Evaluator:
    """Rows of ``plan``'s table with the fixed columns ``fixed`` and the searched ones given
    (:meth:`rows`), run on the sweep's slot program (:meth:`run`), with the requirements of the
    plan. ``dims``: the box the rows come from (the program holds its largest delay)."""

    def __init__(self, plan, fixed: Mapping[str, float], dims: Sequence[Dim] = (), devices=None):
        self.prep = prep = prepare(plan)
        self.fixed = dict(fixed)
        self.devices = local_devices() if devices is None else devices
        delay = max([self.fixed.get("delay_steps", 0.0)] + [max(d.values) if d.kind == "set" else d.hi
                                                           for d in dims if d.column == "delay_steps"])
        cfg = prep.config
        if cfg.hardware:
            cfg = cfg._replace(max_delay=delay_capacity(int(delay)))
        self.config = cfg
        self.job = prep.job._replace(config=cfg)
        self.columns = list(prep.rows(0, 1).columns)

    @property
    def noisy(self) -> bool:
        """Sensor noise: every sample index is a noise realisation."""
        return uncertainty.needs_noise_replicates(self.prep.axes)

    def rows(self, n: int, values: Mapping[str, Any], sample: int | np.ndarray = 0) -> pd.DataFrame:
        """``n`` rows of the table: the fixed columns, ``values`` (``{column: values}``) and the
        ``sample`` index (the noise realisation) of each."""
        data: dict[str, Any] = {}
        for c in self.columns:
            if c == "sample":
                data[c] = np.broadcast_to(np.asarray(sample), (n,))
            elif c == "seed":
                data[c] = self.prep.seed
            elif c == "controller":
                data[c] = self.prep.ctrl.name
            elif c == "gains":
                data[c] = self.prep.layout.gains
            elif c in self.fixed:
                data[c] = np.full(n, self.fixed[c])
        for c, v in values.items():
            data[c] = np.asarray(v, np.float64)
        return pd.DataFrame({c: data[c] for c in self.columns})

    def run(self, rows: pd.DataFrame, chunk: int, each: Callable[[pd.DataFrame, int], None] | None = None
            ) -> pd.DataFrame:
        """``rows`` with every metric and the robustness, simulated ``chunk`` at a time (one
        compiled program); ``each(frame, start)`` after each chunk (a progress bar, a check)."""
        out = []
        for i in range(0, len(rows), chunk):
            df = run_chunk(self.job, rows.iloc[i:i + chunk], chunk=chunk, devices=self.devices,
                           with_linear=False)
            if each is not None:
                each(df, i)
            out.append(df)
        return pd.concat(out, ignore_index=True) if out else rows.iloc[:0]

    def gradient_program(self, dims: Sequence[Dim], n: int, temperature: float, checkpoint: int,
                         mode: str = "reverse"):
        """``f(U, sets, lo, hi) -> ((sum of smooth robustness, exact robustness), dU)`` for ``n``
        points of ``dims`` in unit coordinates, jitted through the scan. ``mode``: ``"reverse"``,
        ``value_and_grad`` with the scan rematerialised in blocks of ``checkpoint`` steps;
        ``"forward"``, a ``jvp`` per continuous dim (the rows are independent simulations, so one
        tangent of ones in a dim's column gives every row's derivative in it), no tape
        (:func:`gradient_mode` picks the cheaper). The continuous dims' bounds
        (:func:`box_bounds`) and the set dims' values are arguments, so one program serves every
        scaled box of a margin and every seed."""
        if mode not in GRADIENT_MODES:
            raise ValueError(f"gradient mode must be one of {', '.join(GRADIENT_MODES)}, not {mode!r}")
        checkpoint = checkpoint if mode == "reverse" else 0
        key = (self.prep.ctrl, json.dumps(self.prep.fingerprint, sort_keys=True, default=str),
               tuple((d.column, d.kind) for d in dims), n, self.config, temperature, checkpoint,
               tuple(self.devices), mode)
        return cached(key, lambda: self._gradient_program(dims, n, temperature, checkpoint, mode))

    def _gradient_program(self, dims: Sequence[Dim], n: int, temperature: float, checkpoint: int,
                          mode: str):
        import jax
        import jax.numpy as jnp

        p, devices = self.prep, list(self.devices)
        cfg = self.config._replace(temperature=temperature, checkpoint_every=checkpoint)
        base = self.rows(n, unit_values(dims, np.full((n, len(dims)), 0.5)))
        const = {c: base[c].to_numpy() for c in base.columns if c not in ("seed", "controller", "gains")}
        cont = [(j, d.column, d.kind) for j, d in enumerate(dims) if d.kind != "set"]

        def one(g, pp, m, sc):
            return rollout(p.ctrl, cfg, g, pp, m, sc)[0].robustness

        def sim(g, pp, m, sc):  # a waypoint path unbatched, whole on every device (is_shared)
            f = jax.vmap(one, in_axes=(0, 0, None, sample_axes(sc)))
            return over_samples(f, devices, (SAMPLE, SAMPLE, SHARED, sample_specs(sc)))(g, pp, m, sc)

        def each(U, sets, lo, hi):  # every row's (smooth, exact) robustness
            cols = dict(const)
            for i, (j, col, kind) in enumerate(cont):
                x = lo[i] + U[:, j] * (hi[i] - lo[i])
                cols[col] = jnp.exp(x) if kind == "log" else x
            for c, v in sets.items():
                cols[c] = v
            g, pp, sc, m = chunk_inputs(p.job._replace(config=cfg), _Columns(n, cols), size=n)
            rob = sim(g, pp, m, sc)
            return rob.soft, rob.value

        def total(U, sets, lo, hi):
            soft, exact = each(U, sets, lo, hi)
            return jnp.sum(soft), exact

        if mode == "reverse":
            return jax.jit(jax.value_and_grad(total, has_aux=True))
        tangents = np.zeros((len(cont), n, len(dims)))
        for i, (j, _, _) in enumerate(cont):
            tangents[i, :, j] = 1.0

        def forward(U, sets, lo, hi):
            f = lambda u: each(u, sets, lo, hi)
            soft, dsoft, exact = jax.vmap(lambda t: jax.jvp(f, (U,), (t.astype(U.dtype),), has_aux=True)
                                          )(jnp.asarray(tangents))
            soft, exact = soft[0], exact[0]  # the primal, the same for every tangent
            dU = jnp.zeros_like(U)
            for i, (j, _, _) in enumerate(cont):
                dU = dU.at[:, j].set(dsoft[i])
            return (jnp.sum(soft), exact), dU

        return jax.jit(forward)


class _Columns(dict):
    """A mapping of columns with ``n`` rows (``len`` is the rows', as a DataFrame's)."""

    def __init__(self, n: int, data: dict):
        super().__init__(data)
        self.n = n

    def __len__(self) -> int:
        return self.n
