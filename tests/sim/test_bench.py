"""``twsbr bench`` (issue 5): the JSON's keys and arithmetic, the table, the baseline check, bad
input. Tiny batches and horizons; no assertion on any wall-clock time.

Covers: twsbr_jax.cli.bench
"""

import json
import statistics

import pytest

from twsbr_jax import cli

KEYS = ("controller", "samples", "steps", "dtype", "devices", "compile_s", "run_s",
        "sample_steps_per_s", "machine")
MACHINE_KEYS = ("cpu", "cores", "jax", "backend", "device_kind")


def _run(capsys, *args):
    code = cli.main(["bench", *args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("ctrl,devices,samples", [("lqr", "1", "6"), ("smc", "2", "5")])
def test_json_keys_and_arithmetic(capsys, ctrl, devices, samples):
    code, out, err = _run(capsys, "--controller", ctrl, "--samples", samples, "--T", "0.02",
                          "--repeat", "3", "--devices", devices, "--json")
    assert code == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1  # one JSON object
    res = json.loads(lines[0])
    for k in KEYS:
        assert k in res, k
    for k in MACHINE_KEYS:
        assert k in res["machine"], k
    assert res["controller"] == ctrl and res["samples"] == int(samples)
    assert res["devices"] == int(devices) and res["dtype"] == "float64"
    assert res["steps"] == 20 and res["repeat"] == 3 and len(res["run_s_all"]) == 3
    assert res["run_s"] == statistics.median(res["run_s_all"])
    assert res["sample_steps_per_s"] == pytest.approx(res["samples"] * res["steps"] / res["run_s"],
                                                      rel=1e-12)
    assert res["padded_samples"] % res["devices"] == 0
    assert res["compile_s"] > 0 and res["run_s"] > 0


def test_table_output_float32(capsys):
    code, out, err = _run(capsys, "--samples", "4", "--T", "0.01", "--repeat", "1",
                          "--dtype", "float32", "--devices", "1")
    assert code == 0, err
    assert "sample-steps/s" in out and "float32" in out and "compile" in out


def test_baselines_agree_with_engine(capsys):
    pytest.importorskip("numba")
    # the engine's program of the lqr case above (6 samples, 20 steps, one device): compiled once
    code, out, err = _run(capsys, "--samples", "6", "--T", "0.02", "--repeat", "1",
                          "--devices", "1", "--baselines", "--json")
    assert code == 0, err
    res = json.loads(out)
    assert set(res["baselines"]) == {"python", "numpy", "numba", "numba_fastmath"}
    for name, b in res["baselines"].items():
        assert max(b["max_rel_diff"].values()) <= 1e-9, name
        assert res["engine_over"][name] == pytest.approx(
            res["sample_steps_per_s"] / b["sample_steps_per_s"], rel=1e-12)


@pytest.mark.parametrize("args,needle", [
    (["--samples", "0"], "samples must be at least 1, got '0'"),
    (["--samples", "1.5"], "samples must be an integer, got '1.5'"),
    (["--repeat", "0"], "repeat must be at least 1, got '0'"),
    (["--devices", "99"], "devices must be between 1 and"),
    (["--devices", "0"], "devices must be at least 1, got '0'"),
    (["--controller", "mpc"], "controller must be lqr, smc or pid, got 'mpc'"),
    (["--dtype", "float16"], "dtype must be float32 or float64, got 'float16'"),
    (["--T", "-1"], "T must be positive and finite, got '-1'"),
    (["--controller", "smc", "--baselines"], "--baselines exist for the paper's LQR loop only"),
])
def test_bad_input_is_one_line_exit_2(capsys, args, needle):
    code, out, err = _run(capsys, *args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twsbr: error:"), lines
    assert needle.lower() in lines[0].lower(), lines
