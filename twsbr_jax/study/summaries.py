"""Monte-Carlo summaries and map aggregates of sweep tables of any size, read in bounded memory.

A *source* is a sweep table: a ``.csv`` or ``.parquet`` file, or a partitioned Parquet dataset
(a directory of part files ``part-NNNNNN.parquet`` of one schema; files whose names start with
``_`` or ``.`` are metadata and are skipped). :func:`summarise` reads sources as record batches
with ``pyarrow.dataset`` (only the columns it needs: the ``by`` columns, ``fell`` and the
metrics), never as one table, and computes per group what :func:`twsbr_jax.study.maps.mc_summary`
computes in memory:

* ``samples``, ``survivors``, ``fall_probability`` and its Wilson score interval: exact (counts).
* p50 and p95 of each metric over the survivors: **exact**, the order statistics themselves found
  by selection over the values' order-preserving 64-bit keys (a pass for count / min / max, a
  pass for a histogram of ``2^16`` bins over the key range, then a pass that collects only the
  values of the bins holding the wanted ranks; a bin still too full is refined by another
  histogram pass, at most four in all), finished with NumPy's ``linear`` interpolation as
  :func:`numpy.percentile` does it: bit for bit the value ``np.percentile`` gives on the rows.
* CVaR95: the mean of the worst ``k = ceil(0.05 n)`` values (the ``k`` of ``maps.cvar``); the
  threshold order statistic is exact, and where the tail (the values from the threshold's bin
  up) holds at most :data:`COLLECT_CAP` values it is collected and averaged exactly as
  ``maps.cvar`` does (bit for bit); a larger tail is summed per bin and added with
  ``math.fsum``: a few ulp from the pairwise sum of ``maps.cvar``.
* mean: a group whose survivors fit in :data:`COLLECT_CAP` values is collected and averaged by
  NumPy as ``mc_summary`` does (bit for bit); a larger one is a compensated (Neumaier) sum of
  per-batch pairwise sums, a few ulp from NumPy's pairwise mean of all values.

Memory is bounded by the number of groups and metrics, not rows: one batch of rows, a histogram
of at most ``2^16`` counts and sums per group and metric (fewer bins when there are many, so that
all histograms together hold at most ``2^24`` bins), and collected values of at most
:data:`COLLECT_CAP` per wanted rank. A summary has at most ``max_groups`` groups (4,096).

Sample-size planning (:func:`samples_needed`): the samples a group needs for its fall share's
Wilson 95 % interval to be at most a given width.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Iterator, Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from twsbr_jax.core.types import StrPath

SUMMARY_METRICS = ("rms_tracking_error_m", "max_abs_theta_deg")

#: z of the two-sided 95 % normal quantile, for the Wilson score interval.
Z95 = 1.959963984540054

#: Rows per record batch read.
BATCH_ROWS = 1 << 17
#: The most values collected per group and metric for one wanted rank (and for a group's whole
#: survivors, for its mean and quantiles bit for bit as NumPy computes them in memory).
COLLECT_CAP = 1 << 16
#: The most histogram bins held at once (all groups and metrics together), and per histogram.
HIST_BUDGET = 1 << 24
HIST_BITS = 16
#: The most values collected whole (small groups) over all groups and metrics together.
SMALL_BUDGET = 1 << 23


def cvar_count(n: int, alpha: float = 0.95) -> int:
    """How many of ``n > 0`` values the upper-tail CVaR at ``alpha`` averages: ``ceil((1 -
    alpha) n)``, at least one (rounded to 9 decimals first: 1 - 0.95 > 0.05 in binary)."""
    return max(1, int(np.ceil(round((1.0 - alpha) * n, 9))))


def cvar(x: np.ndarray, alpha: float = 0.95) -> float:
    """Mean of the worst ``1 - alpha`` fraction (upper tail), at least one value."""
    x = np.sort(np.asarray(x, float))
    if x.size == 0:
        return float("nan")
    k = cvar_count(x.size, alpha)
    return float(x[-k:].mean())


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``k / n`` (95 % by default): stays inside [0, 1]
    and is not degenerate at ``k = 0`` or ``k = n``, unlike the normal approximation."""
    if n <= 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z / den * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends: no round-off residue
    hi = 1.0 if k == n else min(1.0, centre + half)
    return float(lo), float(hi)


