"""Batch robustness sweeps: thousands of mass, disturbance and gain samples in one program.

A sweep is a *sample table* (one row per sample, built on the host from the axes) run in chunks of
``chunk`` samples. Every chunk has the same shape (the last one is padded with copies of its
last sample, dropped afterwards), so one controller and dtype compile exactly one program; gains
and parameters are traced. Each chunk's samples are sharded over the local devices.

Beside the simulation, every sample gets the eigenvalues of its closed loop linearised at
upright (``twsbr_jax.control.linear``), computed per chunk in the same call: ``stable_linear`` (continuous
loop), ``stable_digital`` (the 1-period map at ``dt``), and ``dt_too_coarse`` where the first
holds and the second does not -- a fall there is the sample rate's fault, not the controller's.

Output is resumable (``twsbr_jax.io.store``): chunks are written atomically with checksums next to
the output file and joined at the end.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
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
from twsbr_jax.control.gainsets import load_gains, named_gains
from twsbr_jax.core import validate
from twsbr_jax.core.types import StrPath
from twsbr_jax.core.version import __version__
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.store import (
    ChunkStore,
    DatasetStore,
    dataset_parts_intact,
    is_dataset_path,
    open_dataset,
    part_bytes,
    to_csv_bytes,
)
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.reference import Figure8, Waypoints
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.requirements import Requirements, parse_requirements
from twsbr_jax.sim.rollout import Scenario, make_config, program_record
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study import chunks as _distribute
from twsbr_jax.study import uncertainty
from twsbr_jax.study.axes import Axis, check_positive, draw, is_axis, parse_axis
from twsbr_jax.study.batch import LINEAR_COLUMNS, ChunkJob, run_chunk
from twsbr_jax.study.chunks import chunk_meta
from twsbr_jax.study.estimate import Estimate, check_fits, size_estimate
from twsbr_jax.study.estimate import calibrate as calibrate_chunk
from twsbr_jax.study.plan import (
    HARDWARE_AXES,
    SCENARIO_AXES,
    Execution,
    GainSet,
    SimOptions,
    Space,
    SweepPlan,
    _differs,
)

log = logging.getLogger(__name__)

#: the rows plan_sweep checks of a larger plan (sweep() and estimate_sweep() check the rest)
CHECKED_ROWS = 10**6


def gain_axis_names(ctrl: Controller) -> dict[str, tuple[str, int | None]]:
    """Sweepable gain names -> (gains field, index): a scalar field by its name, entry ``i`` of a
    vector field as ``NAME{i+1}`` (``c1``, ``eta2``). LQR: ``k_scale``, a factor on ``K``."""
    if ctrl is CONTROLLERS["lqr"]:
        return {"k_scale": ("K", None)}
    base = ctrl.default_gains()
    names: dict[str, tuple[str, int | None]] = {}
    for f in base._fields:
        shape = np.shape(getattr(base, f))
        if shape == ():
            names[f] = (f, None)
        elif len(shape) == 1:
            for i in range(shape[0]):
                names[f"{f}{i + 1}"] = (f, i)
    return names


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


def plan_count(parsed: dict, samples: int) -> int:
    """The number of samples of a plan from its :func:`parse_plan` (sensor noise replicates the
    grid points ``samples`` times, as any random axis does)."""
    return sample_count(parsed["columns"], samples, uncertainty.needs_noise_replicates(parsed["axes"]))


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


def _checks(p: dict) -> tuple:
    """The drawn columns of a parsed plan whose axis can draw a value out of its range (a normal
    axis: a mass or a radius can come out negative): ``TableLayout.checks``."""
    specs = {spec.column: spec for spec, _ in p["axes"]}
    out = []
    for column, ax in p["columns"].items():
        if not ax.random:
            continue
        lo = ax.support()[0]
        if column == "Mp_kg":
            if lo <= 0:
                out.append((column, ax.text(), None))
        elif column in specs:
            spec = specs[column]
            if lo < spec.lower or (spec.strict and lo <= spec.lower):
                out.append((column, ax.text(), spec))
    return tuple(out)


def lower_space(space) -> dict:
    """The sweep's axes from a :class:`~twsbr_jax.study.plan.Space`: ``mp``, ``disturbance``, the gain
    axes and the uncertainty keywords of ``_uncertainty.parse`` (axis objects where a leaf is
    given: an axis, or a number other than its default), and the fixed leaves without a column."""
    plant, scen, hw = space.plant, space.scenario, space.hardware_
    default_plant, default_scen, default_hw = PlantParams(), Scenario(), type(hw)()
    params = {f: getattr(plant, f) for f in PlantParams._fields
              if f != "Mp" and _differs(getattr(plant, f), getattr(default_plant, f))}
    given = {f: getattr(scen, f) for f in SCENARIO_AXES[1:]
             if _differs(getattr(scen, f), getattr(default_scen, f))}
    given.update({f: getattr(hw, f) for f in HARDWARE_AXES
                  if _differs(getattr(hw, f), getattr(default_hw, f))})
    for group, field in (("sensor_noise", "noise"), ("sensor_bias", "bias"), ("sensor_quantum", "quantum")):
        channels = getattr(hw, field)
        given[group] = {ch: v for ch, v in channels._asdict().items() if _differs(v, 0.0)}
    traj = scen.trajectory
    ref_params = {}
    if "t" not in traj._fields:
        default_traj = type(traj)()
        ref_params = {f: getattr(traj, f) for f in traj._fields
                      if _differs(getattr(traj, f), getattr(default_traj, f))}
        traj = default_traj
    base = scen._replace(trajectory=traj, disturbance=0.0, theta0=0.0, heading0=0.0, offset_x=0.0,
                         offset_y=0.0, hardware=default_hw)
    # the default path is the reference not given (its fingerprint text "figure8", as before)
    default_path = type(traj) is Figure8 and traj == Figure8() and not ref_params
    return dict(mp=plant.Mp, disturbance=scen.disturbance, gain_axes=dict(space.gains), params=params,
                reference=None if default_path else traj, reference_params=ref_params, base=base, **given)


def parse_plan(plan) -> dict:
    """The axes of ``plan``, parsed and range-checked: ``mp``, ``disturbance``, ``gains`` (name
    -> axis), ``axes`` (the uncertainty axes, ``(spec, axis)``), ``columns`` (every result column
    of an axis -> its axis), the reference ``path`` and its fingerprint ``path_text``, the
    controllers' ``nominal`` plant, the ``base`` scenario (the fixed leaves without a column)."""
    low = lower_space(plan.space)
    base = low.pop("base")
    validate.non_negative("disturbance start", base.disturbance_start)
    validate.non_negative("disturbance duration", base.disturbance_duration)
    validate.positive("theta_fall", base.theta_fall)
    validate.positive("divergence_bound", base.divergence_bound)
    mp_ax = parse_axis("mp", low.pop("mp"), positive=True)
    d_ax = parse_axis("disturbance", low.pop("disturbance"))
    names_all = gain_axis_names(plan.controller)
    gain_axes = low.pop("gain_axes")
    unknown = sorted(set(gain_axes) - set(names_all))
    if unknown:
        raise ValueError(f"unknown gain axis {', '.join(unknown)} for {plan.controller.name}; "
                         f"choose from {', '.join(names_all)}")
    g_axes = {k: parse_axis(k, v) for k, v in gain_axes.items()}
    model = {f: v for f, v in plan.model._asdict().items() if v != getattr(PlantParams(), f)}
    path, path_text, axes, nominal = uncertainty.parse(model=model, **low)
    columns = {"Mp_kg": mp_ax, "disturbance_Nm": d_ax, **g_axes, **{spec.column: ax for spec, ax in axes}}
    return dict(mp=mp_ax, disturbance=d_ax, gains=g_axes, names=names_all, axes=axes, columns=columns, path=path,
                path_text=path_text, nominal=nominal, model_given=bool(model), base=base)


