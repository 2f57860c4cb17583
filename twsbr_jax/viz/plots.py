"""Figures of the paper's cases, like its Figures 7-25: matplotlib ``Figure`` objects, drawn
without pyplot (no backend is chosen; ``fig.savefig(path)`` writes them)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # matplotlib is imported where a figure is drawn: `import twsbr_jax.cli` stays 0.5 s lighter
    from matplotlib.figure import Figure

COLORS = {"lqr": "tab:blue", "smc": "tab:red", "pid": "tab:green"}
STYLES = {"paper": "-", "search": "--", "tuned": ":", "nominal": "-.", "scheduled": (0, (1, 1))}


#: Colour of the disturbance window's shading.
WINDOW_COLOUR = "tab:orange"


def case_figure(case, trajs: dict, a: float, title: str = "", *, window=None,
                baseline=None) -> Figure:
    """Path in the plane with the reference, forward speed, body angle and C_theta, one line per
    ``(controller, gains)``; a fallen run is drawn up to its fall.

    ``window``: ``(start, end)`` of the disturbance pulse [s], for a case that has one: shaded
    on the time plots, and a third row zooms on ``[start - 2 s, end + 5 s]``: the pulse
    response of the tilt -- ``theta - theta`` of case index ``baseline`` (the same robot without
    the pulse), or ``theta`` itself when ``baseline`` is None -- and the tracking error."""
    zoom = window is not None
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 11.5 if zoom else 8))
    if zoom:
        ax = fig.subplots(3, 2, gridspec_kw=dict(height_ratios=(1.15, 1, 0.85)))
        lo, hi = window[0] - 2.0, window[1] + 5.0
    else:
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
        if zoom:
            w = (t >= lo) & (t <= hi)
            th = np.degrees(st["theta"])
            if baseline is not None:
                both = keep & np.concatenate([[True], np.asarray(tr.alive[baseline])[:-1]])
                th = np.degrees(np.asarray(tr.state.theta[i]) - np.asarray(tr.state.theta[baseline]))
                tb = np.asarray(tr.t[i])
                wb = both & (tb >= lo) & (tb <= hi)
                ax[2, 0].plot(tb[wb], th[wb], **kw)
            else:
                ax[2, 0].plot(t[w], th[w], **kw)
            err = np.hypot(hx - np.asarray(tr.x_d[i])[keep], hy - np.asarray(tr.y_d[i])[keep])
            ax[2, 1].plot(t[w], err[w], **kw)
    ax[0, 0].set(xlabel="x [m]", ylabel="y [m]", title="tracked point and reference")
    ax[0, 0].set_aspect("equal", adjustable="datalim")
    ax[0, 1].set(xlabel="t [s]", ylabel="v [m/s]", title="forward speed")
    ax[1, 0].set(xlabel="t [s]", ylabel="theta [deg]", title="body angle")
    ax[1, 1].set(xlabel="t [s]", ylabel="C_theta [N m]", title="torque C_theta (symlog; at each record)")
    ax[1, 1].set_yscale("symlog", linthresh=1.0)
    if zoom:
        span = f"pulse {window[0]:g}-{window[1]:g} s"
        for a_ in (ax[0, 1], ax[1, 0], ax[1, 1], ax[2, 0], ax[2, 1]):
            a_.axvspan(window[0], window[1], color=WINDOW_COLOUR, alpha=0.18, lw=0,
                       label=f"disturbance ({span})")
        which = "theta - theta without the pulse" if baseline is not None else "theta"
        ax[2, 0].set(xlabel="t [s]", ylabel="[deg]", xlim=(lo, hi),
                     title=f"pulse response, zoom: {which}")
        ax[2, 1].set(xlabel="t [s]", ylabel="tracking error [m]", xlim=(lo, hi),
                     title="tracking error, zoom")
        ax[2, 0].legend(handles=ax[2, 0].patches[:1], fontsize=8, loc="upper right")
    for a_ in ax.flat:
        a_.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8, loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    return fig