def wilson_width(p: float, n: int, z: float = Z95) -> float:
    """Width of the Wilson score interval at an observed share ``p`` of ``n`` samples (the
    unclipped formula: ``2 z sqrt(p (1 - p) n + z^2 / 4) / (n + z^2)``, which at ``p = 0`` or
    ``1`` is the one-sided bound ``z^2 / (n + z^2)`` that :func:`wilson_interval` gives)."""
    return 2.0 * z * math.sqrt(p * (1.0 - p) * n + z * z / 4.0) / (n + z * z)


def samples_needed(p: float, width: float, z: float = Z95) -> int:
    """The fewest samples ``n >= 1`` whose Wilson interval at the observed share ``p`` is at most
    ``width`` wide (:func:`wilson_width`; it falls with ``n`` for every ``p``, so the answer is
    where it crosses ``width``: the larger root of a quadratic, then checked against the width
    itself). At ``p = 0`` (no falls) this is where the Wilson upper bound ``z^2 / (n + z^2)``
    reaches ``width``: ``n = z^2 (1 / width - 1)`` (the rule of three would say ``3 / width``).
    ``ValueError`` for ``p`` outside [0, 1] or ``width`` outside (0, 1]."""
    if not 0.0 <= p <= 1.0 or not math.isfinite(p):
        raise ValueError(f"a fall share must lie in [0, 1], got {p!r}")
    if not 0.0 < width <= 1.0 or not math.isfinite(width):
        raise ValueError(f"an interval width must lie in (0, 1], got {width!r}")
    a, zz = p * (1.0 - p), z * z
    # w(n) <= W  <=>  W^2 n^2 + (2 W^2 z^2 - 4 z^2 a) n + W^2 z^4 - z^4 >= 0
    qa, qb, qc = width * width, 2 * width * width * zz - 4 * zz * a, width * width * zz * zz - zz * zz
    root = (-qb + math.sqrt(max(qb * qb - 4 * qa * qc, 0.0))) / (2 * qa)
    n = max(1, math.ceil(root) - 1)
    while n > 1 and wilson_width(p, n - 1, z) <= width:  # the root's round-off, both ways
        n -= 1
    while wilson_width(p, n, z) > width:
        n += 1
    return n


def plan_samples(summary: pd.DataFrame, width: float | None = None,
                 rel_width: float | None = None, z: float = Z95) -> pd.DataFrame:
    """``summary`` (of :func:`summarise` or ``mc_summary``) with a column ``samples_needed``:
    per group, the samples (:func:`samples_needed`) its observed ``fall_probability`` needs for
    a Wilson 95 % interval at most ``width`` wide (absolute), or ``rel_width`` times the fall
    share (relative), or both (then the larger count, meeting both). A relative width has no
    answer at a fall share of 0 (the interval can never be narrower than 0 x 0): those groups
    get a missing value (``<NA>``); an absolute one at 0 is the Wilson upper bound's (see
    :func:`samples_needed`). ``ValueError`` when neither is given or one is out of range."""
    if width is None and rel_width is None:
        raise ValueError("give a target interval width, absolute or relative")
    if rel_width is not None and not (rel_width > 0 and math.isfinite(rel_width)):
        raise ValueError(f"a relative interval width must be a positive number, got {rel_width!r}")
    if width is not None:
        samples_needed(0.5, width, z)  # its range checked once, not per group
    need = []
    for p in summary["fall_probability"].to_numpy(float):
        ns: list[int | None] = []
        if width is not None:
            ns.append(samples_needed(float(p), width, z))
        if rel_width is not None:
            if p <= 0:
                ns.append(None)
            else:
                ns.append(samples_needed(float(p), min(1.0, rel_width * float(p)), z))
        need.append(None if None in ns else max(n for n in ns if n is not None))
    return summary.assign(samples_needed=pd.array(need, dtype="Int64"))


