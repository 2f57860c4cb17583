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
    (tmp_path / "wp_short.csv").write_text("t,x,y\n0,0,0\n1,1,0\n")
    (tmp_path / "wp_back.csv").write_text("t,x,y\n0,0,0\n2,1,0\n1,2,0\n3,3,0\n")
    (tmp_path / "wp_cols.csv").write_text("time,x,y\n0,0,0\n1,1,0\n2,2,0\n")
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
    # the uncertainty model: bad values, unknown names, bad waypoint files
    ["sweep", "--controller", "lqr", "--torque-limit", "-2", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--torque-limit", "0", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--slew-limit", "0", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--motor-tau", "-0.01", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--sensor-noise", "theta=-0.1", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--sensor-noise", "theta=normal:0:1", "--samples", "50",
     "--out", "{t}/o.csv"],  # draws negative standard deviations
    ["sweep", "--controller", "lqr", "--sensor-noise", "yaw=0.1", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--sensor-quantum", "s=-1", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--sensor-bias", "theta", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--delay-steps", "5000", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--delay-steps", "0.5", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--delay-steps", "-1", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--param", "R=0", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--param", "d=-0.1:0.5:3", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--param", "Mw=-1", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--param", "mass=3", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--param", "Mp=3", "--mp", "4", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--model", "g=0", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--model", "Mp=x", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--reference", "{t}/missing.csv", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--reference", "{t}/wp_short.csv", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--reference", "{t}/wp_back.csv", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--reference", "{t}/wp_cols.csv", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--reference", "spiral", "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--reference", "circle", "--reference-param", "A=1",
     "--out", "{t}/o.csv"],
    ["sweep", "--controller", "lqr", "--reference", "circle", "--reference-param", "radius=0",
     "--out", "{t}/o.csv"],
    ["tune", "--controller", "smc", "--torque-limit", "-1", "--out", "{t}/tu"],
    ["tune", "--controller", "smc", "--sensor-noise", "phi=-1", "--out", "{t}/tu"],
    ["paper", "--torque-limit", "1:5:3", "--out", "{t}/p"],  # one value for the five cases
    ["paper", "--param", "Mp=5", "--out", "{t}/p"],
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
