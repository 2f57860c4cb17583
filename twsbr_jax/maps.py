"""Robustness pictures and Monte-Carlo summaries of sweep tables."""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

SUMMARY_METRICS = ("rms_tracking_error_m", "max_abs_theta_deg")


def cvar(x: np.ndarray, alpha: float = 0.95) -> float:
    """Mean of the worst ``1 - alpha`` fraction (upper tail), at least one value."""
    x = np.sort(np.asarray(x, float))
    if x.size == 0:
        return float("nan")
    k = max(1, int(np.ceil((1.0 - alpha) * x.size)))
    return float(x[-k:].mean())


def mc_summary(df: pd.DataFrame, by=("controller", "gains")) -> pd.DataFrame:
    """Fall probability and, over the samples that did not fall, mean / p50 / p95 / CVaR95 of
    the tracking error and peak tilt. A fallen sample is counted in ``fall_probability`` only:
    its metrics cover a truncated run and would bias the statistics."""
    rows = []
    for key, g in df.groupby(list(by), sort=True):
        row = dict(zip(by, key if isinstance(key, tuple) else (key,)))
        row["samples"] = len(g)
        row["fall_probability"] = float(g["fell"].mean())
        ok = g[~g["fell"].astype(bool)]
        row["survivors"] = len(ok)
        for m in SUMMARY_METRICS:
            x = ok[m].to_numpy(float)
            row[f"{m}_mean"] = float(x.mean()) if x.size else float("nan")
            row[f"{m}_p50"] = float(np.percentile(x, 50)) if x.size else float("nan")
            row[f"{m}_p95"] = float(np.percentile(x, 95)) if x.size else float("nan")
            row[f"{m}_cvar95"] = cvar(x)
        rows.append(row)
    return pd.DataFrame(rows)


def draw_map(df: pd.DataFrame, metric: str, title: str = "") -> Figure:
    """Heatmap of ``metric`` over (Mp, disturbance) with the fall boundary outlined; with one
    varying axis, a line plot over it with the falls marked. A matplotlib ``Figure`` (no pyplot,
    no backend chosen): ``fig.savefig(path, dpi=110)`` writes it."""
    mps = np.unique(df["Mp_kg"])
    ds = np.unique(df["disturbance_Nm"])
    fig = Figure(figsize=(8, 5.5))
    ax = fig.subplots()
    if len(mps) > 1 and len(ds) > 1 and len(df) == len(mps) * len(ds):
        t = df.pivot_table(index="disturbance_Nm", columns="Mp_kg", values=metric, aggfunc="first")
        fell = df.pivot_table(index="disturbance_Nm", columns="Mp_kg", values="fell",
                              aggfunc="first").astype(float)
        z = np.ma.masked_where(fell.to_numpy() > 0.5, t.to_numpy())
        steps = np.diff(mps)
        logx = mps.min() > 0 and not np.allclose(steps, steps[0], rtol=1e-6)  # geometric grid
        im = ax.pcolormesh(t.columns, t.index, z, shading="nearest", cmap="viridis")
        fig.colorbar(im, ax=ax, label=metric + " (survivors)")
        ax.contour(fell.columns, fell.index, fell.to_numpy(), levels=[0.5], colors="red",
                   linewidths=2)
        ax.plot([], [], color="red", lw=2, label="fall boundary (white: fell)")
        ax.legend(loc="upper right", fontsize=8)
        if logx:
            ax.set_xscale("log")
        ax.set(xlabel="body mass Mp [kg]", ylabel="disturbance pulse [N m]")
    else:
        xcol = "Mp_kg" if len(mps) >= len(ds) else "disturbance_Nm"
        d = df.sort_values(xcol)
        ok = ~d["fell"].astype(bool)
        ax.plot(d[xcol][ok], d[metric][ok], ".", ms=3, label="survived")
        if (~ok).any():
            for x in d[xcol][~ok]:
                ax.axvline(x, color="red", alpha=0.08, lw=1)
            ax.plot([], [], color="red", label="fell")
        ax.set(xlabel=xcol, ylabel=metric)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    return fig


#: Axis labels of the columns a map can span.
LABELS = {"Mp_kg": "body mass Mp [kg]", "disturbance_Nm": "disturbance pulse [N m]",
          "torque_limit_Nm": "torque limit per wheel [N m]", "delay_steps": "delay [control periods]",
          "slew_limit_Nm_per_s": "slew limit [N m/s]", "motor_tau_s": "motor time constant [s]"}


def _geometric(v: np.ndarray) -> bool:
    steps = np.diff(v)
    return len(v) > 2 and v.min() > 0 and not np.allclose(steps, steps[0], rtol=1e-6)


def fall_probability_map(df: pd.DataFrame, x: str, y: str, title: str = "") -> Figure:
    """Fall probability over two columns ``x`` and ``y`` of a sweep: the share of the samples in
    each grid cell that fell (several per cell when each is a noise realisation or a Monte-Carlo
    draw), on a fixed 0-1 scale, with the 50 % contour. A matplotlib ``Figure``."""
    p = df.pivot_table(index=y, columns=x, values="fell", aggfunc="mean").astype(float)
    n = int(df.groupby([y, x]).size().min())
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
