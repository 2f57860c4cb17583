"""Where a sweep's rows go: in memory, one file (``.csv``, ``.parquet``) or a partitioned Parquet
dataset (a directory of part files); the checks of an output before a sweep starts, and a
finished output read back instead of recomputed."""

from __future__ import annotations

import json
import logging
import os
import pathlib
from typing import Any

import numpy as np
import pandas as pd

from twsbr_jax.core import validate
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.store import DatasetStore, dataset_parts_intact, is_dataset_path, open_dataset
from twsbr_jax.study.lowering import parse_plan
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.study.table import plan_count

log = logging.getLogger(__name__)

#: the output files' forms (a path with another suffix, or ending in ``/``, is a dataset's or refused)
FILE_SUFFIXES = (".csv", ".parquet")


#: the most samples a sweep writes to one file: a CSV or Parquet file is assembled in the driver's
#: memory; a larger sweep writes a dataset (a directory of part files), whose driver holds a chunk
MAX_FILE_SAMPLES = 10**7


def output_form(out, create: bool = True) -> tuple[str, pathlib.Path | None]:
    """``(form, path)`` of a sweep's ``out``: ``"memory"`` (None), ``"file"`` (``.csv`` or
    ``.parquet``) or ``"dataset"`` (a text ending in ``/``, or an existing directory: a
    partitioned Parquet dataset, :class:`~twsbr_jax.io.store.DatasetStore`), checked (a file's
    directory made, unless not ``create``; a ``.csv`` or ``.parquet`` name that is an existing
    directory is refused, unless written ending in ``/``)."""
    if out is None:
        return "memory", None
    if pathlib.Path(out).suffix in FILE_SUFFIXES and pathlib.Path(out).is_dir() \
            and not str(out).endswith(("/", os.sep)):
        raise ValueError(f"output file {str(out)!r} is an existing directory; a {pathlib.Path(out).suffix} "
                         "output is one file: name another path (or end it in / for a Parquet dataset)")
    if is_dataset_path(out):
        path = validate.writable_dir(out, create=False)
        if path.exists() and any(path.iterdir()) and not (
                (path / DatasetStore.MANIFEST).exists() or (path / _provenance.DATASET_METADATA).exists()):
            raise ValueError(f"output directory {str(path)!r} holds other files and is not a twsbr sweep "
                             "dataset; write the dataset to a new or empty directory")
        return "dataset", path
    path = validate.writable_file(out, create=create)
    if path.suffix not in FILE_SUFFIXES:
        raise ValueError(f"output file {str(path)!r} must end in .csv or .parquet (or in / for a "
                         "Parquet dataset, a directory of part files)")
    return "file", path


def check_output(plan: SweepPlan, out, create: bool = True) -> tuple[str, pathlib.Path | None, int]:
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


def read_finished(out: pathlib.Path, provenance: dict, fresh: bool, parts: int | None = None) -> Any:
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