# --- sources ---------------------------------------------------------------------------------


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


def _fell(batch: pa.RecordBatch, path: pathlib.Path) -> np.ndarray:
    col = batch.column("fell")
    if col.null_count:
        raise ValueError(f"{str(path)!r} is not a sweep table ('fell' has missing values)")
    if pa.types.is_boolean(col.type):
        return col.to_numpy(zero_copy_only=False).astype(bool, copy=False)
    v = col.to_numpy()
    if not np.isin(v, (0, 1)).all():
        raise ValueError(f"{str(path)!r} is not a sweep table ('fell' is not true/false)")
    return v.astype(bool)


def _floats(batch: pa.RecordBatch, name: str) -> np.ndarray:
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


def _norm(v):
    return None if v is None or (isinstance(v, float) and v != v) or v is pd.NA else v


class _Groups:
    """Group keys seen so far, numbered in order of appearance."""

    def __init__(self, by: Sequence[str], max_groups: int) -> None:
        self.by, self.max_groups = list(by), max_groups
        self.ids: dict[tuple, int] = {}
        self.keys: list[tuple] = []

    def codes(self, batch: pa.RecordBatch) -> np.ndarray:
        codes, uniques = [], []
        for c in self.by:  # missing values encoded as a value of their own, as dropna=False
            d = pc.dictionary_encode(batch.column(c), null_encoding="encode")
            codes.append(d.indices.to_numpy(zero_copy_only=False).astype(np.int64))
            uniques.append(np.asarray(d.dictionary.to_pylist() + [None], dtype=object)[:-1])
        if len(codes) == 1:
            combo, local = codes[0], np.arange(len(uniques[0]))
            local_keys = [(u,) for u in uniques[0]]
        else:
            dims = [len(u) for u in uniques]
            flat = np.ravel_multi_index(codes, dims)
            present = np.flatnonzero(np.bincount(flat, minlength=math.prod(dims)))
            lut = np.zeros(math.prod(dims), np.int64)
            lut[present] = np.arange(len(present))
            local, combo = present, lut[flat]
            idx = np.unravel_index(local, dims)
            local_keys = [tuple(uniques[i][idx[i][j]] for i in range(len(dims)))
                          for j in range(len(local))]
        table = np.empty(len(local_keys), np.int64)
        for j, key in enumerate(local_keys):
            nk = tuple(_norm(v) for v in key)
            g = self.ids.get(nk)
            if g is None:
                if len(self.keys) >= self.max_groups:
                    raise ValueError(f"more than {self.max_groups} groups of {', '.join(self.by)}; "
                                     "group by fewer or coarser columns")
                g = self.ids[nk] = len(self.keys)
                self.keys.append(tuple(np.nan if _norm(v) is None and isinstance(v, float) else v
                                       for v in key))
            table[j] = g
        return table[combo]


