"""A waypoint path is shared by the samples of a batch (``batching.is_shared``), not copied per
sample: the sweep's inputs carry the path's own arrays, the compiled programs take it once, and
every row is the bits of the run on per-sample copies (the rule switched off).

Covers: twsbr_jax.cli.sweep, twsbr_jax.control.lqr, twsbr_jax.io.provenance,
    twsbr_jax.model.reference, twsbr_jax.sim.batching, twsbr_jax.sim.rollout,
    twsbr_jax.sim.sharding, twsbr_jax.sim.slots, twsbr_jax.study.axes, twsbr_jax.study.batch,
    twsbr_jax.study.plan, twsbr_jax.study.planning, twsbr_jax.study.replay, twsbr_jax.study.sweep
"""

import hashlib

import jax
import numpy as np
import pandas as pd
import pytest

import twsbr_jax.sim.batching as batching_mod
from twsbr_jax.control import LQR
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.model.reference import Figure8, waypoints
from twsbr_jax.sim.batching import broadcast_tree, cast_tree
from twsbr_jax.sim.rollout import Scenario, make_config
from twsbr_jax.sim.sharding import local_devices, pool_program, simulate_sharded
from twsbr_jax.sim.slots import Slots
from twsbr_jax.study.axes import Grid
from twsbr_jax.study.batch import chunk_inputs, run_chunk
from twsbr_jax.study.plan import Execution, SimOptions, Space
from twsbr_jax.study.replay import replay
from twsbr_jax.study.sweep import plan_sweep, prepare, sweep

T = 0.3  # a short horizon: the path's sharing, not the run's length, is under test


def _path(m: int):
    """A figure-eight sampled at 1 kHz with a small wiggle (a path the built-ins cannot give)."""
    f8 = Figure8()
    t = np.arange(m) * 1e-3
    return waypoints(t, f8.A * np.sin(f8.Omega * t) + 0.01 * np.sin(37.0 * t),
                     f8.B * np.sin(2.0 * f8.Omega * t))


@pytest.fixture(scope="module")
def plan():
    space = Space(plant=Space().plant._replace(Mp=Grid(2.0, 4.0, 5)),
                  scenario=Scenario(trajectory=_path(2000), disturbance=Grid(0.0, 2.0, 2)))
    return plan_sweep("lqr", space, sim=SimOptions(T=T))


@pytest.fixture(scope="module")
def prep(plan):
    return prepare(plan)


def test_chunk_inputs_carry_the_path_once(prep):
    """The scenario of a padded chunk: the path's arrays with their own shapes (no sample axis),
    every other leaf with the chunk's; a built-in path keeps its batched scalars."""
    path = prep.job.scenario.trajectory
    g, params, scen, _ = chunk_inputs(prep.job, prep.rows(0, 7), size=8)
    assert scen.trajectory.t.shape == path.t.shape == (2000,)
    assert scen.trajectory.cx.shape == scen.trajectory.cy.shape == (1999, 4)
    np.testing.assert_array_equal(np.asarray(scen.trajectory.cx), path.cx)  # the path itself
    assert all(np.shape(x)[0] == 8 for x in jax.tree_util.tree_leaves(
        (g, params, scen._replace(trajectory=None))))
    builtin = prep.job._replace(scenario=prep.job.scenario._replace(trajectory=Figure8()))
    scen8 = chunk_inputs(builtin, prep.rows(0, 7), size=8)[2]
    assert [np.shape(x) for x in scen8.trajectory] == [(8,)] * 3


def test_compiled_slot_program_takes_the_path_once():
    """The slot program's arguments hold one path, and its scratch memory is not a copy per lane:
    with per-sample copies (the rule off) the arguments alone are the samples times the path."""
    m, n = 20_000, 64
    path = _path(m)
    path_bytes = sum(a.nbytes for a in path)  # 1.4 MB
    config = make_config(T, 1e-3)
    prog = pool_program(LQR, config, local_devices(1), Slots(slots=16))
    g = broadcast_tree(LQR.default_gains(), n, np.float64)
    p = broadcast_tree(Space().plant._replace(Mp=3.0), n, np.float64)
    s = broadcast_tree(Scenario(trajectory=path), n, np.float64)
    assert s.trajectory.t.shape == (m,)
    mem = prog.lower(g, p, cast_tree(Space().plant, np.float64), s).compile().memory_analysis()
    # everything but the path is a few hundred bytes per sample (seen: 31 kB for 64); the copies
    # were 64 x 1.4 MB of arguments and 23 MB of scratch (seen), the shared path 18 kB of scratch
    assert mem.argument_size_in_bytes < path_bytes + 10_000 * n
    assert mem.temp_size_in_bytes < path_bytes


def _rows(prep, devices, chunk):
    return pd.concat([run_chunk(prep.job, prep.rows(i, min(i + chunk, prep.n_samples)), chunk=chunk,
                                devices=devices) for i in range(0, prep.n_samples, chunk)],
                     ignore_index=True)


