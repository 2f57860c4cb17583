"""A sweep's plan: :func:`plan_sweep` checks what a sweep computes, resolves its controller and
gains once and lowers the plan once (:mod:`twsbr_jax.study.lowering`); :func:`prepare` makes a
plan ready to run (its program's configuration, its gains and scenario, its table's layout)."""

from __future__ import annotations

import os
import pathlib
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import numpy as np
import pandas as pd

from twsbr_jax.control import CONTROLLERS, Controller, resolve_controller
from twsbr_jax.control.base import Gains
from twsbr_jax.control.design import nominal_gains
from twsbr_jax.control.gainsets import builtin_gains, read_gains
from twsbr_jax.core import validate
from twsbr_jax.core.version import __version__
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.requirements import Requirements, parse_requirements
from twsbr_jax.sim.rollout import Scenario, make_config
from twsbr_jax.study import uncertainty
from twsbr_jax.study.axes import is_axis
from twsbr_jax.study.batch import ChunkJob
from twsbr_jax.study.lowering import DESIGNED, gain_values, is_designed, lower_plan, parse_plan
from twsbr_jax.study.plan import GainSet, SimOptions, Space, SweepPlan, check_samples, check_seed
from twsbr_jax.study.table import TableLayout, plan_count

#: the rows plan_sweep checks of a larger plan (sweep() and estimate_sweep() check the rest)
CHECKED_ROWS = 10**6


class Prepared(NamedTuple):
    """A :class:`~twsbr_jax.study.plan.SweepPlan` made ready to run: its program's configuration,
    its gains and scenario, and its sample table as a function of the rows asked for
    (:meth:`rows`: never built whole by a sweep; ``twsbr replay`` reruns samples from it)."""

    ctrl: Controller
    config: Any
    gains: Any  # the base gains (None for scheduled LQR before design)
    scenario: Scenario
    names: dict
    scheduled: bool
    axes: list
    seed: int
    model: PlantParams
    layout: TableLayout
    dtype: Any
    fingerprint: dict
    path: Any  # the reference path

    @property
    def job(self) -> ChunkJob:
        """What each chunk of this sweep shares (:func:`twsbr_jax.study.batch.run_chunk`)."""
        return ChunkJob(self.ctrl, self.config, self.gains, self.dtype, self.scenario, self.names,
                        self.scheduled, self.axes, self.seed, self.model)

    @property
    def n_samples(self) -> int:
        """The sweep's number of samples."""
        return self.layout.n_samples

    def rows(self, start: int = 0, stop: int | None = None) -> pd.DataFrame:
        """The table's rows ``start:stop`` (each a function of its index alone), range-checked."""
        return self.layout.rows(start, stop)

    @property
    def table(self) -> pd.DataFrame:
        """The whole sample table (small plans: a sweep itself builds it chunk by chunk)."""
        return self.layout.rows()


def kept_metrics(metrics) -> tuple[str, ...] | None:
    """The metric columns a plan keeps (:func:`plan_sweep`'s ``metrics``), checked: None (all),
    or names of :data:`~twsbr_jax.METRIC_NAMES` (``fell`` added where missing), in that order."""
    if metrics is None:
        return None
    if isinstance(metrics, str):
        raise ValueError(f"metrics must be a sequence of metric names, got the text {metrics!r}")
    names = list(metrics)
    unknown = [m for m in names if m not in METRIC_NAMES]
    if unknown:
        raise ValueError(f"unknown metric {', '.join(map(str, unknown))}; choose from {', '.join(METRIC_NAMES)}")
    if len(set(names)) < len(names):
        raise ValueError(f"metrics names a metric twice: {', '.join(names)}")
    return tuple(m for m in METRIC_NAMES if m in names or m == "fell")


def resolve_gains(ctrl: Controller, gains) -> tuple[GainSet, Any]:
    """``(gain set, base gains)`` of :func:`plan_sweep`'s ``gains`` for ``ctrl``, checked: the
    base gains are the set's values (None for LQR's ``nominal`` and ``scheduled``, designed when
    the sweep runs)."""
    if isinstance(gains, GainSet):
        return gains, gain_values(ctrl, gains)
    if gains is None or gains == "paper":
        return GainSet("paper"), ctrl.default_gains()
    if ctrl is CONTROLLERS["lqr"] and gains in DESIGNED:
        return GainSet(str(gains)), None
    if isinstance(gains, (str, pathlib.Path)):
        g = str(gains)
        if g.endswith(".json") or pathlib.Path(g).exists():
            name, values = read_gains(g, ctrl)
            return GainSet(name, values), values
        return GainSet(g), builtin_gains(ctrl, g)  # an unknown set is an error here
    base = ctrl.default_gains()
    if type(gains) is not type(base):
        raise ValueError(f"gains for {ctrl.name} must be a gain-set name, a gains file or a "
                         f"{type(base).__name__}, got {type(gains).__name__}")
    return GainSet("custom", gains), gains


def gain_set(ctrl: Controller, gains) -> GainSet:
    """The :class:`GainSet` of :func:`plan_sweep`'s ``gains`` for ``ctrl``, checked."""
    return resolve_gains(ctrl, gains)[0]


