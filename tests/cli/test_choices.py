"""The help texts' lists of choices, read from the library's own tables.

Covers: twsbr_jax.cli.choices
"""

from twsbr_jax.cli import choices
from twsbr_jax.control import CONTROLLERS
from twsbr_jax.core.validate import DTYPES
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.reference import PATHS
from twsbr_jax.sim.metrics import METRIC_NAMES


def test_the_choices_list_the_librarys_names():
    assert choices.controllers() == f"{', '.join(list(CONTROLLERS)[:-1])} or {list(CONTROLLERS)[-1]}"
    assert choices.controllers(["lqr"]) == "lqr"
    assert all(d in choices.dtypes() for d in DTYPES)
    assert choices.params() == ", ".join(PlantParams._fields)
    assert "fell" not in choices.metrics().split(", ")
    assert set(choices.metrics().split(", ")) == set(METRIC_NAMES) - {"fell"}
    assert all(name in choices.references() for name in PATHS)


def test_gain_choices_name_each_controllers_sets_and_axes():
    assert choices.gain_sets().startswith("paper (Table 2, every controller); ")
    assert "nominal or scheduled for lqr;" in choices.gain_sets()
    # tune --init: not the LQR's designed sets, but lqr-design's weights (its defaults)
    init_sets = choices.gain_sets(lqr_designs=False)
    assert "scheduled" not in init_sets and "nominal for lqr-design" in init_sets
    axes = choices.gain_axes()
    assert "lqr: k_scale (a factor on K)" in axes and "smc, smc-sign: " in axes
    assert "(default)" in choices.tunable_fields() and "smc-sign" not in choices.tunable_fields()
