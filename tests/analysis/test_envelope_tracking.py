"""Tracking at the envelope's point (twsbr_jax.analysis.tracking): realisation r is the paper's
cases at seed + r (what ``twsbr paper --seed`` runs), the per-case means and maxima over the
realisations, a falling case marked and left out of the mean, gains given three ways, bad input.

Covers: twsbr_jax.analysis.tracking
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import twsbr_jax as tj
from twsbr_jax.analysis.tracking import envelope_runs
from twsbr_jax.control.gainsets import named_gains
from twsbr_jax.sim.rollout import Scenario
from twsbr_jax.study.cases import PAPER_CASES, run_cases

SIM = tj.SimOptions(T=0.5)


def _rows(controller, gains, seed, sim=SIM):
    df, _ = run_cases([(controller, gains)], PAPER_CASES, sim=sim, record_every=0,
                      scenario=Scenario(hardware=tj.HARDWARE_ENVELOPE), seed=seed)
    return df[df.case <= 4]


def test_realisations_are_the_paper_cases_at_successive_seeds():
    r = tj.envelope_tracking("lqr", "paper", realisations=3, seed=5, sim=SIM)
    runs = [_rows("lqr", "paper", s) for s in (5, 6, 7)]
    rms = np.array([x.rms_tracking_error_m.to_numpy() for x in runs])
    assert r.cases == (1, 2, 3, 4) and r.simulations == 12 and r.realisations == 3 and r.seed == 5
    np.testing.assert_allclose(r.mean_rms_m, rms.mean(axis=0), rtol=1e-12)
    assert r.max_rms_m == tuple(rms.max(axis=0))
    assert len(set(rms[:, 0])) == 3  # the noise differs between realisations
    assert r.fell == (False,) * 4 and r.fallen == () and r.mean_m == pytest.approx(rms.mean())
    one = tj.envelope_tracking("lqr", "paper", realisations=1, seed=5, sim=SIM)
    assert one.mean_rms_m == tuple(rms[0])  # realisation 0 is the seed's own draw


def test_a_falling_case_is_marked_not_averaged():
    # the LQR designed at 3 kg falls at 10 kg under the envelope (case 4, near 1.7 s)
    sim = tj.SimOptions(T=2.5)
    r = tj.envelope_tracking("lqr", "nominal", realisations=2, sim=sim)
    assert r.fell == (False, False, False, True) and r.fallen == (4,)
    assert r.mean_m == pytest.approx(np.mean(r.mean_rms_m[:3]))
    assert r.to_json()["fallen"] == [4]


def test_gains_by_name_file_or_value(tmp_path):
    by_name = tj.envelope_tracking("pid", "search", realisations=1, sim=SIM)
    g = named_gains("pid", "search")
    by_value = tj.envelope_tracking("pid", g, realisations=1, sim=SIM)
    f = tmp_path / "g.json"
    values = {k: np.asarray(v).tolist() for k, v in g._asdict().items()}
    f.write_text(json.dumps({"controller": "pid", "gains": values}))
    by_file = tj.envelope_tracking("pid", str(f), realisations=1, sim=SIM)
    assert by_name.mean_rms_m == by_value.mean_rms_m == by_file.mean_rms_m


@pytest.mark.parametrize("kw, message", [({"realisations": 0}, "realisations"), ({"seed": -1}, "seed")])
def test_bad_input(kw, message):
    with pytest.raises(ValueError, match=message):
        tj.envelope_tracking("lqr", "paper", sim=SIM, **kw)


def test_envelope_runs_are_the_rows_the_tracking_summarises():
    df = envelope_runs("lqr", "paper", realisations=2, seed=5, sim=SIM)
    r = tj.envelope_tracking("lqr", "paper", realisations=2, seed=5, sim=SIM)
    assert len(df) == 8 and {"peak_torque_Nm", "chattering_Nm_per_s", "saturated_fraction"} <= set(df.columns)
    rms = df["rms_tracking_error_m"].to_numpy().reshape(2, 4)
    assert np.array_equal(rms.mean(axis=0), np.asarray(r.mean_rms_m))
