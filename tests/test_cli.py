"""Bad input at the boundary (issue 7): one line ``twsbr: error: ...``, exit status 2, no
traceback, nothing compiled."""

import json
import subprocess
import sys

import pytest

from twsbr_jax.cli import main


@pytest.fixture
def files(tmp_path):
    (tmp_path / "notjson.json").write_text("{not json")
    (tmp_path / "unknown.json").write_text(json.dumps({"controller": "smc", "gains": {"zeta": 1}}))
    (tmp_path / "shape.json").write_text(json.dumps({"controller": "smc", "gains": {"c": [1, 2]}}))
    (tmp_path / "nan.json").write_text('{"controller": "smc", "gains": {"eta": [1, NaN, 2]}}')
    (tmp_path / "inf.json").write_text('{"controller": "smc", "gains": {"k_v": Infinity}}')
    (tmp_path / "other.json").write_text(json.dumps({"controller": "pid", "gains": {}}))
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "file").write_text("x")
    return tmp_path


BAD = [
    ["sweep", "--controller", "lqr", "--mp", "-3", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--mp", "0", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--mp", "nan", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--mp", "1:2:x", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--mp", "uniform:5:1", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--disturbance", "1::2", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--dt", "0", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--dt", "-0.001", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--T", "inf", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--T", "0.0001", "--dt", "0.001", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "mpc", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--plant", "quantum", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--dtype", "float16", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--samples", "0", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--chunk", "0", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--seed", "x", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--devices", "99", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "smc", "--gain", "zeta=1", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "smc", "--gain", "c1", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "smc", "--gains", "{t}/missing.json", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "smc", "--gains", "{t}/notjson.json", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "smc", "--gains", "{t}/unknown.json", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "smc", "--gains", "{t}/shape.json", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "smc", "--gains", "{t}/nan.json", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "smc", "--gains", "{t}/inf.json", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "smc", "--gains", "{t}/other.json", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--out", "{t}/ro/file/o.csv"],
    ["sweep", "--controller", "lqr", "--out", "{t}/o.txt"],
    ["sweep", "--controller", "lqr", "--out", "{t}"],
    ["map", "--controller", "lqr", "--metric", "happiness", "--out", "{t}/m"],
    ["paper", "--T", "-1", "--out", "{t}/p"],
    ["paper", "--dtype", "int8", "--out", "{t}/p"],
    ["paper", "--gains", "{t}/notjson.json", "--out", "{t}/p"],
    ["paper", "--out", "{t}/ro/file"],
    ["sweep", "--controller", "lqr"],  # missing --out
    ["frobnicate"],
]


@pytest.mark.parametrize("argv", BAD, ids=[" ".join(a[:4]) for a in BAD])
def test_bad_input_is_one_line_and_exit_2(argv, files, capsys):
    args = [a.replace("{t}", str(files)) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("twsbr: error: "), err
    assert "Traceback" not in err


def test_real_process_exit_code(tmp_path):
    r = subprocess.run([sys.executable, "-m", "twsbr_jax", "sweep", "--controller", "lqr",
                        "--mp", "-1", "--out", str(tmp_path / "o.csv")], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()]
    assert r.stderr.startswith("twsbr: error: mp")
