"""``twsbr replay``: recompute one sample of a sweep from its provenance and record it.

The sweep's plan, as its provenance recorded it (``twsbr_jax.io.provenance``,
``twsbr_jax.study.plan.SweepPlan``), rebuilds its settings and sample table (``_sweep.prepare``; the
plan holds the gain values and the reference path, so a gains or waypoint file changed since does
not matter). The
sample's inputs must equal the file's row; the sample is then run again through the sweep's own
batched program (``twsbr_jax.study.batch.run_chunk``: a chunk of two samples on one device, its pool filled to
the 16 lanes it runs on, as every chunk of a sweep has at least two samples per device, since a batch of one
compiles differently), with its
sample index and seed, so its sensor noise is the same; its metrics must equal the row's. Then the
recording program (``rollout.simulate_batch`` with ``record_every``) runs it once more and
records its trajectory, whose metrics must agree too.

Tolerances. The CSV holds every float with 17 significant digits, which round-trips a float64
exactly, and the recomputation runs the same kind of program on the same inputs: equal bits are
expected (and seen, for every axis of the uncertainty model). ``rtol = 1e-12`` (float64; 1e-5
for float32 sweeps) leaves room only for the last bits of a computation batched otherwise: the
per-sample Riccati design of ``scheduled`` LQR, solved here for a batch of another size than the
sweep's chunk, was seen to differ by 2e-15 relative; a real change of the model or its settings
moves the metrics by many orders of magnitude more.
The recording program is another compiled program (a scan of blocks, with snapshots): its metrics
agree to round-off, which a chaotic fall can amplify; it is checked to ``rtol = 1e-6``.
"""

from __future__ import annotations

import logging
import math
import pathlib
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.core import validate
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.files import atomic_write
from twsbr_jax.io.store import guard_writes, open_dataset, output_lock
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.rollout import simulate_batch
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study.batch import LINEAR_COLUMNS, chunk_inputs, run_chunk
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.study.planning import prepare
from twsbr_jax.viz.plots import case_figure

log = logging.getLogger(__name__)  # notes; the CLI prints them (cli/messages.py)


RTOL = {"float64": 1e-12, "float32": 1e-5}
RTOL_RECORDING = 1e-6


class ReplayResult(NamedTuple):
    sample: int
    row: pd.Series  # the file's row
    recomputed: pd.Series  # the sweep program's row
    max_rel_diff: float  # between them, over the metric columns
    recording_rel_diff: float  # the recording program's metrics against the row
    matches: bool
    mismatches: list  # "column: file X, recomputed Y"
    trajectory: Any  # rollout.Trajectory of the sample (one sample's series)
    files: list  # written paths
    rtol: float


def _data_file(path: pathlib.Path) -> pathlib.Path:
    if path.name.endswith(_provenance.SIDECAR_SUFFIX):
        return path.with_name(path.name[: -len(_provenance.SIDECAR_SUFFIX)])
    return path


def _read_rows(path: pathlib.Path, sample: int) -> pd.DataFrame:
    """The rows of a sweep output (a dataset's: only those of ``sample``, read by a filter)."""
    if not path.exists():
        raise ValueError(f"data file {str(path)!r} does not exist")
    try:
        if path.is_dir():
            import pyarrow.dataset as pads

            return open_dataset(path).to_table(filter=pads.field("sample") == sample).to_pandas()
        return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    except Exception as e:  # a damaged file: pandas and pyarrow raise their own error types
        raise ValueError(f"{str(path)!r} cannot be read as a sweep table ({e})") from None


def plan_of(prov: dict, source):
    """The prepared plan (``twsbr_jax.study.sweep.Prepared``) of a sweep's provenance ``prov``."""
    if prov.get("kind") != "sweep":
        raise ValueError(f"{str(source)!r} is a {prov.get('kind')} output; replay recomputes "
                         "samples of sweeps (twsbr sweep, twsbr map)")
    d = (prov.get("settings") or {}).get("plan")
    if not d:
        raise ValueError(f"{str(source)!r} cannot be replayed: its provenance records no sweep plan")
    try:
        plan = SweepPlan.from_dict(d)
    except (KeyError, TypeError) as e:
        raise ValueError(f"{str(source)!r} cannot be replayed: its plan is damaged ({e})") from None
    except ValueError as e:
        raise ValueError(f"{str(source)!r} cannot be replayed: {e}") from None
    return prepare(plan)


def _same(a, b, rtol: float) -> bool:
    if isinstance(a, (bool, np.bool_)) or isinstance(b, (bool, np.bool_)):
        return bool(a) == bool(b)
    a, b = float(a), float(b)
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b or abs(a - b) <= rtol * max(abs(a), abs(b))


def _rel(a, b) -> float:
    if isinstance(a, (bool, np.bool_)) or isinstance(b, (bool, np.bool_)):
        return 0.0 if bool(a) == bool(b) else math.inf
    a, b = float(a), float(b)
    if math.isnan(a) and math.isnan(b) or a == b:
        return 0.0
    if math.isnan(a) or math.isnan(b):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b))


def _inputs(plan, rows: pd.DataFrame, row: pd.Series, sample: int, data: pathlib.Path) -> pd.DataFrame:
    """The sweep's own row ``sample`` (a row is a function of its index alone), checked equal to
    the file's ``row`` in every input column."""
    if not 0 <= sample < plan.n_samples:
        raise ValueError(f"sample {sample} is not in the sweep that {str(data)!r} records")
    mine = plan.rows(sample, sample + 1)
    for col in mine.columns:
        a, b = mine[col].iloc[0], row.get(col)
        if col not in rows or not (a == b if isinstance(a, str) else _same(a, b, 0.0)):
            raise ValueError(f"{str(data)!r} sample {sample}: column {col} is {b!r} in the file but "
                             f"{a!r} in the sweep its provenance records (was the file edited?)")
    return mine


