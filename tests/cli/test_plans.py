"""The command line's text -> object translation on its own: a parsed ``twsbr sweep`` command
line is the library's :class:`SweepPlan` built from the library's objects (the engine's tests
build their plans so; the CLI's tests need only this translation).

Covers: twsbr_jax.cli.plans
"""


import pytest
from helpers import same

import twsbr_jax as tj
from twsbr_jax.cli import build_parser, plans
from twsbr_jax.cli.options import ArgValues
from twsbr_jax.model.params import PlantParams
from twsbr_jax.study.axes import Grid, Uniform


def _values(argv):
    parser = build_parser()
    args = parser.parse_args(argv)
    return ArgValues(args, parser.commands.declared[args.command].options)


def test_a_sweep_command_line_is_the_librarys_plan():
    v = _values(["sweep", "--controller", "lqr", "--mp", "1:4:2", "--disturbance", "uniform:0:2",
                 "--T", "1", "--samples", "4", "--seed", "3", "--out", "s.csv"])
    plan = plans.sweep_plan(v)
    lib = tj.plan_sweep("lqr", tj.Space(plant=PlantParams(Mp=Grid(1.0, 4.0, 2)),
                                        scenario=tj.Scenario(disturbance=Uniform(0.0, 2.0)),
                                        hardware=tj.Hardware()),  # the CLI's: the default, given
                        samples=4, seed=3, sim=tj.SimOptions(T=1.0))
    assert same(plan, lib)
    assert plans.sim_options(v) == tj.SimOptions(T=1.0)


def test_a_bad_value_is_the_librarys_one_line_message():
    with pytest.raises(ValueError, match="T"):
        plans.sweep_plan(_values(["sweep", "--controller", "lqr", "--T", "-1", "--out", "s.csv"]))
