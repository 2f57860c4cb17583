"""Sweeps on an executor (``text_sweep(..., executor=...)``) and on a Dask cluster of real worker
processes (``--scheduler local:2``): the same bytes as in-process, a worker SIGKILLed while it
computes a chunk loses nothing, a killed driver resumes, backends are not mixed, and bad
scheduler input is one line and exit 2. The tests that start a cluster are marked ``cluster``
(``pytest -m "not cluster"`` leaves them out; the default suite and ``.ci/run`` run them).

Covers: twsbr_jax.cli.sweep, twsbr_jax.core.version, twsbr_jax.io.provenance, twsbr_jax.io.store,
    twsbr_jax.model.params, twsbr_jax.runtime.cluster, twsbr_jax.runtime.dask_worker,
    twsbr_jax.study.axes, twsbr_jax.study.chunks, twsbr_jax.study.plan, twsbr_jax.tuning.loop,
    twsbr_jax.tuning.multistart, twsbr_jax.tuning.plan
"""

import concurrent.futures as cf
import logging
import socket
import subprocess
import sys

import pytest
from helpers import SWEEP_ARGS, leftovers, run_twsbr, text_sweep, twsbr_here

from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io import store as _store
from twsbr_jax.io.store import ChunkStore
from twsbr_jax.runtime import cluster as _cluster

KW = dict(controller="lqr", mp="2:20:10", disturbance="0:0.5:2", T=0.3, chunk=4)
# noisy, saturated, lagged SMC Monte-Carlo: with the sample axis under shard_map, 1 of these 16
# rows differed at 1e-15 between one and two devices (issue 21's 511 of 512 rows at README size)
NOISY_ARGS = ["--controller", "smc", "--mp", "uniform:1:60", "--sensor-noise", "theta=uniform:0:0.002",
              "--motor-tau", "uniform:0:0.02", "--torque-limit", "uniform:0.5:3", "--samples", "16",
              "--seed", "7", "--T", "1", "--chunk", "8"]



def test_thread_pool_executor_gives_the_same_rows(tmp_path):
    """The driver loop (bounded in flight, results saved in completion order) on a plain
    ``concurrent.futures`` executor: same bytes as in-process, with and without an output."""
    ref = text_sweep(**KW, out=tmp_path / "a.csv")
    with cf.ThreadPoolExecutor(2) as ex:
        df = text_sweep(**KW, out=tmp_path / "b.csv", executor=ex, max_in_flight=3)
        assert (tmp_path / "b.csv").read_bytes() == (tmp_path / "a.csv").read_bytes()
        mem = text_sweep(**KW, executor=ex)
    assert df.equals(ref)
    assert _store.to_csv_bytes(mem) == _store.to_csv_bytes(ref)


def test_provenance_lists_the_devices_each_task_ran_on(tmp_path, monkeypatch):
    """On an executor each task returns its worker's record (here a thread of this process: no
    Dask address, both host devices), merged into the sidecar's ``workers``; the scheduling is
    recorded; the CSV is the in-process one byte for byte."""
    monkeypatch.delenv("TWSBR_DEVICES", raising=False)  # the worker's default: every host device
    ref = tmp_path / "a.csv"
    text_sweep(**KW, out=ref)
    with cf.ThreadPoolExecutor(2) as ex:
        text_sweep(**KW, out=tmp_path / "b.csv", executor=ex)
    assert (tmp_path / "b.csv").read_bytes() == ref.read_bytes()
    rec = _provenance.read(tmp_path / "b.csv")
    assert "workers" not in _provenance.read(ref)
    assert rec["settings"]["scheduling"]["executor"] == "ThreadPoolExecutor"
    assert rec["settings"]["scheduling"]["devices"] is None  # each worker resolves its own
    (w,) = rec["workers"]
    assert (w["address"], w["name"], w["chunks"]) == (None, None, 5)
    assert (w["platform"], w["device_kind"], w["device_count"], len(w["devices"])) == ("cpu", "cpu", 2, 2)
    assert w["cpu"] == _provenance.cpu_model() and w["x64"] is True


def test_chunk_header_records_backend_and_mixing_is_refused(tmp_path):
    out = tmp_path / "s.csv"
    r = run_twsbr(["sweep", *SWEEP_ARGS, "--out", str(out)], fault="after_save:1")
    assert r.returncode == -9
    part = tmp_path / "s.csv.parts" / "part-000000.csv"
    head, _, body = part.read_bytes().partition(b"\n")
    fields = dict(kv.split("=", 1) for kv in head[2:].decode().split())
    import jax

    import twsbr_jax

    assert fields["backend"] == "cpu" and fields["jax"] == jax.__version__
    assert fields["twsbr"] == twsbr_jax.__version__
    # the same chunk as if a GPU had computed it (its checksum covers the body only, still valid)
    part.write_bytes(head.replace(b"backend=cpu", b"backend=gpu") + b"\n" + body)
    r = twsbr_here(["sweep", *SWEEP_ARGS, "--out", str(out)])  # the resume: in this process
    assert r.returncode == 2, r.stderr
    notes, error = r.stderr.splitlines()  # the resume note, then the one error line
    assert notes.startswith("twsbr: resuming") and error.startswith("twsbr: error:")
    assert "computed on gpu" in error and "does not mix backends" in error
    assert not out.exists()


