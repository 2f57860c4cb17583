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

The plan (:func:`plan_sweep`, :mod:`twsbr_jax.study.planning`), its lowered form
(:mod:`twsbr_jax.study.lowering`), its table (:mod:`twsbr_jax.study.table`) and its output's
forms (:mod:`twsbr_jax.study.outputs`) have modules of their own; their names are importable
from here too.
"""

from __future__ import annotations

import hashlib
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.core.types import StrPath
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.store import ChunkStore, DatasetStore, part_bytes, to_csv_bytes
from twsbr_jax.model.reference import Waypoints
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.rollout import program_record
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study import chunks as _distribute
from twsbr_jax.study.batch import LINEAR_COLUMNS, run_chunk
from twsbr_jax.study.chunks import chunk_meta
from twsbr_jax.study.estimate import Estimate, check_fits, size_estimate
from twsbr_jax.study.estimate import calibrate as calibrate_chunk
from twsbr_jax.study.lowering import LoweredPlan as LoweredPlan
from twsbr_jax.study.lowering import gain_axis_names as gain_axis_names
from twsbr_jax.study.lowering import lower_space as lower_space
from twsbr_jax.study.lowering import parse_plan as parse_plan
from twsbr_jax.study.lowering import plan_axes as plan_axes
from twsbr_jax.study.outputs import MAX_FILE_SAMPLES as MAX_FILE_SAMPLES
from twsbr_jax.study.outputs import check_output as check_output
from twsbr_jax.study.outputs import count_fell as count_fell
from twsbr_jax.study.outputs import output_form as output_form
from twsbr_jax.study.outputs import read_finished
from twsbr_jax.study.plan import Execution, SweepPlan
from twsbr_jax.study.planning import Prepared as Prepared
from twsbr_jax.study.planning import gain_set as gain_set
from twsbr_jax.study.planning import kept_metrics as kept_metrics
from twsbr_jax.study.planning import plan_sweep as plan_sweep
from twsbr_jax.study.planning import prepare as prepare
from twsbr_jax.study.table import TableLayout as TableLayout
from twsbr_jax.study.table import plan_count as plan_count
from twsbr_jax.study.table import sample_count as sample_count
from twsbr_jax.study.table import sample_table as sample_table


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


def result_columns(plan: SweepPlan, p: LoweredPlan | None = None) -> int:
    """The number of columns of a sweep's rows (the sample's, the axes', the metrics kept, the
    robustness and the linear-stability columns)."""
    p = parse_plan(plan) if p is None else p
    reqs = len(plan.requirements)
    metrics = len(METRIC_NAMES if plan.metrics is None else plan.metrics)
    return (4 + len(p.columns) + metrics + (len(LINEAR_COLUMNS) if plan.linear else 0)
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
    * ``DIR/`` (a text ending in ``/``, or an existing directory; one named ``X.csv`` or
      ``X.parquet`` without the ``/`` is refused): a partitioned Parquet dataset,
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
        done = read_finished(path, provenance, fresh, n_chunks if form == "dataset" else None)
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

