"""The analyses' figures: a worst-case search's convergence, a fall probability's levels, and
Sobol' indices as bars; each written (or returned) without error from small inputs.

Covers: twsbr_jax.viz.analysis
"""

import numpy as np
import pandas as pd

from twsbr_jax.viz.analysis import convergence_figure, fall_probability_figure, sensitivity_figure


def test_convergence_figure_is_written(tmp_path):
    h = pd.DataFrame({"simulations": [10, 20, 30], "best": [0.5, 0.2, -0.1]})
    convergence_figure({"random": h, "empty": h.iloc[:0]}, tmp_path / "c.png", title="t")
    assert (tmp_path / "c.png").stat().st_size > 0


def test_fall_probability_figure_of_subset_levels_is_written(tmp_path):
    levels = pd.DataFrame({"run": [0, 0], "level": [0, 1], "threshold": [0.3, 0.0], "p": [0.1, 0.01]})
    fall_probability_figure("subset", levels, ["Mp_kg"], None, lambda j, z: z, "p = 0.01",
                            tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size > 0


def test_fall_probability_figure_of_a_monte_carlo_estimate_is_written(tmp_path):
    levels = pd.DataFrame({"simulations": [100, 200], "p": [0.02, 0.015], "ci_lo": [0.005, 0.007],
                           "ci_hi": [0.07, 0.03]})
    fall_probability_figure("mc", levels, ["Mp_kg"], None, lambda j, z: z, "p = 0.015",
                            tmp_path / "m.png", title="t")
    assert (tmp_path / "m.png").stat().st_size > 0


def test_sensitivity_figure_has_a_bar_pair_per_input_and_the_dgsm_markers():
    names = ["Mp_kg", "R_m"]
    one = {"Mp_kg": 0.6, "R_m": 0.1}
    conf = {"Mp_kg": 0.05, "R_m": 0.02}
    fig = sensitivity_figure(names, one, one, conf, conf, {"Mp_kg": 3.0, "R_m": 0.2}, "S")
    ax, = fig.axes
    assert [t.get_text() for t in ax.get_xticklabels()] == names
    assert len(ax.patches) == 2 * len(names)
    dgsm, = [line for line in ax.get_lines() if line.get_label().startswith("DGSM")]
    assert np.allclose(dgsm.get_ydata(), [1.5, 0.2])  # capped at 1.5
