"""Monte-Carlo summaries of sweep tables of any size, read in bounded memory.

:func:`summarise` reads sweep tables (sources: :mod:`twsbr_jax.study.sources`) as record batches
(only the columns it needs: the ``by`` columns, ``fell`` and the metrics), never as one table,
and computes per group what :func:`twsbr_jax.study.maps.mc_summary` computes in memory:

* ``samples``, ``survivors``, ``fall_probability`` and its Wilson score interval: exact (counts).
* p50 and p95 of each metric over the survivors: **exact**, the order statistics themselves found
  by selection over the values' order-preserving 64-bit keys (a pass for count / min / max, a
  pass for a histogram of ``2^16`` bins over the key range, then a pass that collects only the
  values of the bins holding the wanted ranks; a bin still too full is refined by another
  histogram pass, at most four in all), finished with NumPy's ``linear`` interpolation as
  :func:`numpy.percentile` does it: bit for bit the value ``np.percentile`` gives on the rows.
* CVaR95: the mean of the worst ``k = ceil(0.05 n)`` values (the ``k`` of ``stats.cvar``); the
  threshold order statistic is exact, and where the tail (the values from the threshold's bin
  up) holds at most :data:`COLLECT_CAP` values it is collected and averaged exactly as
  ``stats.cvar`` does (bit for bit); a larger tail is summed per bin and added with
  ``math.fsum``: a few ulp from the pairwise sum of ``stats.cvar``.
* mean: a group whose survivors fit in :data:`COLLECT_CAP` values is collected and averaged by
  NumPy as ``mc_summary`` does (bit for bit); a larger one is a compensated (Neumaier) sum of
  per-batch pairwise sums, a few ulp from NumPy's pairwise mean of all values.

Memory is bounded by the number of groups and metrics, not rows: one batch of rows, a histogram
of at most ``2^16`` counts and sums per group and metric (fewer bins when there are many, so that
all histograms together hold at most ``2^24`` bins), and collected values of at most
:data:`COLLECT_CAP` per wanted rank. A summary has at most ``max_groups`` groups (4,096).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.study.groups import GroupIndex, group_order, split_groups
from twsbr_jax.study.order_stats import (
    NeumaierSum,
    float_keys,
    key_floats,
    percentile_from,
    percentile_ranks,
)
from twsbr_jax.study.sources import BATCH_ROWS, Source, as_sources, fell_column, float_column, iter_batches
from twsbr_jax.study.stats import cvar, cvar_count, wilson_interval

SUMMARY_METRICS = ("rms_tracking_error_m", "max_abs_theta_deg")

#: The most values collected per group and metric for one wanted rank (and for a group's whole
#: survivors, for its mean and quantiles bit for bit as NumPy computes them in memory).
COLLECT_CAP = 1 << 16
#: The most histogram bins held at once (all groups and metrics together), and per histogram.
HIST_BUDGET = 1 << 24
HIST_BITS = 16
#: The most values collected whole (small groups) over all groups and metrics together.
SMALL_BUDGET = 1 << 23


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
        self.sum = NeumaierSum()
        self.values: list[np.ndarray] | None = None  # the small route
        self.targets: dict[int, _Target] = {}
        self.cvar_rank = -1
        self.mode = ""  # "small", "large", "" (no values or a NaN among them)

    def count(self, v: np.ndarray) -> None:
        """Pass 1: the survivors' values ``v`` of a batch in the count, NaNs, sum and key range."""
        self.n += len(v)
        nan = np.isnan(v)
        if nan.any():
            self.nan += int(nan.sum())
            v = v[~nan]
        if len(v):
            self.sum.add(float(np.sum(v)))
            k = float_keys(v)
            self.kmin, self.kmax = min(self.kmin, int(k.min())), max(self.kmax, int(k.max()))

    def pending(self) -> list[_Target]:
        """The targets whose value (or the CVaR's tail) is not found yet."""
        return [t for t in self.targets.values() if t.value is None and t.tail is None]


class _Batches:
    """The passes' batches: each as ``(fell, group codes, {metric: values})``, the rows read so far
    given to ``progress`` after each batch (of every pass)."""

    def __init__(self, sources: Sequence[Source], by: Sequence[str], metrics: Sequence[str],
                 groups: GroupIndex, batch_rows: int, progress: Callable[[int], object] | None):
        self.sources, self.metrics, self.groups = sources, list(metrics), groups
        self.cols, self.batch_rows, self.progress = [*by, "fell", *metrics], batch_rows, progress
        self.seen = 0

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]]:
        for src, b in iter_batches(self.sources, self.cols, self.batch_rows):
            fell = fell_column(b, src.path)
            codes = self.groups.codes(b)
            yield fell, codes, {m: float_column(b, m) for m in self.metrics}
            self.seen += b.num_rows
            if self.progress is not None:
                self.progress(self.seen)


