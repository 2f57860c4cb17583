"""Figures of the analyses (``twsbr_jax.analysis``), drawn from plain data: a worst-case
search's convergence, a fall-probability estimate's levels and proposal, a sensitivity
analysis's indices."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd


def convergence_figure(curves: Mapping[str, pd.DataFrame], path, title: str = "") -> None:
    """Best robustness found against simulations, one line per method (``{label: history}``,
    each with ``simulations`` and ``best`` columns), written to ``path``."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, h in curves.items():
        if len(h):
            ax.step(h["simulations"], h["best"], where="post", label=label)
    ax.axhline(0.0, color="k", lw=0.8, ls=":")
    ax.set_xlabel("simulations")
    ax.set_ylabel("worst robustness found")
    ax.set_title(title, fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _proposal_panels(axs, columns: list, proposal: Mapping[str, list], values_at) -> None:
    """The proposal against the prior in each standard-normal coordinate, the axis's values on a
    top scale (``values_at(j, z)``), ticked at whole standard-normal coordinates."""
    m_, s_ = np.asarray(proposal["mean"]), np.asarray(proposal["std"])
    z = np.linspace(min(-5.0, float(np.min(m_ - 4 * s_))), max(5.0, float(np.max(m_ + 4 * s_))), 400)
    for j, col in enumerate(columns):
        ax = axs[0, j]
        m, s = proposal["mean"][j], proposal["std"][j]
        ax.plot(z, np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi), label="prior")
        ax.plot(z, np.exp(-0.5 * ((z - m) / s) ** 2) / (s * math.sqrt(2 * math.pi)), label="proposal")
        top = ax.twiny()
        top.set_xlim(ax.get_xlim())
        ticks = np.arange(2 * math.ceil(z[0] / 2), z[-1], 2.0)
        top.set_xticks(ticks, [f"{v:.3g}" for v in values_at(j, ticks)], fontsize=7, rotation=30)
        top.set_xlabel(col, fontsize=8)
        ax.set_xlabel("standard-normal coordinate")
        ax.legend(fontsize=7)


def _level_panels(axs, method: str, lv: pd.DataFrame) -> None:
    """The subset levels' thresholds and probabilities, or the running Monte-Carlo estimate."""
    if method == "subset":
        for run, g in lv.groupby("run"):
            axs[0, 0].plot(g["level"], g["threshold"], "o-", label=f"run {run}")
            axs[0, 1].semilogy(g["level"], g["p"].clip(lower=1e-300), "o-")
        axs[0, 0].set_xlabel("subset level")
        axs[0, 1].set_xlabel("subset level")
        axs[0, 0].set_ylabel("robustness threshold")
        axs[0, 1].set_ylabel("P(robustness <= threshold)")
        axs[0, 0].legend(fontsize=7)
    else:
        axs[0, 0].plot(lv["simulations"], lv["p"], "o-")
        axs[0, 0].fill_between(lv["simulations"], lv["ci_lo"], lv["ci_hi"], alpha=0.3)
        axs[0, 0].set_xlabel("simulations")
        axs[0, 0].set_ylabel("violation share (Wilson 95 %)")
        axs[0, 1].axis("off")
    axs[0, 0].axhline(0.0, color="k", lw=0.8, ls=":")


def fall_probability_figure(method: str, levels: pd.DataFrame, columns: list, proposal: Mapping | None,
                            values_at: Callable[[int, np.ndarray], np.ndarray], summary: str, path,
                            title: str = "") -> None:
    """The levels' thresholds and probabilities (subset, ce), the proposal against the prior in
    each standard-normal coordinate (ce; ``values_at(j, z)``: column ``j``'s values at ``z``), or
    the running estimate with its interval (mc), titled ``title`` and ``summary``."""
    import matplotlib.pyplot as plt

    if method == "ce" and proposal is not None:
        d = len(columns)
        fig, axs = plt.subplots(1, d + 1, figsize=(3.2 * (d + 1), 3.2), squeeze=False)
        _proposal_panels(axs, columns, proposal, values_at)
        lv = levels[levels["stage"] != "estimate"] if "stage" in levels.columns else levels
        ax = axs[0, d]
        ax.plot(lv["level"], lv["threshold"], "o-")
        ax.axhline(0.0, color="k", lw=0.8, ls=":")
        ax.set_xlabel("CE level")
        ax.set_ylabel("robustness threshold")
    else:
        fig, axs = plt.subplots(1, 2, figsize=(9.0, 3.4), squeeze=False)
        _level_panels(axs, method, levels)
    fig.suptitle(f"{title}\n{summary}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def sensitivity_figure(inputs: list, S1: Mapping, ST: Mapping, S1_conf: Mapping, ST_conf: Mapping,
                       dgsm_bound: Mapping | None, title: str):
    """Bars of ``S1`` and ``ST`` per input with their 95 % intervals (and the DGSM bound on
    ``ST`` as a marker where computed): a matplotlib ``Figure``, drawn without pyplot."""
    from matplotlib.figure import Figure

    names = list(inputs)
    x = np.arange(len(names))
    fig = Figure(figsize=(max(4.8, 1.1 * len(names) + 2.0), 3.8))
    ax = fig.subplots()
    w = 0.38
    ax.bar(x - w / 2, [S1[n] for n in names], w, yerr=[S1_conf[n] for n in names],
           capsize=3, color="tab:blue", label="first order S1")
    ax.bar(x + w / 2, [ST[n] for n in names], w, yerr=[ST_conf[n] for n in names],
           capsize=3, color="tab:orange", label="total ST")
    if dgsm_bound is not None:
        b = [min(dgsm_bound.get(n, np.nan), 1.5) for n in names]
        ax.plot(x + w / 2, b, "kv", ms=6, ls="none", label="DGSM bound on ST (capped at 1.5)")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xticks(x, names, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("Sobol' index (95 % interval)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def rounds_figure(rounds: pd.DataFrame, path, title: str = "", metadata: dict | None = None) -> None:
    """A robust tuning's rounds (``rounds.csv``): the tracking cost achieved on the scenario set
    and, beside it, the set's worst robustness and the worst the search found, against the
    round, the set's size annotated; written to ``path``."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    r = rounds["round"]
    ax[0].plot(r, rounds["tracking_cost"], "k.-", label="tracking cost")
    ax[0].plot(r, rounds["loss"], "b.--", label="penalised loss")
    ax[0].set_yscale("log")
    ax[0].set(xlabel="round", title="achieved on the set")
    ax[1].plot(r, rounds["set_robustness"], "g.-", label="set's worst")
    ax[1].plot(r, rounds["search_robustness"], "r.-", label="search's worst")
    for x, y, n in zip(r, rounds["search_robustness"], rounds["set_size"]):
        ax[1].annotate(str(int(n)), (x, y), fontsize=7, textcoords="offset points", xytext=(2, 4))
    ax[1].axhline(0.0, color="k", lw=0.8, ls=":")
    ax[1].set(xlabel="round", title="robustness (set size annotated)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata=metadata)
    plt.close(fig)