def plan_axes(plan) -> dict[str, Axis]:
    """Every result column of an axis of ``plan`` -> its axis (a fixed value is ``Values(x)``),
    in the table's order, without building the table."""
    return parse_plan(plan)["columns"]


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
    plan = SweepPlan(controller=ctrl, space=space, gains=gain_set(ctrl, gains), model=model,
                     samples=validate.count("samples", samples),
                     seed=validate.integer("seed", seed, minimum=0), sim=sim,
                     requirements=tuple(r.text for r in reqs), metrics=kept_metrics(metrics),
                     linear=validate.flag("linear", linear))
    # every check, nothing designed or compiled; of a plan too large to tabulate here, the checks of
    # its first rows (sweep() checks every row before it computes anything, once it fits)
    n = plan_count(parse_plan(plan), plan.samples)
    prepare(plan, design=False, rows=min(n, CHECKED_ROWS))
    return plan


def path_record(path) -> dict:
    """The reference path as a sweep's provenance records it (``reference_path``): a built-in
    path's type and parameters; a :class:`~twsbr_jax.model.reference.Waypoints` path's type, knot
    count and the SHA-256 of its arrays (``t``, ``cx``, ``cy`` as float64 in C order, one after
    the other), not its coefficients (a 10^6-knot path was 200 MB of JSON here; the plan
    recorded beside it keeps them, for ``twsbr replay``)."""
    if not isinstance(path, Waypoints):
        return dict(type=type(path).__name__, **path._asdict())
    digest = hashlib.sha256()
    for a in path:
        digest.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
    return dict(type="Waypoints", knots=int(np.shape(path.t)[0]), sha256=digest.hexdigest(),
                sha256_of="t, cx, cy: float64, C order, concatenated")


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


