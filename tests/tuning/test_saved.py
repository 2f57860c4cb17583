"""A finished tuning on disk as data (tuning/saved.py): ``result.npz`` reads back equal, and a
crafted pickle, in place of it or as an earlier version's ``result.pickle``, is never unpickled
(tuning/multistart.py refuses the one in one line, reruns the other with a warning).

Covers: twsbr_jax.control.lqr, twsbr_jax.control.pid, twsbr_jax.model.params, twsbr_jax.study.axes,
    twsbr_jax.study.plan, twsbr_jax.tuning.loop, twsbr_jax.tuning.multistart, twsbr_jax.tuning.plan,
    twsbr_jax.tuning.saved
"""

from __future__ import annotations

import logging
import os
import pickle

import numpy as np
import pandas as pd
import pytest

import twsbr_jax as tj
from twsbr_jax.control.lqr import LQRGains
from twsbr_jax.control.pid import PIDGains
from twsbr_jax.study.axes import Uniform
from twsbr_jax.tuning.loop import TuneResult
from twsbr_jax.tuning.multistart import finished
from twsbr_jax.tuning.saved import DamagedResult, load_result, result_bytes, save_result


class _Crafted:
    """Unpickling this creates the file ``path``: the proof that a pickle was loaded."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.mkdir, (self.path,))


def _result(evaluate=True) -> TuneResult:
    gains = LQRGains(K=np.arange(12.0).reshape(2, 6) / 7)
    history = pd.DataFrame({"step": [0, 1], "loss": [0.1, np.nan], "n_fell": [0, 2],
                            "K1": [1 / 3, 2 / 3], "ok": [True, False]})
    ev = pd.DataFrame({"split": ["heldout", "paper_case"], "case": ["", np.int64(2)], "cost": [1e-300, 3.5]})
    summary = pd.DataFrame({"split": ["heldout"], "gains": ["tuned"], "mean_cost": [0.25],
                            "n_fell": np.array([1], np.int64)})
    meta = {"note": "x", "T": 0.3, "fields": ["K"], "best_loss": 0.1, "clip": None,
            "uncertainty": {"axes": {"Mp_kg": "uniform:3:10"}, "model": {"Mp": 8.0}}}
    return TuneResult("lqr", gains, LQRGains(K=np.ones((2, 6))), "paper", 1, history,
                      ev if evaluate else None, summary if evaluate else None, meta, 1.25)


@pytest.mark.parametrize("evaluate", [True, False])
def test_a_result_reads_back_equal(tmp_path, evaluate):
    r = _result(evaluate)
    f = tmp_path / "result.npz"
    assert save_result(f, r, "abc", r.initial)
    digest, back = load_result(f, r.initial)
    assert digest == "abc" and type(back.gains) is LQRGains
    for part in ("gains", "initial"):
        a, b = getattr(r, part).K, getattr(back, part).K
        assert a.dtype == b.dtype and np.array_equal(a, b)
    for t in ("history", "evaluation", "summary"):
        if getattr(r, t) is None:
            assert getattr(back, t) is None
        else:
            pd.testing.assert_frame_equal(getattr(back, t), getattr(r, t), check_exact=True)
    assert back._replace(gains=r.gains, initial=r.initial, history=r.history, evaluation=r.evaluation,
                         summary=r.summary) == r


def test_a_result_without_an_exact_form_is_not_saved(tmp_path):
    r = _result()
    assert result_bytes(r._replace(meta={"x": np.float32(1)}), "d", r.initial) is None
    cat = r.summary.assign(split=r.summary["split"].astype("category"))
    assert result_bytes(r._replace(summary=cat), "d", r.initial) is None
    assert result_bytes(r._replace(history=r.history.iloc[1:]), "d", r.initial) is None  # index
    assert not save_result(tmp_path / "r.npz", r, "d", PIDGains(*([0.0] * 4)))  # another tree
    assert not (tmp_path / "r.npz").exists()


def test_a_crafted_pickle_as_result_file_is_refused_as_data(tmp_path, caplog):
    marker = tmp_path / "ran"
    d = tmp_path / "seed-000"
    d.mkdir()
    (d / "result.npz").write_bytes(pickle.dumps(_Crafted(marker)))
    with pytest.raises(DamagedResult, match="cannot read .* as a tuning result"):
        load_result(d / "result.npz", _result().initial)
    with caplog.at_level(logging.WARNING, logger="twsbr_jax"):
        assert finished(d, "d", _result().initial) is None  # run again ...
    assert "running that tuning again" in caplog.text  # ... with a warning
    (d / "result.npz").write_bytes(b"PK\x03\x04 truncated")
    assert finished(d, "d", _result().initial) is None
    assert not marker.exists()


def test_a_pickled_result_of_an_earlier_version_is_refused_in_one_line(tmp_path):
    """``tune_multistart`` over a directory holding ``seed-NNN/result.pickle`` stops before any
    tuning runs, and the pickle is never loaded."""
    marker = tmp_path / "ran"
    (tmp_path / "out" / "seed-001").mkdir(parents=True)
    (tmp_path / "out" / "seed-001" / "result.pickle").write_bytes(
        pickle.dumps({"digest": "x", "result": _Crafted(marker)}))
    plan = tj.plan_tuning("smc", tj.Space(plant=tj.PlantParams(Mp=Uniform(3.0, 10.0))),
                          optimizer=tj.Adam(lr=0.05), steps=1, sim=tj.SimOptions(T=0.5), samples=2)
    with pytest.raises(ValueError, match="pickled tuning result") as e:
        tj.tune_multistart(plan, seeds=2, out=tmp_path / "out")
    assert "\n" not in str(e.value)
    assert not marker.exists() and not (tmp_path / "out" / "seed-000").exists()
