"""A tuning run's report: its gains flattened to one float per entry, and its files (gains,
history, figure) written from a result, here a small hand-made one (no tuning run).

Covers: twsbr_jax.tuning.report
"""

import json

import numpy as np
import pandas as pd

from twsbr_jax.control.gainsets import named_gains
from twsbr_jax.tuning.loop import TuneResult
from twsbr_jax.tuning.report import flat_gains, tuning_figure, write_outputs


def test_flat_gains_gives_each_vector_entry_its_own_name():
    smc = named_gains("smc")
    flat = flat_gains(smc)
    assert all(isinstance(v, float) for v in flat.values())
    for k, v in smc._asdict().items():
        a = np.ravel(v)
        names = [k] if a.size == 1 else [f"{k}{i + 1}" for i in range(a.size)]
        assert [flat[n] for n in names] == [float(x) for x in a]


def _result():
    g0 = named_gains("pid")
    g1 = g0._replace(**{f: np.asarray(v) * 1.5 for f, v in g0._asdict().items()})
    flat0, flat1 = flat_gains(g0), flat_gains(g1)
    history = pd.DataFrame({"step": [0, 1], "loss": [2.0, 1.0], "mean_rms_tracking_error_m": [0.3, 0.2],
                            "grad_norm": [1.0, 0.5], **{k: [flat0[k], flat1[k]] for k in flat0}})
    return TuneResult("pid", g1, g0, "paper", 1, history, None, pd.DataFrame(),
                      {"mp": "2:4", "samples": 8, "T": 1.0}, 0.1)


def test_tuning_figure_and_outputs_are_written(tmp_path):
    fig = tuning_figure(_result())
    assert len(fig.axes) == 3 and "twsbr tune pid" in fig._suptitle.get_text()
    write_outputs(_result(), tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith(".meta.json")) == \
        ["tuned_gains.json", "tuning.csv", "tuning.png"]
    assert json.loads((tmp_path / "tuned_gains.json").read_text())["controller"] == "pid"
    assert pd.read_csv(tmp_path / "tuning.csv", comment="#")["loss"].tolist() == [2.0, 1.0]