def gain_set(ctrl: Controller, gains) -> GainSet:
    if isinstance(gains, GainSet):
        return gains
    if gains is None or gains == "paper":
        return GainSet("paper")
    if ctrl is CONTROLLERS["lqr"] and gains in ("nominal", "scheduled"):
        return GainSet(str(gains))
    if isinstance(gains, (str, pathlib.Path)):
        g = str(gains)
        if g.endswith(".json") or pathlib.Path(g).exists():
            return GainSet(*load_gains(g, ctrl))
        named_gains(ctrl, g)  # an unknown set is an error here
        return GainSet(g)
    base = ctrl.default_gains()
    if type(gains) is not type(base):
        raise ValueError(f"gains for {ctrl.name} must be a gain-set name, a gains file or a "
                         f"{type(base).__name__}, got {type(gains).__name__}")
    return GainSet("custom", gains)


def prepare(plan, *, design: bool = True, rows: int | None = None) -> Prepared:
    """The settings of ``plan`` and its sample table's layout (:class:`TableLayout`: no row is
    built here); ``design=False``: checks only (no gains designed by Riccati); ``rows``: the range
    checks of the table's first ``rows`` rows too (a caller that builds the whole table, or
    every chunk's rows, has them checked as they are built)."""
    ctrl = plan.controller
    name = ctrl.name
    sim = plan.sim
    T, dt = sim.T, sim.dt
    dt_ = validate.dtype(sim.dtype)
    p = parse_plan(plan)
    base_scen, mp_ax, d_ax, g_axes, axes = p["base"], p["mp"], p["disturbance"], p["gains"], p["axes"]
    dstart, ddur, names_all = base_scen.disturbance_start, base_scen.disturbance_duration, p["names"]
    gains_name = plan.gains.name
    scheduled = ctrl is CONTROLLERS["lqr"] and plan.gains.values is None and gains_name in ("nominal", "scheduled")
    if scheduled:
        base = None
        scheduled = gains_name == "scheduled"
    else:
        base = plan.gains.values if plan.gains.values is not None else named_gains(ctrl, gains_name)
    path, path_text, nominal = p["path"], p["path_text"], p["nominal"]
    if gains_name in ("nominal", "scheduled") and base is None and design:  # on the nominal model

        base = nominal_gains(sim.plant, nominal=nominal)
    layout = TableLayout(p["columns"], plan.samples, plan.seed, uncertainty.needs_noise_replicates(axes),
                         name, gains_name, _checks(p))
    if layout.n_samples == 0:
        raise ValueError("the sweep has no samples")
    if rows is not None:
        layout.check_all(rows)
    reqs = parse_requirements(getattr(plan, "requirements", ()), T)
    config = make_config(T, dt, plant=sim.plant, requirements=reqs,
                         **uncertainty.program_settings(axes))
    scenario = base_scen._replace(trajectory=path)
    fingerprint = {
        "version": __version__, "controller": name, "gains": gains_name,
        "gains_values": None if base is None else
        jax.tree_util.tree_map(lambda x: np.asarray(x).tolist(), base._asdict()),
        "mp": mp_ax.text(), "disturbance": d_ax.text(),
        "gain_axes": {k: a.text() for k, a in g_axes.items()}, "samples": plan.samples,
        "seed": plan.seed, "T": T, "dt": dt, "dtype": sim.dtype, "plant": sim.plant,
        "disturbance_start": dstart, "disturbance_duration": ddur,
    }
    if reqs:
        fingerprint["requirements"] = [r.text for r in reqs]
    if axes or p["model_given"] or path_text != "figure8":
        fingerprint["uncertainty"] = dict(uncertainty.fingerprint(axes, nominal), reference=path_text)
    return Prepared(ctrl, config, base, scenario, names_all, scheduled, axes, plan.seed, nominal,
                    layout, dt_, fingerprint, path)


