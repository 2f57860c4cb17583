"""The figure of a design comparison (``twsbr_jax.analysis.report``), drawn from plain data."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def report_figure(names: Sequence[str], probabilities: Mapping[str, Sequence], masses: Sequence,
                  path, title: str = "") -> None:
    """Left: each design's fall probabilities with their 95 % intervals (``{label: [(p, lo, hi)
    or None per design]}``, on a log scale with 0 drawn at a tenth of the smallest positive value); right: each design's
    worst-case first falling mass (None: nothing falls in the range). Written to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9.0, 3.6))
    x = np.arange(len(names))
    labels = list(probabilities)
    width = 0.8 / max(len(labels), 1)
    values = [float(t) for v in probabilities.values() for e in v if e is not None for t in e if t and t > 0]
    floor = min(values) / 10 if values else None  # a log scale, zero drawn at the floor
    for j, label in enumerate(labels):
        pts = [(i, v) for i, v in enumerate(probabilities[label]) if v is not None]
        if not pts:
            continue
        xi = np.array([i for i, _ in pts]) + (j - (len(labels) - 1) / 2) * width
        p, lo, hi = (np.array([v[k] for _, v in pts], dtype=float) for k in range(3))
        if floor is not None:
            p, lo, hi = (np.maximum(a, floor) for a in (p, lo, hi))
        ax.errorbar(xi, p, yerr=[p - lo, hi - p], fmt="o", capsize=3, label=label)
    if floor is not None:
        ax.set_yscale("log")
        ax.axhline(floor, color="k", lw=0.6, ls=":")
        ax.text(0.01, 0.01, f"0 drawn at {floor:.2g}", transform=ax.transAxes, fontsize=7)
    ax.set_xticks(x, list(names), rotation=20, fontsize=8)
    ax.set_ylabel("P(fall), 95 % interval")
    ax.legend(fontsize=8)
    m = [np.nan if v is None else float(v) for v in masses]
    bx.bar(x, m, color="tab:red")
    bx.set_xticks(x, list(names), rotation=20, fontsize=8)
    bx.set_ylabel("worst-case first falling mass [kg]")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