def test_rows_are_the_bits_of_per_sample_copies(prep, monkeypatch):
    """The sweep's rows (slot program on two devices, each its share of the pool; the linear
    program; a padded last chunk) with the path shared are bit for bit those with the path copied
    into every sample (``is_shared`` patched to False: the engine's behaviour before the path
    was shared)."""
    devices = local_devices(2)
    shared = _rows(prep, devices, 8)
    with monkeypatch.context() as mp:
        mp.setattr(batching_mod, "is_shared", lambda node: False)
        scen = chunk_inputs(prep.job, prep.rows(0, 3), size=4)[2]
        assert scen.trajectory.t.shape == (4, 2000)  # the patch restores the copies
        copied = _rows(prep, devices, 8)
    assert not shared["fell"].any()
    pd.testing.assert_frame_equal(shared, copied, check_exact=True)


def test_sharded_program_shares_the_path(prep, monkeypatch):
    """``simulate_sharded`` (``vmap`` under ``shard_map`` over two devices, a batch padded to
    them): the path whole on each device; the metrics those of per-sample copies, bit for bit."""
    n = 5
    rows = prep.rows(0, n)
    g, params, scen, model = chunk_inputs(prep.job, rows, size=n)
    shared, _ = simulate_sharded(LQR, prep.config, g, params, model, scen, local_devices(2))
    with monkeypatch.context() as mp:
        mp.setattr(batching_mod, "is_shared", lambda node: False)
        g, params, scen, model = chunk_inputs(prep.job, rows, size=n)
        copied, _ = simulate_sharded(LQR, prep.config, g, params, model, scen, local_devices(2))
    for f in shared._fields:
        np.testing.assert_array_equal(np.asarray(getattr(shared, f)), np.asarray(getattr(copied, f)),
                                      err_msg=f)


def test_waypoint_provenance_is_a_digest_and_replay_rebuilds_the_path(plan, tmp_path):
    """A waypoint sweep's provenance records the path's knot count and the SHA-256 of its arrays
    (computed here by hand), not its coefficients; ``replay`` rebuilds the path from the plan
    recorded beside it and reproduces a row. (Chunks of 8 on two devices, as above: the compiled
    programs are reused.)"""
    path = plan.space.scenario.trajectory
    out = tmp_path / "wp.csv"
    sweep(plan, out=out, execution=Execution(chunk=8, devices=2))
    ref = _provenance.read(out)["settings"]["reference_path"]
    digest = hashlib.sha256(b"".join(np.asarray(a, np.float64).tobytes() for a in path)).hexdigest()
    assert ref == dict(type="Waypoints", knots=2000, sha256=digest,
                       sha256_of="t, cx, cy: float64, C order, concatenated")
    r = replay(out, 7, out=tmp_path)
    assert r.matches, r.mismatches


def test_long_waypoint_sweep_runs_in_bounded_memory(tmp_path):
    """``twsbr sweep --reference`` a 2x10^5-knot file (14 MB of path) in one chunk of 256 samples:
    the process's peak RSS stays under half of what the per-sample copies alone took (256 x 14 MB
    = 3.7 GB). Seen on a 2-core CPU: 1.1 GB, against 6.4 GB before the path was shared."""
    from helpers import run_twsbr

    m = 200_000
    f = tmp_path / "long.csv"
    t = np.arange(m) * 1e-3
    f8 = Figure8()
    pd.DataFrame(dict(t=t, x=f8.A * np.sin(f8.Omega * t), y=f8.B * np.sin(2.0 * f8.Omega * t))).to_csv(
        f, index=False, float_format="%.17g")
    # the process's own high-water mark (VmHWM, its memory map's since exec), not getrusage's
    # ru_maxrss, which Linux carries over exec from before it: a subprocess forked from a pytest
    # worker that had grown to 3.9 GB reported 3.9 GB whatever it did
    report = ("import atexit; atexit.register(lambda: print('maxrss_kB', next(int(l.split()[1]) "
              "for l in open('/proc/self/status') if l.startswith('VmHWM:')), file=sys.stderr)); ")
    out = tmp_path / "long_sweep.csv"
    r = run_twsbr(["sweep", "--controller", "lqr", "--mp", "2:4:256", "--T", "0.1", "--chunk", "256",
                   "--no-linear", "--reference", str(f), "--out", str(out), "-q"], pre=report)
    assert r.returncode == 0, r.stderr
    assert len(pd.read_csv(out, comment="#")) == 256
    rss = 1024 * int(r.stderr.split("maxrss_kB")[-1].split()[0])  # Linux: VmHWM in kB
    copies = 256 * 8 * (m + 2 * 4 * (m - 1))  # t, cx, cy in float64, once per sample
    assert rss < copies / 2, (rss, copies)