#: the most samples a sweep writes to one file: a CSV or Parquet file is assembled in the driver's
#: memory; a larger sweep writes a dataset (a directory of part files), whose driver holds a chunk
MAX_FILE_SAMPLES = 10**7


def output_form(out, create: bool = True) -> tuple[str, pathlib.Path | None]:
    """``(form, path)`` of a sweep's ``out``: ``"memory"`` (None), ``"file"`` (``.csv`` or
    ``.parquet``) or ``"dataset"`` (a text ending in ``/``, or an existing directory: a
    partitioned Parquet dataset, :class:`~twsbr_jax.io.store.DatasetStore`), checked (a file's
    directory made, unless not ``create``)."""
    if out is None:
        return "memory", None
    if is_dataset_path(out):
        path = validate.writable_dir(out, create=False)
        if path.exists() and any(path.iterdir()) and not (
                (path / DatasetStore.MANIFEST).exists() or (path / _provenance.DATASET_METADATA).exists()):
            raise ValueError(f"output directory {str(path)!r} holds other files and is not a twsbr sweep "
                             "dataset; write the dataset to a new or empty directory")
        return "dataset", path
    path = validate.writable_file(out, create=create)
    if path.suffix not in (".csv", ".parquet"):
        raise ValueError(f"output file {str(path)!r} must end in .csv or .parquet (or in / for a "
                         "Parquet dataset, a directory of part files)")
    return "file", path


def check_output(plan, out, create: bool = True) -> tuple[str, pathlib.Path | None, int]:
    """``(form, path, samples)`` of a sweep of ``plan`` to ``out`` (:func:`output_form`),
    refused (``ValueError``, one line naming the dataset form) where ``out`` is one file and the
    plan has over :data:`MAX_FILE_SAMPLES` samples."""
    form, path = output_form(out, create)
    n = plan_count(parse_plan(plan), plan.samples)
    if form == "file" and n > MAX_FILE_SAMPLES:
        assert path is not None
        raise ValueError(f"the sweep has {n:,} samples: a single {path.suffix} file is assembled in memory "
                         f"and refused beyond {MAX_FILE_SAMPLES:,}; write a Parquet dataset (a directory of "
                         f"part files) instead: --out {path.with_suffix('')}.parquet/")
    return form, path, n