def test_store_refuses_a_second_backend(tmp_path):
    import pandas as pd

    df = pd.DataFrame({"a": [1.0, 2.0]})
    with ChunkStore(tmp_path / "o.csv", {"x": 1}, 2) as store:
        store.save(0, df, {"backend": "cpu", "jax": "0", "twsbr": "0"})
        with pytest.raises(ValueError, match="does not mix backends"):
            store.save(1, df, {"backend": "gpu", "jax": "0", "twsbr": "0"})
        assert not store.complete(1)


@pytest.mark.parametrize("cmd, args, message", [
    ("sweep", ["--scheduler", "local:0"], "local:N needs a whole number N >= 1"),
    ("map", ["--scheduler", "local:0"], "local:N needs a whole number N >= 1"),
    ("tune", ["--scheduler", "local:0"], "local:N needs a whole number N >= 1"),
    ("sweep", ["--scheduler", "local:two"], "local:N needs a whole number N >= 1"),
    ("sweep", ["--scheduler", "somewhere"], "--scheduler must be local:N, tcp://HOST:PORT"),
    ("sweep", ["--scheduler-file", "/nonexistent/scheduler.json"],
     "scheduler file '/nonexistent/scheduler.json' does not exist"),
    ("sweep", ["--scheduler", "local:2", "--scheduler-file", "f.json"], "not both"),
])
def test_bad_scheduler_input(tmp_path, cmd, args, message):
    out = tmp_path / ("s.csv" if cmd == "sweep" else "m")
    base = ["--controller", "smc", "--T", "0.3"] if cmd == "tune" else SWEEP_ARGS
    r = twsbr_here([cmd, *base, *args, "--out", str(out)])  # refused before any cluster starts
    assert r.returncode == 2 and r.stderr.startswith("twsbr: error:"), r.stderr
    assert r.stderr.count("\n") == 1 and message in r.stderr, r.stderr
    assert not out.exists()


def test_unreachable_scheduler(tmp_path, monkeypatch):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # a refused connection is retried until the timeout: 1 s here instead of the 10 s of the
    # package; in this process (the check is the message, not a process's start)
    monkeypatch.setattr(_cluster, "CONNECT_TIMEOUT_S", 1)
    r = twsbr_here(["sweep", *SWEEP_ARGS, "--scheduler", f"tcp://127.0.0.1:{port}", "--out", str(tmp_path / "s.csv")])
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith(f"twsbr: error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port}")
    assert not (tmp_path / "s.csv").exists()


