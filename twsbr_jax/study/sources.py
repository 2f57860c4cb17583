"""Sweep tables opened for reading in batches: a *source* is a ``.csv`` or ``.parquet`` file, or a
partitioned Parquet dataset (a directory of part files ``part-NNNNNN.parquet`` of one schema;
files whose names start with ``_`` or ``.`` are metadata and are skipped), read with
``pyarrow`` a record batch at a time, only the columns asked for, never as one table."""

from __future__ import annotations

import pathlib
from collections.abc import Iterator, Sequence
from typing import NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from twsbr_jax.core.types import StrPath

#: Rows per record batch read.
BATCH_ROWS = 1 << 17


class Source(NamedTuple):
    """A sweep table opened for reading in batches: its path and its ``pyarrow`` dataset."""

    path: pathlib.Path
    dataset: pads.Dataset

    @property
    def columns(self) -> list[str]:
        return list(self.dataset.schema.names)


def numeric_columns(source: Source) -> list[str]:
    """The columns of a source whose values are numbers (booleans included)."""
    t = pa.types
    return [f.name for f in source.dataset.schema
            if t.is_boolean(f.type) or t.is_integer(f.type) or t.is_floating(f.type)]


def _first_line(e: Exception) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__


def open_source(path: StrPath) -> Source:
    """A sweep table opened lazily: a ``.csv`` or ``.parquet`` file, or a directory holding a
    partitioned Parquet dataset (its ``_``/``.`` metadata files skipped). ``ValueError`` naming
    the path for one that is missing, unreadable, an empty dataset or not a sweep table (no
    ``fell`` column, or one that is not true/false)."""
    p = pathlib.Path(path)
    try:
        if p.is_dir():
            d = pads.dataset(p, format="parquet")
            if not d.files:
                raise ValueError(f"{str(p)!r} holds no part files (an empty dataset)")
        elif p.is_file():
            if p.suffix not in (".csv", ".parquet"):
                raise ValueError(f"cannot read {str(p)!r} as a sweep table: not .csv or .parquet")
            d = pads.dataset(p, format=p.suffix[1:])
            d.schema  # noqa: B018  (a CSV is read on its first access)
        else:
            raise ValueError(f"no such file or dataset: {str(p)!r}")
    except pa.ArrowException as e:  # (some are ValueErrors too)
        raise ValueError(f"cannot read {str(p)!r} as a sweep table: {_first_line(e)}") from None
    except ValueError:
        raise
    except Exception as e:  # pyarrow's many parse errors: one line, the file
        raise ValueError(f"cannot read {str(p)!r} as a sweep table: {_first_line(e)}") from None
    names = d.schema.names
    if "fell" not in names:
        raise ValueError(f"{str(p)!r} is not a sweep table (no column 'fell')")
    t = d.schema.field("fell").type
    if not (pa.types.is_boolean(t) or pa.types.is_integer(t)):
        raise ValueError(f"{str(p)!r} is not a sweep table ('fell' is not true/false)")
    return Source(p, d)


def open_sources(paths: StrPath | Sequence[StrPath], columns: Sequence[str] = ()) -> list[Source]:
    """:func:`open_source` of each path (one path or several), each checked to hold
    ``columns`` (``ValueError``: the missing columns, the path and the columns it has)."""
    many = [paths] if isinstance(paths, (str, pathlib.Path)) else list(paths)  # type: ignore[arg-type]
    sources = [open_source(p) for p in many]
    for s in sources:
        missing = [c for c in columns if c not in s.columns]
        if missing:
            raise ValueError(f"unknown column {', '.join(missing)} in {str(s.path)!r}; it has "
                             f"{', '.join(s.columns)}")
    if not sources:
        raise ValueError("no sweep table given")
    return sources


def fell_column(batch: pa.RecordBatch, path: pathlib.Path) -> np.ndarray:
    """The ``fell`` column of a batch of the table at ``path`` as booleans (``ValueError`` for
    missing values or numbers other than 0 and 1)."""
    col = batch.column("fell")
    if col.null_count:
        raise ValueError(f"{str(path)!r} is not a sweep table ('fell' has missing values)")
    if pa.types.is_boolean(col.type):
        return col.to_numpy(zero_copy_only=False).astype(bool, copy=False)
    v = col.to_numpy()
    if not np.isin(v, (0, 1)).all():
        raise ValueError(f"{str(path)!r} is not a sweep table ('fell' is not true/false)")
    return v.astype(bool)


def float_column(batch: pa.RecordBatch, name: str) -> np.ndarray:
    """A numeric column of a batch as float64 (``ValueError`` for one that is not numeric)."""
    col = batch.column(name)
    if pa.types.is_boolean(col.type) or pa.types.is_integer(col.type) or pa.types.is_floating(col.type):
        return np.asarray(col.cast(pa.float64()).to_numpy(zero_copy_only=False), dtype=float)
    raise ValueError(f"column {name!r} is not numeric ({col.type})")


def iter_batches(sources: Sequence[Source], columns: Sequence[str],
                 batch_rows: int = BATCH_ROWS) -> Iterator[tuple[Source, pa.RecordBatch]]:
    """The record batches of the ``columns`` of each source in turn (part files in name order).
    Parquet is read a file and a row group at a time (``ParquetFile.iter_batches``: no
    read-ahead, so memory holds one row group, not the dataset scanner's queue of files)."""
    cols = list(dict.fromkeys(columns))
    for s in sources:
        f = ""
        try:
            if isinstance(s.dataset, pads.FileSystemDataset) and isinstance(
                    s.dataset.format, pads.ParquetFileFormat):
                for f in s.dataset.files:
                    with pq.ParquetFile(f) as pf:
                        missing = [c for c in cols if c not in pf.schema_arrow.names]
                        if missing:
                            raise ValueError(f"unknown column {', '.join(missing)} in {f!r}")
                        for b in pf.iter_batches(batch_size=batch_rows, columns=cols):
                            if b.num_rows:
                                yield s, b
                continue
            for b in s.dataset.scanner(columns=cols, batch_size=batch_rows).to_batches():
                if b.num_rows:
                    yield s, b
        except pa.ArrowException as e:  # (some are ValueErrors too): one line, the file
            where = str(s.path) if s.path.is_file() else f"{s.path}/{pathlib.Path(f).name}"
            raise ValueError(f"cannot read {where!r} as a sweep table: {_first_line(e)}") from None
        except ValueError:
            raise
        except Exception as e:
            raise ValueError(f"cannot read {str(s.path)!r} as a sweep table: {_first_line(e)}") from None


def as_sources(source, columns: Sequence[str] = ()) -> list[Source]:
    """``source`` as sources: itself where it is a non-empty list or tuple of :class:`Source`
    objects, else :func:`open_sources` of its path or paths, checked to hold ``columns``."""
    if isinstance(source, (list, tuple)) and source and isinstance(source[0], Source):
        return list(source)
    return open_sources(source, columns)