class _Counts(NamedTuple):
    """Pass 1's per group: rows, falls, and per metric its :class:`_Stat`."""

    rows: list[int]
    falls: list[int]
    stats: list[list[_Stat]]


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
    sources = as_sources(source, [*by, *metrics])
    groups = GroupIndex(by, max_groups)
    batches = _Batches(sources, by, metrics, groups, batch_rows, progress)
    counts = _count(batches, groups, len(metrics))
    if not groups.keys:
        raise ValueError(f"no rows in {', '.join(repr(str(s.path)) for s in sources)}")
    large, bits = _routes(counts.stats)
    first = any(st.mode == "small" for sts in counts.stats for st in sts)  # a pass to collect them
    while first or any(st.pending() for st in large):
        plan = {id(st): _window_jobs(st, bits) for st in large}
        acc = _select_pass(batches, counts.stats, plan, first, bits)
        first = False
        for st in large:
            _narrow(st, plan[id(st)], acc)
    return _summary_table(groups, by, counts, metrics, ci)


def _count(batches: _Batches, groups: GroupIndex, n_metrics: int) -> _Counts:
    """Pass 1: counts, falls, NaNs, sums, key ranges."""
    counts = _Counts([], [], [])
    rows, falls, stats = counts
    for fell, codes, vals in batches:
        while len(rows) < len(groups.keys):
            rows.append(0)
            falls.append(0)
            stats.append([_Stat() for _ in range(n_metrics)])
        for g, pos in split_groups(codes):
            f = fell[pos]
            rows[g] += len(pos)
            nf = int(f.sum())
            falls[g] += nf
            ok = pos[~f] if nf else pos
            if not len(ok):
                continue
            for j, m in enumerate(batches.metrics):
                stats[g][j].count(vals[m][ok])
    return counts


def _routes(stats: list[list[_Stat]]) -> tuple[list[_Stat], int]:
    """Each stat's route, small (collected whole), large (selection) or none; the large ones
    (their targets set) and the bits of their histograms."""
    small_left = SMALL_BUDGET
    large: list[_Stat] = []
    for sts in stats:
        for st in sts:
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
    for st in large:
        n = st.n
        ranks = {*percentile_ranks(n, 50), *percentile_ranks(n, 95)}
        st.cvar_rank = n - cvar_count(n)
        ranks.add(st.cvar_rank)
        st.targets = {r: _Target(r, st.kmin, st.kmax, n) for r in sorted(ranks)}
    return large, bits


def _window_jobs(st: _Stat, bits: int) -> dict[tuple, list[_Target]]:
    """Distinct windows of a stat's unresolved targets: (lo, hi, collect?, shift) -> targets."""
    cap = COLLECT_CAP
    jobs: dict[tuple, list[_Target]] = {}
    for t in st.pending():
        span = t.hi - t.lo
        if t.rank == st.cvar_rank and st.n - t.off <= cap:
            jobs.setdefault((t.lo, st.kmax, True, 0), []).append(t)
        elif t.count <= cap:
            jobs.setdefault((t.lo, t.hi, True, 0), []).append(t)
        else:
            shift = max(0, span.bit_length() - bits)
            jobs.setdefault((t.lo, t.hi, False, shift), []).append(t)
    return jobs


def _select_pass(batches: _Batches, stats: list[list[_Stat]], plan: dict, first: bool,
                 bits: int) -> dict[tuple, list]:
    """A pass over the rows: the small stats' values collected (on the ``first`` pass), and per
    window job of ``plan`` its values (collect) or its histogram of counts and sums."""
    acc: dict[tuple, list] = {}
    for fell, codes, vals in batches:
        for g, pos in split_groups(codes):
            f = fell[pos]
            ok = pos[~f]
            if not len(ok):
                continue
            for j, m in enumerate(batches.metrics):
                st = stats[g][j]
                if st.mode == "small" and first:
                    st.values.append(vals[m][ok])  # type: ignore[union-attr]
                    continue
                jobs = plan.get(id(st))
                if jobs:
                    _accumulate(acc, id(st), jobs, vals[m][ok], bits)
    return acc


def _accumulate(acc: dict[tuple, list], key: int, jobs, v: np.ndarray, bits: int) -> None:
    v = v[~np.isnan(v)]
    k = float_keys(v)
    for (lo, hi, collect, shift) in jobs:
        sel = (k >= np.uint64(lo)) & (k <= np.uint64(hi))
        a = acc.setdefault((key, lo, hi, collect, shift), [])
        if collect:
            a.append(v[sel])
        else:
            bins = ((k[sel] - np.uint64(lo)) >> np.uint64(shift)).astype(np.intp)
            if not a:
                a.extend([np.zeros(1 << bits, np.int64), np.zeros(1 << bits)])
            a[0] += np.bincount(bins, minlength=1 << bits)
            a[1] += np.bincount(bins, weights=v[sel], minlength=1 << bits)


def _narrow(st: _Stat, jobs: dict[tuple, list[_Target]], acc: dict[tuple, list]) -> None:
    """A stat's targets after a pass: found in a collected window, or narrowed to one bin."""
    for (lo, hi, collect, shift), targets in jobs.items():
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


def _summary_table(groups: GroupIndex, by: list[str], counts: _Counts, metrics: list[str],
                   ci: bool) -> pd.DataFrame:
    out = []
    for g in group_order(groups.keys, by):
        row = dict(zip(by, groups.keys[g]))
        n, nf = counts.rows[g], counts.falls[g]
        row["samples"] = n
        row["fall_probability"] = nf / n
        if ci:
            lo, hi = wilson_interval(nf, n)
            row["fall_probability_wilson95_lo"] = lo
            row["fall_probability_wilson95_hi"] = hi
        row["survivors"] = n - nf
        for j, m in enumerate(metrics):
            row.update(_finish(counts.stats[g][j], m))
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
