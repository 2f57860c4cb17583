"""The figure of a certificate (``twsbr certify --out``): its exact lower and upper bounds at
each look against the simulations, with the threshold ``epsilon``."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # matplotlib is imported where a figure is drawn: `import twsbr_jax` stays 0.5 s lighter
    from matplotlib.figure import Figure


def bounds_figure(simulations, lower, upper, epsilon: float, title: str = "") -> Figure:
    """The running bounds (each one-sided at the certificate's confidence over every look) on a
    logarithmic probability axis; a zero lower bound is drawn at the axis's floor."""
    n = np.asarray(simulations, float)
    lo, up = np.asarray(lower, float), np.asarray(upper, float)
    floor = min(float(np.min(up)), epsilon) / 30.0
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.add_subplot()
    ax.fill_between(n, np.maximum(lo, floor), up, alpha=0.25, label="exact bounds")
    ax.plot(n, up, "o-", label="upper bound")
    ax.plot(n, np.maximum(lo, floor), "s-", label="lower bound (0 at the floor)")
    ax.axhline(epsilon, color="k", lw=1.0, ls="--", label=f"epsilon = {epsilon:g}")
    ax.set_yscale("log")
    ax.set_ylim(floor, 1.0)
    ax.set_xlim(0.0, 1.05 * float(np.max(n)))
    ax.set_xlabel("simulations")
    ax.set_ylabel("P(violation)")
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    return fig
