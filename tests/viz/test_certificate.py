"""The certificate's figure: its bounds on a log axis above a floor, with the threshold line.

Covers: twsbr_jax.viz.certificate
"""

from twsbr_jax.viz.certificate import bounds_figure


def test_bounds_figure_draws_a_zero_lower_bound_at_the_floor():
    fig = bounds_figure([100, 200, 400], [0.0, 1e-4, 2e-4], [3e-2, 1e-2, 5e-3], 1e-2, title="t")
    ax, = fig.axes
    floor = min(5e-3, 1e-2) / 30.0
    assert ax.get_yscale() == "log" and ax.get_ylim() == (floor, 1.0)
    lower = [line for line in ax.get_lines() if line.get_label().startswith("lower")][0]
    assert lower.get_ydata()[0] == floor  # a zero lower bound drawn at the floor
    assert any(line.get_label() == "epsilon = 0.01" for line in ax.get_lines())
    assert ax.get_title() == "t"
