"""Study files' text on its own: the lines of keys and tables (for error messages), TOML values
as their flags' texts, and a parsed command line printed as a study file.

Covers: twsbr_jax.cli.tomltext
"""

import tomllib

import pytest

from twsbr_jax.cli import build_parser
from twsbr_jax.cli import tomltext as T


def test_line_index_finds_tables_and_keys():
    text = '# a study\n[sweep.lqr]\nmp = "1:4:2"\n"odd key" = 1\n[[tune.pid]]\nT = 2\n'
    lines = T.line_index(text)
    assert lines[("sweep", "lqr")] == 2 and lines[("sweep", "lqr", "mp")] == 3
    assert lines[("sweep", "lqr", "odd key")] == 4 and lines[("tune", "pid", "T")] == 6


def test_values_as_flag_texts():
    assert (T.scalar(3), T.scalar(0.5), T.scalar("1:4:2")) == ("3", "0.5", "1:4:2")
    for bad, what in ((True, "not true/false"), ([1], "got an array"), ({}, "got a table")):
        with pytest.raises(TypeError, match=what):
            T.scalar(bad)
    assert T.flag(False) is False
    with pytest.raises(TypeError, match="expects true or false"):
        T.flag("yes")
    assert T.entries({"Mp": 2}) == [("Mp", 2)] and T.entries(["Mp = 2", "R=0.1"]) == [("Mp", "2"), ("R", "0.1")]
    with pytest.raises(TypeError, match="Mp is given twice"):
        T.entries(["Mp=1", "Mp=2"])
    assert T.items(1) == [1] and T.items([1, 2]) == [1, 2]


def test_print_study_keeps_only_the_flags_given():
    parser = build_parser()
    args = parser.parse_args(["sweep", "--controller", "lqr", "--mp", "1:4:2", "--T", "1", "--out", "s.csv"])
    text = T.print_study(parser.commands, args)
    assert text.startswith("[sweep.lqr]\n")
    assert tomllib.loads(text) == {"sweep": {"lqr": {"controller": "lqr", "mp": "1:4:2", "T": "1", "out": "s.csv"}}}