def _split(codes: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """``(group, row positions in order)`` of each group present in a batch."""
    small = codes.astype(np.int16) if len(codes) and codes.max() < 1 << 15 else codes
    order = np.argsort(small, kind="stable")  # a radix sort for 16-bit codes
    sc = codes[order]
    cuts = np.flatnonzero(np.diff(sc)) + 1
    starts = np.concatenate(([0], cuts))
    return [(int(sc[s]), part) for s, part in zip(starts, np.split(order, cuts))]


def float_keys(v: np.ndarray) -> np.ndarray:
    """Order-preserving unsigned 64-bit keys of float64 values (``-0.0`` taken as ``0.0``):
    ``a < b`` exactly when ``key(a) < key(b)``, for all but NaN."""
    bits = (np.asarray(v, float) + 0.0).view(np.uint64)
    neg = (bits >> np.uint64(63)).astype(bool)
    return np.where(neg, ~bits, bits | np.uint64(1 << 63))


def key_floats(k) -> np.ndarray:
    """The float64 values of :func:`float_keys`' keys."""
    k = np.asarray(k, np.uint64)
    pos = (k >> np.uint64(63)).astype(bool)
    return np.where(pos, k & np.uint64((1 << 63) - 1), ~k).view(np.float64)


def percentile_from(prev: float, nxt: float, n: int, q: float) -> float:
    """``np.percentile(x, q)`` (method ``linear``) of ``n`` values from the two order statistics
    it interpolates between, ``prev = x[i]`` and ``nxt = x[i + 1]`` (sorted; ``i`` from
    :func:`percentile_ranks`), with NumPy's arithmetic: virtual index ``(n - 1) q / 100``,
    ``a + (b - a) t``, or ``b - (b - a) (1 - t)`` where ``t >= 0.5``."""
    virtual = (n - 1) * np.true_divide(q, 100)
    t = float(virtual - np.floor(virtual))
    a, b = np.float64(prev), np.float64(nxt)
    d = b - a
    return float(b - d * (1 - t)) if t >= 0.5 else float(a + d * t)


def percentile_ranks(n: int, q: float) -> tuple[int, int]:
    """The 0-based ranks of the two order statistics ``np.percentile(x, q)`` interpolates."""
    virtual = (n - 1) * np.true_divide(q, 100)
    i = int(np.floor(virtual))
    return min(max(i, 0), n - 1), min(max(i + 1, 0), n - 1)


class _Neumaier:
    __slots__ = ("c", "s")

    def __init__(self) -> None:
        self.s = self.c = 0.0

    def add(self, x: float) -> None:
        t = self.s + x
        self.c += (self.s - t) + x if abs(self.s) >= abs(x) else (x - t) + self.s
        self.s = t

    @property
    def value(self) -> float:
        return self.s + self.c


class _Target:
    """A wanted order statistic of one group and metric: its rank among the survivors, and the
    key window [lo, hi] known to hold it, ``off`` values below the window, ``count`` in it."""

    def __init__(self, rank: int, lo: int, hi: int, n: int) -> None:
        self.rank, self.lo, self.hi, self.off, self.count = rank, lo, hi, 0, n
        self.above_sum, self.above = 0.0, 0  # the values above the window (the CVaR's tail)
        self.value: float | None = None
        self.tail: np.ndarray | None = None  # CVaR: the sorted values from the window up


class _Stat:
    """One group's one metric: pass-1 counts, then the small route (all survivors collected) or
    the large one (targets found by selection)."""

    def __init__(self) -> None:
        self.n = self.nan = 0
        self.kmin, self.kmax = (1 << 64) - 1, 0
        self.sum = _Neumaier()
        self.values: list[np.ndarray] | None = None  # the small route
        self.targets: dict[int, _Target] = {}
        self.cvar_rank = -1
        self.mode = ""  # "small", "large", "" (no values or a NaN among them)


def summarise(source, by: Sequence[str] = ("controller", "gains"), *, ci: bool = False,
              metrics: Sequence[str] = SUMMARY_METRICS, max_groups: int = 4096,
              batch_rows: int = BATCH_ROWS, progress=None) -> pd.DataFrame:
    """:func:`twsbr_jax.study.maps.mc_summary` of sweep tables read in batches, in memory bounded
    by groups and metrics, not rows (the module's docstring says which statistics are exact).
    ``source``: one path or several (``.csv``, ``.parquet`` files, dataset directories; several
    are concatenated) or :class:`Source` objects. Same columns and rows as ``mc_summary``; on the
    same rows p50 / p95 equal NumPy's bit for bit, and so do mean and CVaR95 of groups whose
    survivors (tails) fit in :data:`COLLECT_CAP` values. ``progress``: a callable given the rows
    read after each batch (three or so passes). ``ValueError`` (one line) for a missing or
    unreadable source, a missing column, a ``fell`` not true/false, no rows or too many groups."""
    by, metrics = list(by), list(metrics)
    if not by:
        raise ValueError("a summary needs at least one column to group by")
    sources = (list(source) if isinstance(source, (list, tuple)) and source
               and isinstance(source[0], Source) else open_sources(source, [*by, *metrics]))
    cols = [*by, "fell", *metrics]
    groups = _Groups(by, max_groups)
    rows: list[int] = []
    falls: list[int] = []
    stats: list[list[_Stat]] = []
    seen = 0

    def tick(b):
        nonlocal seen
        seen += b.num_rows
        if progress is not None:
            progress(seen)

    # pass 1: counts, falls, NaNs, sums, key ranges
    for src, b in iter_batches(sources, cols, batch_rows):
        fell = _fell(b, src.path)
        codes = groups.codes(b)
        vals = {m: _floats(b, m) for m in metrics}
        while len(rows) < len(groups.keys):
            rows.append(0)
            falls.append(0)
            stats.append([_Stat() for _ in metrics])
        for g, pos in _split(codes):
            f = fell[pos]
            rows[g] += len(pos)
            nf = int(f.sum())
            falls[g] += nf
            ok = pos[~f] if nf else pos
            if not len(ok):
                continue
            for j, m in enumerate(metrics):
                v, st = vals[m][ok], stats[g][j]
                st.n += len(v)
                nan = np.isnan(v)
                if nan.any():
                    st.nan += int(nan.sum())
                    v = v[~nan]
                if len(v):
                    st.sum.add(float(np.sum(v)))
                    k = float_keys(v)
                    st.kmin, st.kmax = min(st.kmin, int(k.min())), max(st.kmax, int(k.max()))
        tick(b)
    if not groups.keys:
        raise ValueError(f"no rows in {', '.join(repr(str(s.path)) for s in sources)}")

    # routes: small (collected whole), large (selection), none
    small_left = SMALL_BUDGET
    large: list[_Stat] = []
    for g in range(len(groups.keys)):
        for st in stats[g]:
            if st.n == 0 or st.nan:
                continue
            if st.n <= COLLECT_CAP and st.n <= small_left:
                st.mode, st.values = "small", []
                small_left -= st.n
            else:
                st.mode = "large"
                large.append(st)
    bits = HIST_BITS
    while large and bits > 8 and len(large) << bits > HIST_BUDGET:
        bits -= 1
    cap = COLLECT_CAP
    for st in large:
        n = st.n
        ranks = {*percentile_ranks(n, 50), *percentile_ranks(n, 95)}
        st.cvar_rank = n - cvar_count(n)
        ranks.add(st.cvar_rank)
        st.targets = {r: _Target(r, st.kmin, st.kmax, n) for r in sorted(ranks)}

    def pending(st: _Stat):
        return [t for t in st.targets.values() if t.value is None and t.tail is None]

    def window_jobs(st: _Stat):
        """Distinct windows of a stat's unresolved targets: (lo, hi, collect?, shift, targets)."""
        jobs: dict[tuple, list[_Target]] = {}
        for t in pending(st):
            span = t.hi - t.lo
            if t.rank == st.cvar_rank and st.n - t.off <= cap:
                jobs.setdefault((t.lo, st.kmax, True, 0), []).append(t)
            elif t.count <= cap:
                jobs.setdefault((t.lo, t.hi, True, 0), []).append(t)
            else:
                shift = max(0, span.bit_length() - bits)
                jobs.setdefault((t.lo, t.hi, False, shift), []).append(t)
        return jobs

    first = any(st.mode == "small" for sts in stats for st in sts)  # a pass to collect them
    while first or any(pending(st) for st in large):
        plan = {id(st): window_jobs(st) for st in large}
        acc: dict[tuple, list] = {}
        for src, b in iter_batches(sources, cols, batch_rows):
            fell = _fell(b, src.path)
            codes = groups.codes(b)
            vals = {m: _floats(b, m) for m in metrics}
            for g, pos in _split(codes):
                f = fell[pos]
                ok = pos[~f]
                if not len(ok):
                    continue
                for j, m in enumerate(metrics):
                    st = stats[g][j]
                    if st.mode == "small" and first:
                        st.values.append(vals[m][ok])  # type: ignore[union-attr]
                        continue
                    jobs = plan.get(id(st))
                    if not jobs:
                        continue
                    v = vals[m][ok]
                    v = v[~np.isnan(v)]
                    k = float_keys(v)
                    for (lo, hi, collect, shift) in jobs:
                        sel = (k >= np.uint64(lo)) & (k <= np.uint64(hi))
                        a = acc.setdefault((id(st), lo, hi, collect, shift), [])
                        if collect:
                            a.append(v[sel])
                        else:
                            bins = ((k[sel] - np.uint64(lo)) >> np.uint64(shift)).astype(np.intp)
                            if not a:
                                a.extend([np.zeros(1 << bits, np.int64), np.zeros(1 << bits)])
                            a[0] += np.bincount(bins, minlength=1 << bits)
                            a[1] += np.bincount(bins, weights=v[sel], minlength=1 << bits)
            tick(b)
        first = False
        for st in large:
            for (lo, hi, collect, shift), targets in plan[id(st)].items():
                a = acc.get((id(st), lo, hi, collect, shift)) or []
                if collect:
                    got = np.sort(np.concatenate(a)) if a else np.zeros(0)
                    for t in targets:
                        t.value = float(got[t.rank - t.off])
                        if t.rank != st.cvar_rank:
                            continue
                        if hi == st.kmax:
                            t.tail = got
                        else:  # the window's values above the threshold join the tail's sum
                            up = got[got > t.value]
                            t.above += len(up)
                            t.above_sum += math.fsum(up.tolist())
                    continue
                counts, sums = a
                cum = np.cumsum(counts)
                for t in targets:
                    bi = int(np.searchsorted(cum, t.rank - t.off, side="right"))
                    below = int(cum[bi - 1]) if bi else 0
                    t.above += int(cum[-1] - cum[bi])
                    t.above_sum += math.fsum(sums[bi + 1:].tolist())
                    t.off += below
                    t.count = int(counts[bi])
                    t.lo, t.hi = lo + (bi << shift), min(lo + ((bi + 1) << shift) - 1, hi)
                    if t.lo == t.hi:  # one key: the value itself
                        t.value = float(key_floats(np.uint64(t.lo)))

    out = []
    order = _key_order(groups.keys, by)
    for g in order:
        row = dict(zip(by, groups.keys[g]))
        n, nf = rows[g], falls[g]
        row["samples"] = n
        row["fall_probability"] = nf / n
        if ci:
            lo, hi = wilson_interval(nf, n)
            row["fall_probability_wilson95_lo"] = lo
            row["fall_probability_wilson95_hi"] = hi
        row["survivors"] = n - nf
        for j, m in enumerate(metrics):
            row.update(_finish(stats[g][j], m))
        out.append(row)
    return pd.DataFrame(out)


def _finish(st: _Stat, m: str) -> dict:
    nan = float("nan")
    if st.mode == "small":
        x = np.concatenate(st.values)  # type: ignore[arg-type]
        return {f"{m}_mean": float(x.mean()), f"{m}_p50": float(np.percentile(x, 50)),
                f"{m}_p95": float(np.percentile(x, 95)), f"{m}_cvar95": cvar(x)}
    if st.mode != "large":
        return {f"{m}_{s}": nan for s in ("mean", "p50", "p95", "cvar95")}
    n, ts = st.n, st.targets

    def pct(q):
        i, j = percentile_ranks(n, q)
        return percentile_from(ts[i].value, ts[j].value, n, q)  # type: ignore[arg-type]

    t = ts[st.cvar_rank]
    kk = cvar_count(n)
    if t.tail is not None:
        c = float(t.tail[-kk:].mean())
    else:  # the values above the threshold, summed per bin; ties with it filled in
        c = (t.above_sum + (kk - t.above) * t.value) / kk  # type: ignore[operator]
    return {f"{m}_mean": st.sum.value / n, f"{m}_p50": pct(50), f"{m}_p95": pct(95),
            f"{m}_cvar95": float(c)}


def _key_order(keys: list[tuple], by: Sequence[str]) -> list[int]:
    """The groups in ``pandas.groupby(sort=True, dropna=False)`` order: by each column
    ascending, missing values last."""
    if not keys:
        return []
    k = pd.DataFrame(keys, columns=list(by))
    return k.sort_values(list(by), na_position="last", kind="mergesort").index.tolist()


# --- maps ------------------------------------------------------------------------------------


class AxisProfile(NamedTuple):
    """What one pass over a table says about its axis columns: rows, the distinct values of each
    column (sorted; None where there are more than ``max_distinct``), and each one's range."""

    rows: int
    values: dict
    ranges: dict

    def varying(self) -> list[str]:
        """The columns with more than one value, in the table's order."""
        return [c for c, v in self.values.items() if v is None or len(v) > 1]


def axis_profile(sources: Sequence[Source], columns: Sequence[str],
                 max_distinct: int = 4096) -> AxisProfile:
    """:class:`AxisProfile` of ``columns`` of ``sources`` in one pass of batches."""
    seen: dict = {c: set() for c in columns}
    ranges: dict = {c: (math.inf, -math.inf) for c in columns}
    rows = 0
    for _, b in iter_batches(sources, [*columns, "fell"]):
        rows += b.num_rows
        for c in columns:
            v = _floats(b, c)
            v = v[~np.isnan(v)]
            if not len(v):
                continue
            lo, hi = ranges[c]
            ranges[c] = (min(lo, float(v.min())), max(hi, float(v.max())))
            if seen[c] is not None:
                seen[c].update(np.unique(v).tolist())
                if len(seen[c]) > max_distinct:
                    seen[c] = None
    values = {c: None if s is None else np.array(sorted(s)) for c, s in seen.items()}
    return AxisProfile(rows, values, ranges)


#: The linear-stability columns a map outlines.
STABILITY_COLUMNS = ("stable_linear", "stable_digital")


def map_cells(source, metric: str, x: str, y: str, *, profile: AxisProfile | None = None,
              max_cells: int = 1 << 22) -> pd.DataFrame:
    """Per cell ``(y, x)`` of a sweep table's grid, streamed in batches: ``samples``, ``falls``,
    ``fall_share``, ``survivors`` and ``{metric}_mean`` (over the survivors, NaN skipped, NaN
    where all fell) and, where the table has them, the share of ``stable_linear`` /
    ``stable_digital``. One row per cell present, sorted by ``y`` then ``x``. ``ValueError``
    where an axis has too many distinct values or the grid more than ``max_cells`` cells."""
    sources = (list(source) if isinstance(source, (list, tuple)) and source
               and isinstance(source[0], Source) else open_sources(source, [x, y, metric]))
    prof = profile or axis_profile(sources, [x, y])
    xs, ys = prof.values[x], prof.values[y]
    if xs is None or ys is None or len(xs) * len(ys) > max_cells:
        raise ValueError(f"{x} x {y} is not a grid of at most {max_cells} cells")
    stab = [c for c in STABILITY_COLUMNS if all(c in s.columns for s in sources)]
    size = len(xs) * len(ys)
    acc = {k: np.zeros(size) for k in ("samples", "falls", "sum", "count", *stab)}
    for src, b in iter_batches(sources, [x, y, metric, "fell", *stab]):
        fell = _fell(b, src.path)
        vx, vy, vm = _floats(b, x), _floats(b, y), _floats(b, metric)
        ix, iy = np.searchsorted(xs, vx), np.searchsorted(ys, vy)
        ix, iy = np.minimum(ix, len(xs) - 1), np.minimum(iy, len(ys) - 1)
        keep = (xs[ix] == vx) & (ys[iy] == vy)  # NaN axes dropped, as pivot_table does
        cell = (iy * len(xs) + ix)[keep]
        fell, vm = fell[keep], vm[keep]
        acc["samples"] += np.bincount(cell, minlength=size)
        acc["falls"] += np.bincount(cell, weights=fell, minlength=size)
        good = ~fell & ~np.isnan(vm)
        acc["sum"] += np.bincount(cell[good], weights=vm[good], minlength=size)
        acc["count"] += np.bincount(cell[good], minlength=size)
        for c in stab:
            s = _floats(b, c)[keep]
            acc[c] += np.bincount(cell, weights=np.nan_to_num(s), minlength=size)
    present = acc["samples"] > 0
    iy, ix = np.divmod(np.arange(size), len(xs))
    n = acc["samples"]
    with np.errstate(invalid="ignore", divide="ignore"):
        d = {y: ys[iy], x: xs[ix], "samples": n.astype(np.int64), "falls": acc["falls"].astype(np.int64),
             "fall_share": acc["falls"] / n, "survivors": (n - acc["falls"]).astype(np.int64),
             f"{metric}_mean": np.where(acc["count"] > 0, acc["sum"] / acc["count"], np.nan)}
        d.update({c: acc[c] / n for c in stab})
    return pd.DataFrame(d)[present].reset_index(drop=True)


def splitmix64(v: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser of unsigned 64-bit integers: a fixed, well-mixed hash."""
    z = np.asarray(v).astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def sample_rows(source, columns: Sequence[str], k: int = 200_000) -> tuple[pd.DataFrame, int]:
    """At most ``k`` rows of ``columns`` of sweep tables, streamed: the rows whose hash of the
    ``sample`` column (:func:`splitmix64`; the row's position where there is none) is among
    the ``k`` smallest, so the same rows whatever the batches (a bottom-k sample: uniform and
    deterministic), in table order; and the number of rows read. Every row when there are at
    most ``k``. Memory: about ``2 k`` rows."""
    sources = (list(source) if isinstance(source, (list, tuple)) and source
               and isinstance(source[0], Source) else open_sources(source, columns))
    has_sample = all("sample" in s.columns for s in sources)
    need = list(dict.fromkeys([*columns, *(["sample"] if has_sample else [])]))
    kept: dict[str, np.ndarray] | None = None
    h_kept = np.zeros(0, np.uint64)
    pos_kept = np.zeros(0, np.int64)
    rows = 0

    def shrink(h, pos, cols, m):
        o = np.lexsort((pos, h))[:m]
        return h[o], pos[o], {c: a[o] for c, a in cols.items()}

    for _, b in iter_batches(sources, need):
        df = b.to_pandas()
        pos = np.arange(rows, rows + b.num_rows, dtype=np.int64)
        rows += b.num_rows
        ident = df["sample"].to_numpy(np.int64) if has_sample else pos
        h = splitmix64(ident.astype(np.uint64))
        if kept is not None and len(h_kept) >= k:
            thr = np.sort(h_kept)[k - 1]
            m = h <= thr
            df, pos, h = df[m], pos[m], h[m]
        cols = {c: df[c].to_numpy() for c in columns}
        if kept is None:
            kept, h_kept, pos_kept = cols, h, pos
        else:
            kept = {c: np.concatenate([kept[c], cols[c]]) for c in columns}
            h_kept, pos_kept = np.concatenate([h_kept, h]), np.concatenate([pos_kept, pos])
        if len(h_kept) > 2 * k:
            h_kept, pos_kept, kept = shrink(h_kept, pos_kept, kept, k)
    if kept is None:
        return pd.DataFrame({c: [] for c in columns}), 0
    if len(h_kept) > k:
        h_kept, pos_kept, kept = shrink(h_kept, pos_kept, kept, k)
    o = np.argsort(pos_kept, kind="stable")
    return pd.DataFrame({c: kept[c][o] for c in columns}), rows