def prepare(plan: SweepPlan, *, design: bool = True, rows: int | None = None) -> Prepared:
    """The settings of ``plan`` and its sample table's layout (:class:`TableLayout`: no row is
    built here); ``design=False``: checks only (no gains designed by Riccati); ``rows``: the range
    checks of the table's first ``rows`` rows too (a caller that builds the whole table, or
    every chunk's rows, has them checked as they are built)."""
    ctrl, sim = plan.controller, plan.sim
    name, gains_name = ctrl.name, plan.gains.name
    low = parse_plan(plan)
    scheduled = is_designed(ctrl, plan.gains) and gains_name == "scheduled"
    base = low.gain_values
    if base is None and design:  # LQR's nominal or scheduled gains, on the nominal model
        base = nominal_gains(sim.plant, nominal=low.nominal)
    layout = TableLayout(low.columns, plan.samples, plan.seed, uncertainty.needs_noise_replicates(low.axes),
                         name, gains_name, low.checks)
    if layout.n_samples == 0:
        raise ValueError("the sweep has no samples")
    if rows is not None:
        layout.check_all(rows)
    reqs = low.requirements
    config = make_config(sim.T, sim.dt, plant=sim.plant, requirements=reqs,
                         **uncertainty.program_settings(low.axes))
    scenario = low.base._replace(trajectory=low.path)
    fingerprint = {
        "version": __version__, "controller": name, "gains": gains_name,
        "gains_values": None if base is None else
        jax.tree_util.tree_map(lambda x: np.asarray(x).tolist(), base._asdict()),
        "mp": low.mp.text(), "disturbance": low.disturbance.text(),
        "gain_axes": {k: a.text() for k, a in low.gains.items()}, "samples": plan.samples,
        "seed": plan.seed, "T": sim.T, "dt": sim.dt, "dtype": sim.dtype, "plant": sim.plant,
        "disturbance_start": low.base.disturbance_start, "disturbance_duration": low.base.disturbance_duration,
    }
    if reqs:
        fingerprint["requirements"] = [r.text for r in reqs]
    if low.axes or low.model_given or low.path_text != "figure8":
        fingerprint["uncertainty"] = dict(uncertainty.fingerprint(low.axes, low.nominal), reference=low.path_text)
    return Prepared(ctrl, config, base, scenario, low.names, scheduled, low.axes, plan.seed, low.nominal,
                    layout, validate.dtype(sim.dtype), fingerprint, low.path)


def plan_sweep(controller: str | Controller[Gains], space: Space | None = None, *,
               gains: str | os.PathLike[str] | Gains = "paper", model: PlantParams | None = None,
               samples: int = 1, seed: int = 0, sim: SimOptions | None = None,
               requirements: Requirements = (), metrics: Sequence[str] | None = None,
               linear: bool = True) -> SweepPlan:
    """The plan of a sweep of ``controller`` (a :class:`~twsbr_jax.control.Controller`, or
    a built-in name) over ``space``.

    ``gains``: a gain-set name (``"paper"``; ``"search"`` for PID; for LQR ``"nominal"``,
    designed by Riccati on the nominal ``model``, or ``"scheduled"``, designed per sample on its
    true plant), a gains file (``pathlib.Path`` or a ``.json`` name), or a gains pytree of the
    controller's type (``tj.SMCGains(...)``). ``model``: the controllers' nominal plant (default
    Table 1). ``samples``: Monte-Carlo draws per grid point (when any axis is random or a sensor
    noisy). ``sim``: :class:`SimOptions`. Everything is checked here, before anything is
    compiled (the ranges of the axes too). ``requirements``: texts of
    :mod:`twsbr_jax.sim.requirements` (``"no-fall"``, ``"rms_tracking_error_m<=0.1"``,
    ``"always[5,end] abs_theta_deg<=2"``): their robustness joins the rows (``robustness``, the
    conjunction, and one ``rob_...`` column each). ``metrics``: only these metric columns are
    kept in the rows (``fell`` always is; default all of :data:`~twsbr_jax.METRIC_NAMES`);
    ``linear=False``: no linear-stability columns (their eigenvalues are not computed)."""
    ctrl = resolve_controller(controller)
    space = Space() if space is None else space
    if not isinstance(space, Space):
        raise ValueError(f"space must be a twsbr_jax.Space, got {type(space).__name__}")
    model = PlantParams() if model is None else model
    if not isinstance(model, PlantParams) or any(is_axis(v) for v in model):
        raise ValueError("model must be a PlantParams of numbers (the controllers' nominal plant)")
    sim = SimOptions() if sim is None else sim
    if not isinstance(sim, SimOptions):
        raise ValueError(f"sim must be a twsbr_jax.SimOptions, got {type(sim).__name__}")
    reqs = parse_requirements(requirements, sim.T)
    gains_set, values = resolve_gains(ctrl, gains)
    plan = SweepPlan(controller=ctrl, space=space, gains=gains_set, model=model,
                     samples=check_samples(samples), seed=check_seed(seed), sim=sim,
                     requirements=tuple(r.text for r in reqs), metrics=kept_metrics(metrics),
                     linear=validate.flag("linear", linear))
    plan.keep_lowered(lower_plan(plan, values, reqs))  # the plan lowered once, carried by the plan
    # every check, nothing designed or compiled; of a plan too large to tabulate here, the checks of
    # its first rows (sweep() checks every row before it computes anything, once it fits)
    n = plan_count(plan.lowered, plan.samples)
    prepare(plan, design=False, rows=min(n, CHECKED_ROWS))
    return plan

