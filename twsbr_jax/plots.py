"""Figures of the paper's cases, like its Figures 7-25: matplotlib ``Figure`` objects, drawn
without pyplot (no backend is chosen; ``fig.savefig(path)`` writes them)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

COLORS = {"lqr": "tab:blue", "smc": "tab:red", "pid": "tab:green"}
STYLES = {"paper": "-", "search": "--", "tuned": ":", "nominal": "-.", "scheduled": (0, (1, 1))}


def case_figure(case, trajs: dict, a: float, title: str = "") -> Figure:
    """Path in the plane with the reference, forward speed, body angle and C_theta, one line per
    ``(controller, gains)``; a fallen run is drawn up to its fall."""
    fig = Figure(figsize=(11, 8))
    ax = fig.subplots(2, 2)
    ref_drawn = False
    for (ctrl, gname), tr in trajs.items():
        if tr is None:
            continue
        i = case
        alive = np.asarray(tr.alive[i])
        # keep the snapshot at which the fall was detected, drop the frozen tail
        keep = np.concatenate([[True], alive[:-1]])
        t = np.asarray(tr.t[i])[keep]
        st = {k: np.asarray(getattr(tr.state, k)[i])[keep] for k in tr.state._fields}
        if not ref_drawn:
            ax[0, 0].plot(np.asarray(tr.x_d[i]), np.asarray(tr.y_d[i]), "k-", lw=2.5, alpha=0.25,
                          label="reference")
            ref_drawn = True
        label = f"{ctrl} ({gname})" + ("" if alive[-1] else " - fell")
        kw = dict(color=COLORS.get(ctrl, "k"), ls=STYLES.get(gname, "-."), lw=1.2, label=label)
        hx = st["X"] + a * np.cos(st["phi"])
        hy = st["Y"] + a * np.sin(st["phi"])
        ax[0, 0].plot(hx, hy, **kw)
        ax[0, 1].plot(t, st["v"], **kw)
        ax[1, 0].plot(t, np.degrees(st["theta"]), **kw)
        ax[1, 1].plot(t, np.asarray(tr.c_theta[i])[keep], **kw)
    ax[0, 0].set(xlabel="x [m]", ylabel="y [m]", title="tracked point and reference")
    ax[0, 0].set_aspect("equal", adjustable="datalim")
    ax[0, 1].set(xlabel="t [s]", ylabel="v [m/s]", title="forward speed")
    ax[1, 0].set(xlabel="t [s]", ylabel="theta [deg]", title="body angle")
    ax[1, 1].set(xlabel="t [s]", ylabel="C_theta [N m]", title="torque C_theta (symlog; at each record)")
    ax[1, 1].set_yscale("symlog", linthresh=1.0)
    for a_ in ax.flat:
        a_.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    return fig