def test_dask_not_installed(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    r = twsbr_here(["sweep", *SWEEP_ARGS, "--scheduler", "local:2", "--out", str(tmp_path / "s.csv")])
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "needs Dask distributed" in r.stderr and "twsbr_jax[dask]" in r.stderr


def test_importing_the_package_imports_no_dask():
    code = ("import sys, twsbr_jax, twsbr_jax.cli, twsbr_jax.runtime.dask_worker, twsbr_jax.study.chunks; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


@pytest.mark.cluster
def test_one_device_workers_give_the_two_device_bytes_and_record_their_devices(tmp_path):
    """Issue 21's check, small: workers with one host device each (``TWSBR_WORKER_DEVICES=1``)
    write the bytes of the in-process run on two devices, and the sidecar lists each worker's
    address, platform, device kind and count and CPU as the worker saw them. It is also the
    suite's uninterrupted cluster run (no parts, no temporary files left); the worker-kill and
    resume tests below compare the cluster's bytes with the in-process ones at the default
    devices per worker."""
    ref, out = tmp_path / "two.csv", tmp_path / "one.csv"
    r = twsbr_here(["sweep", *NOISY_ARGS, "--devices", "2", "--out", str(ref)])  # this process's two devices
    assert r.returncode == 0, r.stderr
    r = run_twsbr(["sweep", *NOISY_ARGS, "--scheduler", "local:2", "--out", str(out)],
                  {"TWSBR_WORKER_DEVICES": "1"})
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() == ref.read_bytes()
    assert not (tmp_path / "one.csv.parts").exists() and leftovers(tmp_path) == []
    assert _provenance.read(ref)["settings"]["scheduling"]["devices"] == 2
    rec = _provenance.read(out)
    assert rec["settings"]["scheduling"]["executor"] == "ClientExecutor"
    workers = rec["workers"]
    assert sum(w["chunks"] for w in workers) == 2 and 1 <= len(workers) <= 2
    for w in workers:
        assert w["address"].startswith("tcp://127.0.0.1:") and w["name"] in ("0", "1")
        assert (w["platform"], w["device_kind"], w["device_count"]) == ("cpu", "cpu", 1)
        assert len(w["devices"]) == 1 and "host_platform_device_count=1" in w["xla_flags"]
        assert w["cpu"] == _provenance.cpu_model()
    assert [w["address"] for w in workers] == sorted(w["address"] for w in workers)


@pytest.mark.cluster
def test_worker_killed_mid_chunk_loses_nothing(tmp_path, reference_csv):
    out, marker = tmp_path / "k.csv", tmp_path / "killed-once"
    r = run_twsbr(["sweep", *SWEEP_ARGS, "--scheduler", "local:2", "--out", str(out)],
               fault=f"worker_kill:2:{marker}")
    assert r.returncode == 0, r.stderr
    assert marker.exists()  # a worker did die computing chunk 2; its task was run again
    assert out.read_bytes() == reference_csv
    assert not (tmp_path / "k.csv.parts").exists() and leftovers(tmp_path) == []


@pytest.mark.cluster
def test_killed_driver_resumes_on_the_cluster(tmp_path, reference_csv):
    out = tmp_path / "d.csv"
    r = run_twsbr(["sweep", *SWEEP_ARGS, "--scheduler", "local:2", "--out", str(out)], fault="after_save:1")
    assert r.returncode == -9  # the driver, SIGKILLed after saving its second chunk
    assert not out.exists()
    r = run_twsbr(["sweep", *SWEEP_ARGS, "--scheduler", "local:2", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stderr
    assert out.read_bytes() == reference_csv
    assert leftovers(tmp_path) == []


def test_multistart_tune_resumes_finished_seeds(tmp_path, caplog):
    """``tune(seeds=2)`` on an executor: one tuning per task, scored on one held-out set (seed
    ``seed + 2``); a rerun loads the finished tunings (``result.npz``, data) and runs only the one
    whose file is damaged, to the same table and gains file."""
    import json

    import pandas as pd

    import twsbr_jax as tj
    from twsbr_jax.study.axes import Uniform

    plan = tj.plan_tuning("smc", tj.Space(plant=tj.PlantParams(Mp=Uniform(3.0, 10.0))),
                          optimizer=tj.Adam(lr=0.05), steps=1, evaluation=tj.Evaluation(samples=2, T=0.3),
                          sim=tj.SimOptions(T=0.5), samples=2)
    from twsbr_jax.sim import programs
    from twsbr_jax.sim.sharding import local_devices
    from twsbr_jax.tuning import loop

    programs.clear()
    with cf.ThreadPoolExecutor(2) as ex:
        r = tj.tune_multistart(plan, seeds=2, executor=ex, out=tmp_path)
    # the seeds draw other training plants, arguments of one step program: compiled once
    key = loop._step_key(plan, loop.prepare_tuning(plan), local_devices()[:plan.samples])
    assert key is not None and programs.compile_count(key) == 1
    table = pd.read_csv(tmp_path / "seeds.csv")
    assert list(table["seed"]) == [0, 1] and r.meta["eval_seed"] == 2
    best = int(table["seed"][table["heldout_mean_cost"].idxmin()])
    assert r.meta["best_seed"] == best
    top = json.loads((tmp_path / "tuned_gains.json").read_text())
    mine = json.loads((tmp_path / f"seed-{best:03d}" / "tuned_gains.json").read_text())
    assert top["gains"] == mine["gains"] and top["best_seed"] == best
    # the two tunings saw different training plants, the same held-out plants
    ev = [pd.read_csv(tmp_path / f"seed-{k:03d}" / "tuning_eval.csv") for k in (0, 1)]
    assert ev[0]["Mp_kg"].equals(ev[1]["Mp_kg"])
    assert table["initial_loss"][0] != table["initial_loss"][1]
    kept = (tmp_path / "seed-000" / "result.npz").stat().st_mtime_ns
    gains_file = (tmp_path / "tuned_gains.json").read_bytes()
    (tmp_path / "seed-001" / "result.npz").write_bytes(b"damaged")  # read as data: run again
    with caplog.at_level(logging.WARNING, logger="twsbr_jax"):
        again = tj.tune_multistart(plan, seeds=2, out=tmp_path)  # in this process, seed 1 only
    assert "running that tuning again" in caplog.text
    assert (tmp_path / "seed-000" / "result.npz").stat().st_mtime_ns == kept
    assert (tmp_path / "tuned_gains.json").read_bytes() == gains_file
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "seeds.csv").drop(columns="seconds"),
                                  table.drop(columns="seconds"))
    assert again.meta["best_seed"] == best
