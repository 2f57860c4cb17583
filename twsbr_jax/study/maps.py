"""Robustness pictures and Monte-Carlo summaries of sweep tables (in memory; those of tables of
any size, streamed in bounded memory, are :mod:`twsbr_jax.study.summaries`'s)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.core import validate
from twsbr_jax.core.types import StrPath
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.store import guard_writes, output_lock
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.study.cases import PAPER_CASES
from twsbr_jax.study.cells import axis_profile, map_cells
from twsbr_jax.study.plan import Execution, SweepPlan
from twsbr_jax.study.sources import numeric_columns, open_sources
from twsbr_jax.study.stats import Z95 as Z95
from twsbr_jax.study.stats import cvar, wilson_interval
from twsbr_jax.study.subsample import sample_rows
from twsbr_jax.study.summaries import SUMMARY_METRICS as SUMMARY_METRICS
from twsbr_jax.study.summaries import summarise
from twsbr_jax.study.sweep import MAX_FILE_SAMPLES, parse_plan, plan_axes, plan_count, sweep
from twsbr_jax.study.uncertainty import PARAM_COLUMNS, scalar_columns

if TYPE_CHECKING:  # matplotlib is imported where a figure is drawn: `import twsbr_jax` stays 0.4 s lighter
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure


def mc_summary(df, by=("controller", "gains"), *, ci: bool = False,
               metrics=SUMMARY_METRICS) -> pd.DataFrame:
    """Fall probability and, over the samples that did not fall, mean / p50 / p95 / CVaR95 of
    the tracking error and peak tilt (or ``metrics``). A fallen sample is counted in
    ``fall_probability`` only: its metrics cover a truncated run and would bias the statistics.
    ``ci``: also ``fall_probability_wilson95_lo`` / ``_hi``, the Wilson score 95 % interval of
    the fall probability (off by default, so the columns of earlier summaries stay as they were).
    ``df``: a sweep table in memory, or the path(s) of sweep tables (files, partitioned Parquet
    dataset directories), which are streamed in bounded memory by
    :func:`twsbr_jax.study.summaries.summarise` (its docstring says which statistics are exact).
    """
    if not isinstance(df, pd.DataFrame):
        return summarise(df, by, ci=ci, metrics=metrics)
    rows = []
    for key, g in df.groupby(list(by), sort=True, dropna=False):
        row = dict(zip(by, key if isinstance(key, tuple) else (key,)))
        row["samples"] = len(g)
        fell = g["fell"].astype(bool)
        row["fall_probability"] = float(fell.mean())
        if ci:
            lo, hi = wilson_interval(int(fell.sum()), len(g))
            row["fall_probability_wilson95_lo"] = lo
            row["fall_probability_wilson95_hi"] = hi
        ok = g[~fell]
        row["survivors"] = len(ok)
        for m in metrics:
            x = ok[m].to_numpy(float)
            row[f"{m}_mean"] = float(x.mean()) if x.size else float("nan")
            row[f"{m}_p50"] = float(np.percentile(x, 50)) if x.size else float("nan")
            row[f"{m}_p95"] = float(np.percentile(x, 95)) if x.size else float("nan")
            row[f"{m}_cvar95"] = cvar(x)
        rows.append(row)
    return pd.DataFrame(rows)


def read_sweep_tables(files, by=("controller", "gains"), metrics=SUMMARY_METRICS) -> pd.DataFrame:
    """Sweep tables (``.csv`` or ``.parquet`` files, or partitioned Parquet dataset directories)
    read whole and concatenated, for :func:`mc_summary` (for tables too large for memory pass
    their paths to :func:`mc_summary`, which streams them). ``ValueError`` naming the file for
    one that is missing or unreadable, is not a sweep table (no ``fell`` column, or a ``fell``
    that is not true/false) or lacks a column of ``by`` or ``metrics``."""
    import pathlib

    frames = []
    for f in files:
        p = pathlib.Path(f)
        if p.is_dir():
            (src,) = open_sources(p, [*by, *metrics])
            d = src.dataset.to_table().to_pandas()
            frames.append(d.assign(fell=d["fell"].astype(bool)))
            continue
        if not p.is_file():
            raise ValueError(f"no such file: {str(p)!r}")
        try:
            if p.suffix == ".parquet":
                d = pd.read_parquet(p)
            elif p.suffix == ".csv":
                d = pd.read_csv(p)
            else:
                raise ValueError("not .csv or .parquet")
        except Exception as e:  # pandas' and pyarrow's many parse errors: one line, the file
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ValueError(f"cannot read {str(p)!r} as a sweep table: {msg}") from None
        if "fell" not in d:
            raise ValueError(f"{str(p)!r} is not a sweep table (no column 'fell')")
        fell = d["fell"]
        if fell.dtype != bool and not (fell.isin([0, 1]).all() and fell.notna().all()):
            raise ValueError(f"{str(p)!r} is not a sweep table ('fell' is not true/false)")
        missing = [c for c in (*by, *metrics) if c not in d]
        if missing:
            raise ValueError(f"unknown column {', '.join(missing)} in {str(p)!r}; it has "
                             f"{', '.join(map(str, d.columns))}")
        frames.append(d.assign(fell=fell.astype(bool)))
    return pd.concat(frames, ignore_index=True)


class ColourScale(NamedTuple):
    norm: Normalize
    note: str  # "log scale", "clipped to p1-p99" or "linear scale": said on the colour bar
    extend: str  # the colour bar's arrows: "neither", "min", "max" or "both"


def colour_scale(values, *, decades: float = 2.0, clip=(1.0, 99.0)) -> ColourScale:
    """The colour scale of a map's finite ``values``: logarithmic when they are all positive
    and span more than ``decades`` decades; else linear, clipped to the ``clip`` percentiles
    when the values outside them (outliers) would stretch the scale more than twofold; else
    linear over the full range."""
    from matplotlib.colors import LogNorm, Normalize

    v = np.asarray(values, float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return ColourScale(Normalize(), "linear scale", "neither")
    lo, hi = float(v.min()), float(v.max())
    if lo > 0 and np.log10(hi / lo) > decades:
        return ColourScale(LogNorm(lo, hi), "log scale", "neither")
    plo, phi = (float(q) for q in np.percentile(v, clip))
    if phi > plo and (phi - plo) < 0.5 * (hi - lo):
        extend = {(True, True): "both", (True, False): "min", (False, True): "max"}[
            (lo < plo, hi > phi)]
        return ColourScale(Normalize(plo, phi), f"clipped to p{clip[0]:g}–p{clip[1]:g}", extend)
    return ColourScale(Normalize(lo, hi), "linear scale", "neither")


#: Columns of a sweep table that are not axes of a map.
_NOT_AXES = frozenset({"sample", "seed", "controller", "gains", "case", "fell",
                       "dtheta_vs_case1_deg", "max_real_eig_per_s", "stable_linear",
                       "spectral_radius", "stable_digital", "dt_too_coarse"})


def axis_columns(df: pd.DataFrame) -> list[str]:
    """The columns of a sweep table that a map can span (the sample table's, not the results')."""
    return [c for c in df.columns if c not in _NOT_AXES and c not in METRIC_NAMES]


def axis_column(name: str, columns) -> str:
    """The column of the map axis ``name``: a column itself or a short name as the command line
    spells the axis (``mp``, ``disturbance``, ``torque-limit``, ``delay_steps``, ``Mw``, ...)."""
    columns = list(columns)
    if name in columns:
        return name
    aliases = {"mp": "Mp_kg", "disturbance": "disturbance_Nm"}
    aliases.update({k.lower(): v for k, v in PARAM_COLUMNS.items()})
    aliases.update(scalar_columns())
    key = str(name).strip().lower().replace("-", "_")
    col = aliases.get(key) or next((c for c in columns if c.lower() == key), None)
    if col is not None and col in columns:
        return col
    raise ValueError(f"unknown map axis {name!r}; choose from {', '.join(columns)} "
                     "(or mp, disturbance)")


def pick_axes(columns, varying, x: str | None = None, y: str | None = None):
    """``(x, y)`` of a map over a table with axis ``columns`` of which ``varying`` vary: ``x``
    and ``y`` as given (short names allowed, :func:`axis_column`), each one not given the first
    varying column not already taken (body mass and disturbance in a mass x pulse sweep);
    ``y`` is None when nothing is left for it (a line plot)."""
    columns = list(columns)
    if not columns:
        raise ValueError("the table has no axis columns to map over (Mp_kg, disturbance_Nm, ...)")
    x = None if x is None else axis_column(x, columns)
    y = None if y is None else axis_column(y, columns)
    if x is not None and x == y:
        raise ValueError(f"the map's two axes are both {x}; give two different columns")
    rest = [c for c in varying if c not in (x, y)]
    if x is None:
        x = rest.pop(0) if rest else None
    if y is None:
        y = rest.pop(0) if rest else None
    if x is None:
        x, y = (y, None) if y is not None else ("Mp_kg" if "Mp_kg" in columns else columns[0], None)
    return x, y


#: Axis labels of the columns a map can span.
LABELS = {"Mp_kg": "body mass Mp [kg]", "disturbance_Nm": "disturbance pulse [N m]",
          "torque_limit_Nm": "torque limit per wheel [N m]", "delay_steps": "delay [control periods]",
          "slew_limit_Nm_per_s": "slew limit [N m/s]", "motor_tau_s": "motor time constant [s]"}


def _geometric(v: np.ndarray) -> bool:
    steps = np.diff(v)
    return len(v) > 2 and v.min() > 0 and not np.allclose(steps, steps[0], rtol=1e-6)


#: The linear-stability columns a map outlines, their lines and legend names.
_STABILITY = (("stable_linear", "magenta", "--", "linear-stability boundary (stable_linear)"),
              ("stable_digital", "tab:orange", "-.", "digital-stability boundary (stable_digital)"))


def _scattered_log(v: np.ndarray) -> bool:
    """Log axis for scattered (Monte-Carlo) values: all positive, spanning over two decades,
    and spread evenly in log rather than linearly (a loguniform draw, not a uniform one from
    near 0): their median lies nearer the geometric than the arithmetic middle of the range."""
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if v.size < 2 or v.min() <= 0 or v.max() / v.min() <= 100.0:
        return False
    lo, hi = v.min(), v.max()
    return np.log(np.median(v)) < 0.5 * (np.log(np.sqrt(lo * hi)) + np.log(0.5 * (lo + hi)))


def _log_axis(v: np.ndarray) -> bool:
    u = np.unique(np.asarray(v, float))
    if len(u) == len(v) and len(u) > 2 and u.min() > 0:  # every value distinct: maybe random
        r = u[1:] / u[:-1]
        if not np.allclose(np.diff(u), np.diff(u)[0], rtol=1e-6) and not np.allclose(r, r[0],
                                                                                     rtol=1e-6):
            return _scattered_log(u)
    return _geometric(u)


def _paper_cases(cases):
    if cases is True:
        return PAPER_CASES
    return tuple(cases or ())


_LABEL_BOX = dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75)


def _mark_cases(ax, x: str, y: str | None, cases, xr, yr) -> None:
    """The paper's cases on a map whose axes include the body mass: points where the other axis
    is the disturbance, else the masses marked on the mass axis. Only those inside the map."""
    if "Mp_kg" not in (x, y) or not cases:
        return
    inside = lambda v, r: r[0] - 1e-9 * abs(r[0]) <= v <= r[1] + 1e-9 * abs(r[1])  # noqa: E731
    if {x, y} == {"Mp_kg", "disturbance_Nm"}:
        span = yr[1] - yr[0] if y == "disturbance_Nm" else xr[1] - xr[0]
        groups: dict = {}
        for c in cases:
            px, py = (c.Mp, c.disturbance) if x == "Mp_kg" else (c.disturbance, c.Mp)
            if inside(px, xr) and inside(py, yr):  # cases closer than 2 % of the range: one label
                k = (px, round(c.disturbance / (0.02 * span)) if span > 0 else 0)
                groups.setdefault(k, (px, py, []))[2].append(str(c.number))
        for i, (px, py, nums) in enumerate(sorted(groups.values())):  # labels staggered
            ax.plot(px, py, "o", ms=6, mfc="white", mec="black", mew=1.2, zorder=5)
            ax.annotate(",".join(nums), (px, py), xytext=(4, 4 + 9 * (i % 2)),
                        textcoords="offset points",
                        fontsize=8, fontweight="bold", zorder=5, bbox=_LABEL_BOX)
        if groups:
            ax.plot([], [], "o", ms=6, mfc="white", mec="black", label="paper's cases (number)")
        return
    along_x = x == "Mp_kg"
    masses: dict = {}
    for c in cases:
        if inside(c.Mp, xr if along_x else yr):
            masses.setdefault(c.Mp, []).append(str(c.number))
    trans = ax.get_xaxis_transform() if along_x else ax.get_yaxis_transform()
    for i, (m, nums) in enumerate(sorted(masses.items())):  # labels staggered
        pt = (m, 0.0) if along_x else (0.0, m)
        ax.plot(*pt, "^" if along_x else ">", ms=8, mfc="white", mec="black", transform=trans,
                clip_on=False, zorder=5)
        ax.annotate(",".join(nums), pt, xycoords=trans,
                    xytext=(3, 6 + 9 * (i % 2)) if along_x else (7 + 12 * (i % 2), 2),
                    textcoords="offset points", fontsize=8, fontweight="bold", zorder=5, bbox=_LABEL_BOX)
    if masses:
        ax.plot([], [], "^" if along_x else ">", ms=7, mfc="white", mec="black",
                label="paper's cases' masses (case number)")


def _stability_contours(ax, stab: dict, x: str, y: str, index, columns) -> None:
    """The boundaries of the linear-stability shares ``stab`` (column -> cells, as the map)."""
    drawn: dict[str, np.ndarray] = {}
    for col, colour, ls, label in _STABILITY:
        if col not in stab:
            continue
        s = stab[col]
        if not (np.nanmin(s) < 0.5 < np.nanmax(s)) or min(s.shape) < 2:
            continue  # stable (or unstable) over the whole map: no boundary to draw
        same = next((k for k, v in drawn.items() if np.array_equal(v, s > 0.5)), None)
        if same is not None:  # the digital boundary is the continuous one: say so, draw once
            ax.lines[-1].set_label(ax.lines[-1].get_label()[:-1] + f" = {col})")
            continue
        drawn[col] = s > 0.5
        ax.contour(columns, index, s, levels=[0.5], colors=colour, linestyles=ls, linewidths=1.8)
        ax.plot([], [], color=colour, ls=ls, lw=1.8, label=label)


def draw_map(df: pd.DataFrame, metric: str, title: str = "", *, x: str | None = None,
             y: str | None = None, cases=True) -> Figure:
    """A picture of ``metric`` over two axis columns ``x`` and ``y`` of a sweep table (default:
    the first two that vary, body mass and disturbance in a mass x pulse sweep; short names as
    in :func:`axis_column`). A matplotlib ``Figure`` (no pyplot, no backend chosen):
    ``fig.savefig(path, dpi=110)`` writes it.

    * Both axes on a grid (every pair of values present): a heatmap of the metric's mean over
      the survivors of each cell (several samples per cell when other axes vary or each is a
      noise realisation), white where all fell, with the fall boundary (50 % of the cell's
      samples fell) outlined; log axes for geometric grids.
    * An axis drawn at random (Monte-Carlo): a scatter of the samples coloured by the metric,
      falls as red crosses, linearly unstable samples ringed; log axes where the positive
      values span more than two decades.
    * One axis varying: the metric along it, survivors as dots, falls as red lines.

    The colour scale is chosen by :func:`colour_scale` (log / clipped / linear; said on the
    colour bar). The linear-stability boundaries (columns ``stable_linear`` and
    ``stable_digital``, the loop linearised at upright without the hardware model) are dashed
    where the table has them and they cross the map. ``cases`` (default: the paper's five, a
    sequence of ``cases.Case``, or False): marked on maps whose axes include the body mass.
    """
    cols = axis_columns(df)
    x, y = pick_axes(cols, [c for c in cols if df[c].nunique() > 1], x, y)
    cases = _paper_cases(cases)
    if y is not None and df[x].nunique() < 2:
        x, y = y, None  # only y varies: a line along it
    if y is not None and df[y].nunique() < 2:
        y = None
    fell = df["fell"].astype(bool)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5.5))
    ax = fig.subplots()
    if y is None:
        _line(fig, ax, df, metric, x, fell, cases)
    elif df.groupby([y, x]).ngroups == df[x].nunique() * df[y].nunique():
        _heatmap(fig, ax, df, metric, x, y, fell, cases)
    else:
        _scatter(fig, ax, df, metric, x, y, fell, cases)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def _heatmap(fig, ax, df, metric, x, y, fell, cases) -> None:
    f = df.assign(_f=fell.astype(float)).pivot_table(index=y, columns=x, values="_f",
                                                      aggfunc="mean")
    t = (df[~fell].pivot_table(index=y, columns=x, values=metric, aggfunc="mean")
         .reindex(index=f.index, columns=f.columns))
    stab = {col: (df.assign(_s=df[col].astype(float))
                  .pivot_table(index=y, columns=x, values="_s", aggfunc="mean")
                  .reindex(index=f.index, columns=f.columns).to_numpy())
            for col, *_ in _STABILITY if col in df}
    _heatmap_grid(fig, ax, f, t, stab, metric, x, y, cases)


def _heatmap_grid(fig, ax, f, t, stab, metric, x, y, cases) -> None:
    """A heatmap from its cells: fall shares ``f`` and survivors' means ``t`` (frames indexed by
    ``y``, columned by ``x``), stability shares ``stab`` (column -> array)."""
    z = np.ma.masked_invalid(t.to_numpy(float))
    scale = colour_scale(z.compressed())
    im = ax.pcolormesh(f.columns, f.index, z, shading="nearest", cmap="viridis", norm=scale.norm)
    fig.colorbar(im, ax=ax, label=f"{metric} (survivors; {scale.note})", extend=scale.extend)
    if np.nanmin(f.to_numpy()) < 0.5 < np.nanmax(f.to_numpy()):
        ax.contour(f.columns, f.index, f.to_numpy(), levels=[0.5], colors="red", linewidths=2)
    ax.plot([], [], color="red", lw=2, label="fall boundary (white: fell)")
    _stability_contours(ax, stab, x, y, f.index, f.columns)
    if _geometric(np.asarray(f.columns, float)):
        ax.set_xscale("log")
    if _geometric(np.asarray(f.index, float)):
        ax.set_yscale("log")
    _mark_cases(ax, x, y, cases, (f.columns.min(), f.columns.max()), (f.index.min(), f.index.max()))
    ax.set(xlabel=LABELS.get(x, x), ylabel=LABELS.get(y, y))
    ax.legend(loc="upper right", fontsize=8)


def _scatter(fig, ax, df, metric, x, y, fell, cases) -> None:
    ok = df[~fell]
    scale = colour_scale(ok[metric].to_numpy(float))
    sc = ax.scatter(ok[x], ok[y], c=ok[metric], s=12, cmap="viridis", norm=scale.norm,
                    edgecolors="none")
    fig.colorbar(sc, ax=ax, label=f"{metric} (survivors; {scale.note})", extend=scale.extend)
    if fell.any():
        ax.scatter(df[x][fell], df[y][fell], marker="x", s=14, color="red", lw=1,
                   label=f"fell ({int(fell.sum())} of {len(df)})")
    if "stable_linear" in df and (~df["stable_linear"].astype(bool)).any():
        u = df[~df["stable_linear"].astype(bool)]
        ax.scatter(u[x], u[y], s=40, facecolors="none", edgecolors="magenta", lw=0.8,
                   label="linearly unstable (stable_linear false)")
    if _scattered_log(df[x]):
        ax.set_xscale("log")
    if _scattered_log(df[y]):
        ax.set_yscale("log")
    _mark_cases(ax, x, y, cases, (df[x].min(), df[x].max()), (df[y].min(), df[y].max()))
    ax.set(xlabel=LABELS.get(x, x), ylabel=LABELS.get(y, y))
    ax.legend(loc="upper right", fontsize=8)


def _line(fig, ax, df, metric, x, fell, cases) -> None:
    d = df.assign(_fell=fell).sort_values(x, kind="stable")
    ok = ~d["_fell"]
    ax.plot(d[x][ok], d[metric][ok], ".", ms=3, label="survived")
    if (~ok).any():
        for v in d[x][~ok]:
            ax.axvline(v, color="red", alpha=0.08, lw=1)
        ax.plot([], [], color="red", label="fell")
    drawn = None
    for col, colour, ls, label in _STABILITY:
        if col not in d:
            continue
        s = d.groupby(x)[col].mean() > 0.5
        edges = np.flatnonzero(s.to_numpy()[1:] != s.to_numpy()[:-1])
        if not len(edges) or (drawn is not None and np.array_equal(drawn, edges)):
            continue
        drawn = edges
        xs = s.index.to_numpy(float)
        for e in edges:
            ax.axvline(0.5 * (xs[e] + xs[e + 1]), color=colour, ls=ls, lw=1.5)
        ax.plot([], [], color=colour, ls=ls, lw=1.5, label=label)
    ylabel = metric
    if colour_scale(d[metric][ok].to_numpy(float)).note == "log scale":
        ax.set_yscale("log")
        ylabel += " (log scale)"
    if _log_axis(d[x].to_numpy(float)):
        ax.set_xscale("log")
    _mark_cases(ax, x, None, cases, (d[x].min(), d[x].max()), None)
    ax.set(xlabel=x, ylabel=ylabel)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)


def map_from_dataset(source, metric: str, title: str = "", *, x: str | None = None,
                     y: str | None = None, cases=True, max_points: int = 200_000) -> Figure:
    """:func:`draw_map` of sweep tables of any size (paths: files or partitioned Parquet dataset
    directories), read in batches in bounded memory: a pass for the axis columns' values, then

    * at most ``max_points`` rows in all: those rows (only the columns drawn), and
      :func:`draw_map` of them, the same picture;
    * a grid (both axes with at most 4,096 values, every pair present): the heatmap from the
      cells' fall shares and survivors' means, streamed
      (:func:`twsbr_jax.study.cells.map_cells`), the same picture as :func:`draw_map` of all
      rows;
    * else (a scattered axis, or one axis: a line): :func:`draw_map` of a deterministic sample
      of ``max_points`` rows (:func:`twsbr_jax.study.subsample.sample_rows`: a bottom-k sample
      by a hash of ``sample``), which the title says.

    ``x``, ``y``, ``cases`` as :func:`draw_map`. ``ValueError`` (one line) for an unknown
    metric or axis, or a source that is missing or not a sweep table."""
    if metric not in METRIC_NAMES or metric == "fell":
        raise ValueError(f"unknown metric {metric!r}; choose from "
                         f"{', '.join(m for m in METRIC_NAMES if m != 'fell')}")
    sources = open_sources(source, [metric])
    names = [c for c in sources[0].columns if all(c in s.columns for s in sources)]
    numeric = numeric_columns(sources[0])
    cols = [c for c in names if c not in _NOT_AXES and c not in METRIC_NAMES and c in numeric]
    prof = axis_profile(sources, cols)
    x, y = pick_axes(cols, [c for c in prof.varying()], x, y)
    nunique = lambda c: math.inf if prof.values[c] is None else len(prof.values[c])  # noqa: E731
    if y is not None and nunique(x) < 2:
        x, y = y, None
    if y is not None and nunique(y) < 2:
        y = None
    drawn = [c for c in (x, y, metric, "fell", *(s for s, *_ in _STABILITY), "sample")
             if c is not None and c in names]
    if (prof.rows <= max_points or y is None or math.inf in (nunique(x), nunique(y))
            or nunique(x) * nunique(y) > 1 << 22):  # no grid of at most 2^22 cells
        df, rows = sample_rows(sources, drawn, max_points)
        fig = draw_map(df, metric, title, x=x, y=y, cases=cases)
        if rows > len(df):
            fig.axes[0].set_title(f"{title}\n(a deterministic sample of {len(df):,} of "
                                  f"{rows:,} rows)", fontsize=10)
        return fig
    cells = map_cells(sources, metric, x, y, profile=prof)
    if len(cells) < nunique(x) * nunique(y):  # not every pair present: a scatter of a sample
        df, rows = sample_rows(sources, drawn, max_points)
        fig = draw_map(df, metric, title, x=x, y=y, cases=cases)
        fig.axes[0].set_title(f"{title}\n(a deterministic sample of {len(df):,} of {rows:,} rows)",
                              fontsize=10)
        return fig
    piv = lambda col: cells.pivot(index=y, columns=x, values=col)  # noqa: E731
    f = piv("fall_share")
    t = piv(f"{metric}_mean").reindex(index=f.index, columns=f.columns)
    stab = {c: piv(c).reindex(index=f.index, columns=f.columns).to_numpy()
            for c, *_ in _STABILITY if c in cells}
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5.5))
    ax = fig.subplots()
    _heatmap_grid(fig, ax, f, t, stab, metric, x, y, _paper_cases(cases))
    ax.set_title(title)
    fig.tight_layout()
    return fig


def fall_probability_map(df: pd.DataFrame, x: str, y: str, title: str = "") -> Figure:
    """Fall probability over two columns ``x`` and ``y`` of a sweep: the share of the samples in
    each grid cell that fell (several per cell when each is a noise realisation or a Monte-Carlo
    draw), on a fixed 0-1 scale, with the 50 % contour. A matplotlib ``Figure``."""
    p = df.pivot_table(index=y, columns=x, values="fell", aggfunc="mean").astype(float)
    n = int(df.groupby([y, x]).size().min())
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5.5))
    ax = fig.subplots()
    im = ax.pcolormesh(p.columns, p.index, p.to_numpy(), shading="nearest", cmap="magma_r",
                       vmin=0.0, vmax=1.0)
    fig.colorbar(im, ax=ax, label=f"fall probability ({n} sample{'s' * (n > 1)} per cell)")
    if 0.0 < np.nanmax(p.to_numpy()) and np.nanmin(p.to_numpy()) < 1.0 and min(p.shape) > 1:
        ax.contour(p.columns, p.index, p.to_numpy(), levels=[0.5], colors="tab:cyan", linewidths=2)
        ax.plot([], [], color="tab:cyan", lw=2, label="50 % fall probability")
        ax.legend(loc="upper right", fontsize=8)
    if _geometric(np.asarray(p.columns, float)):
        ax.set_xscale("log")
    if _geometric(np.asarray(p.index, float)):
        ax.set_yscale("log")
    ax.set(xlabel=LABELS.get(x, x), ylabel=LABELS.get(y, y), title=title)
    fig.tight_layout()
    return fig


class MapResult(NamedTuple):
    """A robustness map: the sweep's rows, their Monte-Carlo summary, the figure, the axes drawn
    and the files written (none without ``out``)."""

    table: pd.DataFrame
    summary: pd.DataFrame
    figure: Figure
    x: str
    y: str | None
    files: tuple


def robustness_map(plan: SweepPlan, metric: str = "rms_tracking_error_m", *, x: str | None = None,
                   y: str | None = None, out: StrPath | None = None, execution: Execution | None = None,
                   progress: bool = False, fresh: bool = False, invocation: dict | None = None) -> MapResult:
    """The map of ``metric`` over the sweep ``plan`` (:func:`twsbr_jax.plan_sweep`) with its fall
    boundary, and its Monte-Carlo summary. ``x``, ``y``: the columns on the map's axes (default:
    the first two swept axes; ``y`` none: a line plot). With ``out`` (a directory) it writes
    ``map_CTRL_GAINS_X[_Y].csv`` (the sweep, resumable, as :func:`twsbr_jax.sweep` writes it), the
    figure ``..._METRIC.png`` and ``..._summary.csv``, holding the directory's lock meanwhile.
    Everything is checked before anything runs."""
    import re

    if metric not in METRIC_NAMES or metric in ("fell",):
        raise ValueError(f"unknown metric {metric!r}; choose from "
                         f"{', '.join(m for m in METRIC_NAMES if m != 'fell')}")
    axes = plan_axes(plan)
    x, y = pick_axes(list(axes), [c for c, a in axes.items() if not a.fixed], x, y)
    ctrl, gains = plan.controller.name, plan.gains.name
    title = f"{ctrl} ({gains}): {metric}"
    if out is None:
        df = sweep(plan, execution=execution, progress=progress)
        return MapResult(df, mc_summary(df), draw_map(df, metric, x=x, y=y, title=title), x, y, ())
    out = validate.writable_dir(out)
    part = lambda t: re.sub(r"[^A-Za-z0-9._-]+", "_", str(t)).strip("_") or "_"
    stem = "_".join(part(p) for p in ("map", ctrl, gains, x, y) if p is not None)
    # the rows: one CSV up to MAX_FILE_SAMPLES, else a partitioned Parquet dataset, summarised
    # and drawn in bounded memory (summaries.summarise, map_from_dataset)
    large = plan_count(parse_plan(plan), plan.samples) > MAX_FILE_SAMPLES
    csv = out / (f"{stem}.parquet" if large else f"{stem}.csv")
    png, summary_csv = out / f"{stem}_{metric}.png", out / f"{stem}_summary.csv"
    with output_lock(out):  # one writer per output directory (the sweep locks its CSV too)
        df = sweep(plan, out=f"{csv}/" if large else csv, execution=execution, progress=progress, fresh=fresh,
                   invocation=invocation)
        summary = summarise(csv) if large else mc_summary(df)
        rec = _provenance.collect("map", {"sweep_file": csv.name, "metric": metric}, invocation=invocation)
        fig = map_from_dataset(csv, metric, x=x, y=y, title=title) if large else draw_map(df, metric, x=x, y=y,
                                                                                            title=title)
        with guard_writes(out):
            fig.savefig(png, dpi=110, metadata=_provenance.png_metadata(csv.name))
            _provenance.write_csv(summary, summary_csv, rec, "%.6g")
    return MapResult(df, summary, fig, x, y, (csv, png, summary_csv))