def _recording(plan, mine: pd.DataFrame, row: pd.Series, metrics: list, every: int):
    """``(trajectory, relative difference, mismatches)`` of the recording program run on the same
    two-sample batch as run_chunk builds (a record every ``every`` periods), its ``metrics``
    against the file's ``row``."""
    import jax

    g, params, scen, model = chunk_inputs(plan.job, mine, size=2)
    m, traj = simulate_batch(plan.ctrl, plan.config._replace(record_every=every), g, params,
                             model, scen)
    m, traj = jax.device_get((m, traj))
    rel = {c: _rel(row[c], np.asarray(getattr(m, c))[0]) for c in metrics}
    rec_rel = max(rel.values())
    if rec_rel <= RTOL_RECORDING:
        return traj, rec_rel, []
    worst = max(metrics, key=lambda c: rel[c])
    return traj, rec_rel, [f"recording program {worst}: file {row[worst]!r}, recorded "
                           f"{np.asarray(getattr(m, worst))[0]!r}"]


def replay(file, sample, *, out=None, fmt: str = "csv", decimate=None,
           invocation: dict | None = None) -> ReplayResult:
    """Recompute sample ``sample`` of the sweep output ``file`` (CSV, Parquet or its
    ``.meta.json``) and write its trajectory (``fmt`` ``csv`` or ``parquet``, a record every
    ``decimate`` periods; default every 0.05 s) and its four-panel figure into ``out`` (default:
    the file's directory) as ``STEM_sampleI.{csv,parquet,png}``. See the module docstring."""
    import jax

    path = pathlib.Path(file)
    sample = validate.integer("sample", sample, minimum=0)
    if fmt not in ("csv", "parquet"):
        raise ValueError(f"format must be csv or parquet, got {fmt!r}")
    prov = _provenance.read(path)
    data = _data_file(path)
    if _provenance.stale(data, prov):
        log.warning("replay: %s changed after its provenance was written (its SHA-256 differs); "
                    "checking its row anyway", data)
    rows = _read_rows(data, sample)
    if "sample" not in rows:
        raise ValueError(f"{str(data)!r} has no sample column")
    hit = rows.index[rows["sample"] == sample]
    if len(hit) == 0:
        raise ValueError(f"sample {sample} is not in {str(data)!r} (its samples: "
                         f"{int(rows['sample'].min())}..{int(rows['sample'].max())}, {len(rows)} rows)")
    row = rows.loc[hit[0]]
    plan = plan_of(prov, data)
    dt = plan.config.dt
    every = max(1, int(round(0.05 / dt))) if decimate is None else validate.count("decimate", decimate)
    out_dir = validate.writable_dir(data.parent if out is None else out)
    env = _provenance.environment()
    if prov.get("environment") != env:
        diff = _provenance.environment_diff(prov.get("environment") or {}, env)
        log.info("replay: note: another environment than the sweep's (%s)", "; ".join(diff))

    mine = _inputs(plan, rows, row, sample, data)
    dtype_name = prov["settings"]["dtype"]
    rtol = RTOL[dtype_name]
    dev = local_devices()[:1]
    got = run_chunk(plan.job, mine, chunk=2, devices=dev).iloc[0]
    columns = [c for c in (*METRIC_NAMES, *LINEAR_COLUMNS) if c in rows]
    mismatches = [f"{c}: file {row[c]!r}, recomputed {got[c]!r}" for c in columns
                  if not _same(row[c], got[c], rtol)]
    max_rel = max((_rel(row[c], got[c]) for c in columns), default=0.0)

    traj, rec_rel, rec_mismatch = _recording(plan, mine, row, [c for c in METRIC_NAMES if c in rows], every)
    mismatches += rec_mismatch
    one = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], traj)

    stem = f"{data.stem}_sample{sample}"
    target = out_dir / f"{stem}.{fmt}"
    png = out_dir / f"{stem}.png"
    rec = _provenance.collect("replay", dict(
        source=str(data), source_provenance=prov, sample=sample, record_every=every,
        record_dt=every * dt, matches=not mismatches, max_rel_diff=max_rel,
        recording_rel_diff=rec_rel, rtol=rtol), invocation=invocation)
    df = one.to_pandas()
    gname = str(row.get("gains", prov["settings"]["gains"]))
    with output_lock(target), guard_writes(out_dir):
        if fmt == "csv":
            _provenance.write_csv(df, target, rec, "%.17g")
        else:
            atomic_write(target, _provenance.parquet_bytes(df, rec))
        fell = "fell at %.3f s" % row["fell_at_s"] if bool(row.get("fell", False)) else "stayed up"
        title = (f"{data.name} sample {sample}: {plan.ctrl.name} ({gname}), Mp = {row['Mp_kg']:g} kg, "
                 f"disturbance {row['disturbance_Nm']:g} N m; {fell}")
        case_figure(0, {(plan.ctrl.name, gname): traj}, plan.scenario.kinematic.a,
                    title=title).savefig(png, dpi=110, metadata=_provenance.png_metadata(target))
    return ReplayResult(sample, row, got, max_rel, rec_rel, not mismatches, mismatches, one,
                        [target, png], rtol)