def count_fell(rows) -> tuple[int, int]:
    """``(samples, fallen)`` of a sweep's result: a DataFrame, or a dataset read a batch at a time."""
    if isinstance(rows, pd.DataFrame):
        return len(rows), int(rows["fell"].sum())
    n = fell = 0
    for batch in rows.to_batches(columns=["fell"]):
        n += batch.num_rows
        fell += int(np.count_nonzero(batch.column(0).to_numpy(zero_copy_only=False)))
    return n, fell


def result_columns(plan, p: dict | None = None) -> int:
    """The number of columns of a sweep's rows (the sample's, the axes', the metrics kept, the
    robustness and the linear-stability columns)."""
    p = parse_plan(plan) if p is None else p
    reqs = len(getattr(plan, "requirements", ()))
    metrics = len(METRIC_NAMES if plan.metrics is None else plan.metrics)
    return (4 + len(p["columns"]) + metrics + (len(LINEAR_COLUMNS) if plan.linear else 0)
            + (1 + reqs if reqs else 0))


def estimate_sweep(plan, *, out=None, execution=None, calibrate: bool = False) -> Estimate:
    """What the sweep ``plan`` needs (:class:`~twsbr_jax.study.estimate.Estimate`): its exact
    number of samples, the driver's memory and the output's size on disk (for ``out``), computed
    without building its table; with ``calibrate``, its wall time here too, from one chunk of the
    plan's own program (``execution``'s chunk size and devices) run after compiling it."""
    p = parse_plan(plan)
    n = plan_count(p, plan.samples)
    form = output_form(out, create=False)[0] if out is not None else "memory"
    columns = result_columns(plan, p)
    steps = round(plan.sim.T / plan.sim.dt)
    ex = Execution() if execution is None else execution
    kw: dict[str, Any] = dict(form=form, chunk=ex.chunk, in_flight=ex.max_in_flight)
    est = size_estimate(n, columns, steps, out, **kw)
    if not calibrate:
        return est
    devs = local_devices(ex.devices)
    k = min(n, ex.chunk)
    prep = prepare(plan, rows=k)
    cal = calibrate_chunk(lambda rows: run_chunk(prep.job, rows, chunk=k, devices=devs, slots=ex.slots,
                                                 with_linear=plan.linear, metrics=plan.metrics),
                          prep.rows(0, k), to_csv_bytes, part_bytes)
    est = size_estimate(n, columns, steps, out, csv_bytes_per_cell=cal["csv_bytes_per_cell"],
                        parquet_bytes_per_cell=cal["parquet_bytes_per_cell"], **kw)
    return est._replace(wall_s=cal["wall_s"] * -(-n // k), calibration=cal)


def sweep(plan: SweepPlan, *, out: StrPath | None = None, execution: Execution | None = None,
          progress: bool = False, fresh: bool = False, invocation: dict | None = None) -> Any:
    """Run the sweep ``plan`` (:func:`twsbr_jax.plan_sweep`) and return one row per sample
    (columns: ``sample, seed, controller, gains, Mp_kg, disturbance_Nm``, the swept gains, the
    other axes given, the metrics, the requirements' robustness, the linear-stability columns).
    The samples are generated chunk by chunk from the plan, never as one table.

    ``out``: where the rows are also written, resumably (a run interrupted and started again
    with the same plan continues from its last complete chunk):

    * ``FILE.csv`` or ``FILE.parquet``: one file, assembled at the end (so held in memory once:
      refused beyond :data:`MAX_FILE_SAMPLES` samples); returns a ``pandas.DataFrame``;
    * ``DIR/`` (a text ending in ``/``, or an existing directory): a partitioned Parquet dataset,
      one part file per chunk (:class:`~twsbr_jax.io.store.DatasetStore`); the driver holds only
      the chunks in flight, whatever the number of samples; returns the dataset, lazily, as a
      ``pyarrow.dataset.Dataset`` (``.to_table().to_pandas()``; ``pandas.read_parquet(DIR)`` and
      ``dask.dataframe.read_parquet(DIR)`` read it too).

    Without ``out`` the rows are returned as a DataFrame. A finished output of the same plan and
    environment is read back, not recomputed; one of another plan is refused unless ``fresh``
    (which also discards unfinished work). The output carries its provenance (a CSV's
    ``OUT.meta.json``, a Parquet's schema metadata, a dataset's ``_common_metadata``): the plan,
    the environment and ``invocation`` (e.g. ``{"argv": [...]}``) verbatim.

    ``execution``: :class:`~twsbr_jax.study.plan.Execution` (chunk size, devices, an executor). The
    rows are the same bytes in-process or on an executor.
    """
    if not isinstance(plan, SweepPlan):
        raise ValueError(f"sweep takes a SweepPlan (twsbr_jax.plan_sweep), got {type(plan).__name__}")
    ex = Execution() if execution is None else execution
    if not isinstance(ex, Execution):
        raise ValueError(f"execution must be a twsbr_jax.Execution, got {type(ex).__name__}")
    form, path, n = check_output(plan, out)
    devs = local_devices(ex.devices) if ex.executor is None else None  # a worker resolves its own
    check_fits(estimate_sweep(plan, out=out, execution=ex))  # before anything is built: a plan that cannot finish
    prep = prepare(plan)
    prep.layout.check_all()  # every drawn value in range before anything is computed (columns at risk only)
    chunk, name = ex.chunk, prep.ctrl.name
    fingerprint = dict(prep.fingerprint, chunk=chunk, plan=plan.to_dict())
    n_chunks = -(-n // chunk)
    provenance = None
    if path is not None:
        provenance = _provenance.collect(
            "sweep", dict(fingerprint, samples_total=n, program=program_record(prep.config),
                          scheduling=dict(chunk=chunk, slots=ex.slots.slots, block=ex.slots.block,
                                          devices=None if devs is None else len(devs),
                                          executor=None if ex.executor is None else type(ex.executor).__name__),
                          reference_path=path_record(prep.path),
                          model=prep.model, chunks=n_chunks),
            invocation=invocation)
        done = _finished(path, provenance, fresh, n_chunks if form == "dataset" else None)
        if done is not None:
            return done
    # the store takes the output's lock first (one writer per output) and holds it to the end
    store_type = DatasetStore if form == "dataset" else ChunkStore
    store = (store_type(path, fingerprint, n_chunks, fresh=fresh, environment=_provenance.environment)
             if path is not None else None)
    kw: dict[str, Any] = dict(chunk=chunk, slots=ex.slots, with_linear=plan.linear, metrics=plan.metrics)
    rows_of = lambda i: prep.rows(i * chunk, (i + 1) * chunk)
    run = _Run(n, n_chunks, chunk, name, progress, store, provenance)
    try:
        if ex.executor is not None:
            task = _distribute.TaskPlan(prep.job._replace(dtype=None), plan.sim.dtype, ex.devices, kw)
            return _run_chunks(run, rows_of, None, executor=ex.executor, plan=task, max_in_flight=ex.max_in_flight,
                               form=None if store is None else ("parquet" if form == "dataset" else "csv"))

        return _run_chunks(run, rows_of, lambda rows: run_chunk(prep.job, rows, devices=devs, **kw),
                           meta=chunk_meta(devs))
    finally:
        if store is not None:
            store.close()


def _finished(out: pathlib.Path, provenance: dict, fresh: bool, parts: int | None = None) -> Any:
    """A finished output of ``out``: its rows when its provenance records this plan and
    environment (nothing is rewritten); a ``ValueError`` when it records another plan (unless
    ``fresh``); None when there is none (or ``fresh``). ``parts``: ``out`` is a dataset of that
    many part files (an unfinished one, without its metadata file, is None: resumed)."""
    if fresh or not out.exists():
        return None
    if parts is not None and not (out / _provenance.DATASET_METADATA).exists():
        return None
    try:
        old = _provenance.read(out)
    except ValueError:
        old = None
    if old is None or old.get("kind") != "sweep":
        raise ValueError(f"{str(out)!r} exists and is not a twsbr sweep output; pass --fresh to "
                         "replace it")
    changed = (_provenance.stale(out, old) if parts is None
               else not dataset_parts_intact(out) or len(list(out.glob("part-*.parquet"))) != parts)
    if changed:
        raise ValueError(f"{str(out)!r} changed after its provenance was written; pass --fresh to "
                         "replace it")
    same_plan = old.get("settings", {}).get("plan") == json.loads(json.dumps(provenance["settings"]["plan"]))
    if not same_plan:
        raise ValueError(f"{str(out)!r} holds a finished sweep of another plan; pass --fresh to "
                         "replace it, or write to another file")
    if old.get("environment") != provenance["environment"]:
        diff = _provenance.environment_diff(old.get("environment") or {}, provenance["environment"])
        raise ValueError(f"{str(out)!r} holds the same plan computed in another environment "
                         f"({'; '.join(diff)}); pass --fresh to recompute it")
    log.info("%s is complete (the same plan and environment): nothing to do", out)
    if parts is not None:
        return open_dataset(out)
    return pd.read_parquet(out) if out.suffix == ".parquet" else pd.read_csv(out)


class _Run(NamedTuple):
    """One sweep's run: its samples and chunks, its progress bar's name, its store and provenance."""

    samples: int
    n_chunks: int
    chunk: int
    name: str
    progress: bool
    store: Any
    provenance: dict | None


def _run_chunks(run: _Run, rows_of, compute, meta=None, *, executor=None, plan=None, max_in_flight=None,
                form=None) -> Any:
    """Each chunk not already in the store, its rows made by ``rows_of(i)``, computed and saved
    as it completes, with progress: here with ``compute(rows)``, or as tasks on ``executor``
    (``_distribute``; ``plan`` what they share; ``form`` the store's file body they make). A
    chunk's rows are kept only without a store (which reads them back, or is the output)."""
    from tqdm.auto import tqdm

    store, n, chunk, n_chunks = run.store, run.samples, run.chunk, run.n_chunks
    bar = tqdm(total=n, unit="sample", desc=f"sweep {run.name}", disable=not run.progress, smoothing=0.3)
    size = lambda i: min(chunk, n - i * chunk)
    todo = [i for i in range(n_chunks) if store is None or not store.complete(i)]
    bar.update(n - sum(size(i) for i in todo))
    frames = {}
    n_done = n_chunks - len(todo)

    def save(i, done, meta):
        nonlocal n_done
        if store is not None:
            store.save(i, done, meta)
        else:
            frames[i] = done
        n_done += 1
        bar.update(size(i))
        bar.set_postfix(chunk=f"{n_done}/{n_chunks}")

    if executor is None:
        if store is not None:
            store.check_backend(meta)  # before anything is computed on a resume
        for i in todo:
            save(i, compute(rows_of(i)), meta)
    else:
        # the worker formats the chunk file's body; each task says which worker and devices ran it
        workers = _distribute.run_sweep_tasks(executor, plan, todo, rows_of, save, form=form,
                                              max_in_flight=max_in_flight)
        if run.provenance is not None:
            run.provenance["workers"] = workers
    bar.close()
    if store is not None:
        return store.finish(run.provenance)  # the rows exactly as written, whether resumed or not
    return pd.concat([frames[i] for i in range(n_chunks)], ignore_index=True)
