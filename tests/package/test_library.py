"""The package as a library: no global state changed at import, a user's own controller swept,
linearised and tuned like the built-in ones, ``broadcast_tree``'s batching rule, and a
repository that explains itself.

Covers: twsbr_jax.control.base, twsbr_jax.control.lqr, twsbr_jax.control.smc,
    twsbr_jax.model.params, twsbr_jax.sim.batching, twsbr_jax.study.axes, twsbr_jax.study.plan,
    twsbr_jax.tuning.loop, twsbr_jax.tuning.plan
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from helpers import ROOT, text_sweep

import twsbr_jax as tj
from twsbr_jax.control.lqr import PAPER_K
from twsbr_jax.sim.batching import broadcast_tree

_FRESH = r"""
import json, os, sys
import matplotlib
matplotlib.use("svg")                      # the user's choice of backend
import jax, jax.numpy as jnp
before = dict(x64=jax.config.jax_enable_x64, flags=os.environ.get("XLA_FLAGS"),
              backend=matplotlib.get_backend(), dtype=str((jnp.ones(3) * 2).dtype))
import importlib, pkgutil
import twsbr_jax as tj                     # beside another JAX program, already running
for m in pkgutil.walk_packages(tj.__path__, "twsbr_jax."):   # every module of the package
    if not m.name.endswith("__main__"):
        importlib.import_module(m.name)
from twsbr_jax.study.maps import draw_map
import pandas as pd
after = dict(x64=jax.config.jax_enable_x64, flags=os.environ.get("XLA_FLAGS"),
             backend=matplotlib.get_backend(), dtype=str((jnp.ones(3) * 2).dtype))
m, _ = tj.simulate(tj.LQR, T=0.05, dtype="float32")
df = pd.DataFrame({"Mp_kg": [1.0, 2.0], "disturbance_Nm": [0.0, 0.0], "fell": [False, True],
                   "rms_tracking_error_m": [0.1, 0.2]})
draw_map(df, "rms_tracking_error_m")
try:
    tj.simulate(tj.LQR, T=0.05)            # float64 asked for without 64-bit mode
    err = None
except ValueError as e:
    err = str(e)
print(json.dumps(dict(before=before, after=after, metric_dtype=str(m.rms_tracking_error_m.dtype),
                      backend_after_figure=matplotlib.get_backend(), err=err)))
"""


def test_import_changes_no_global_state_in_a_fresh_interpreter():
    env = dict(os.environ)
    env["XLA_FLAGS"] = "--xla_cpu_enable_fast_math=false"  # the other program's own setting
    r = subprocess.run([sys.executable, "-c", _FRESH], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["after"] == out["before"]
    assert out["before"]["x64"] is False and out["before"]["dtype"] == "float32"
    assert out["after"]["flags"] == "--xla_cpu_enable_fast_math=false"
    assert out["backend_after_figure"] == "svg"
    assert out["metric_dtype"] == "float32"
    assert out["err"] is not None and "64-bit" in out["err"]


# --- a user's controller, defined here ----------------------------------------------------------


class FeedbackGains(NamedTuple):
    """Per-entry state feedback plus an integral of the distance error."""

    k_s: jax.Array  # [N m / m] on s - s_d
    k_v: jax.Array  # [N m s / m] on v - v_d
    k_th: jax.Array  # [N m / rad] on theta
    k_om: jax.Array  # [N m s / rad] on theta'
    k_phi: jax.Array  # [N m / rad] on phi - phi_d
    k_r: jax.Array  # [N m s / rad] on phi' - w_d
    k_i: jax.Array  # [N m / (m s)] on the integral of s - s_d


def _default_gains():
    (a, b, c, d, _, _), (_, _, _, _, e, f) = PAPER_K
    return FeedbackGains(*(jnp.asarray(x) for x in (a, b, c, d, e, f, 0.0)))


def _init(gains, obs):
    return jnp.zeros_like(obs.s_d)


def _output(gains, z, obs):
    x = obs.state
    c_theta = -(gains.k_s * (x.s - obs.s_d) + gains.k_v * (x.v - obs.v_d) + gains.k_th * x.theta
                + gains.k_om * x.theta_dot + gains.k_i * z)
    c_phi = -(gains.k_phi * (x.phi - obs.phi_d) + gains.k_r * (x.phi_dot - obs.w_d))
    return c_theta, c_phi


def _rates(gains, z, obs):
    return obs.state.s - obs.s_d


FEEDBACK = tj.Controller("feedback", _init, _output, _rates, _default_gains)


def test_user_controller_sweeps_like_the_builtin_it_equals():
    # with k_i = 0 and Table 2's entries it is the paper's LQR, written another way: the same
    # metrics to round-off (sums in another order), and the same linear stability
    kw = dict(mp="2:300:5", disturbance="0:2:2", T=3.0, chunk=8)  # falls from ~200 kg in 3 s
    mine = text_sweep(FEEDBACK, **kw)
    ref = text_sweep("lqr", **kw)
    assert (mine["controller"] == "feedback").all() and (mine["gains"] == "paper").all()
    for col in ("rms_tracking_error_m", "max_abs_theta_deg", "peak_torque_Nm", "spectral_radius"):
        np.testing.assert_allclose(mine[col], ref[col], rtol=1e-9, err_msg=col)
    for col in ("fell", "stable_linear", "stable_digital"):
        assert (mine[col] == ref[col]).all(), col
    assert ref["fell"].any() and not ref["fell"].all()  # the comparison covers both outcomes


def test_user_controller_gain_axes_and_tuning(tmp_path):
    # the previous test's horizon and chunk: its compiled programs (the gains are traced)
    df = text_sweep(FEEDBACK, mp="3", gain_axes={"k_th": "-400:-300:3", "k_i": "-1:0:2"}, T=3.0, chunk=8)
    assert len(df) == 6 and {"k_th", "k_i"} <= set(df.columns)
    assert sorted(set(df["k_th"])) == [-400.0, -350.0, -300.0]
    with pytest.raises(ValueError, match="k_x"):
        text_sweep(FEEDBACK, gain_axes={"k_x": "1"}, T=1.0)
    from twsbr_jax.study.axes import Grid

    plan = tj.plan_tuning(FEEDBACK, tj.Space(plant=tj.PlantParams(Mp=Grid(3.0, 10.0, 2))),
                          gains=tj.Tunable(fields=("k_th", "k_om")), optimizer=tj.Adam(lr=0.05), steps=3,
                          evaluation=tj.Evaluation(samples=2, T=0.5), sim=tj.SimOptions(T=1.0), samples=2)
    r = tj.tune(plan, out=tmp_path)
    loss = r.history["loss"].to_numpy()
    assert np.all(np.isfinite(loss)) and loss.min() < loss[0] and r.best_step > 0
    assert float(r.gains.k_th) < 0 and float(r.gains.k_i) == 0.0  # signs kept, zero stays zero
    doc = json.loads((tmp_path / "tuned_gains.json").read_text())
    assert doc["controller"] == "feedback" and set(doc["gains"]) == set(FeedbackGains._fields)
    ev = pd.read_csv(tmp_path / "tuning_eval.csv")
    assert set(ev["split"]) == {"heldout", "paper_case"}


# --- broadcast_tree -----------------------------------------------------------------------------


def test_broadcast_tree_keeps_batched_leaves_given_a_template():
    n = 4
    one = tj.LQR.default_gains()
    batched = one._replace(K=jnp.broadcast_to(one.K, (n, 2, 6)) * jnp.arange(1.0, 5.0)[:, None, None])
    out = broadcast_tree(batched, n, jnp.float64, template=one)
    assert out.K.shape == (n, 2, 6)
    np.testing.assert_array_equal(np.asarray(out.K), np.asarray(batched.K))
    assert broadcast_tree(one, n, jnp.float64, template=one).K.shape == (n, 2, 6)
    # without a template every leaf is one sample's: a (3,) SMC c with n = 3 is not a batch
    smc = tj.SMC.default_gains()
    assert broadcast_tree(smc, 3, jnp.float64).c.shape == (3, 3)
    with pytest.raises(ValueError, match="fits neither"):
        broadcast_tree(one._replace(K=jnp.zeros((n, 6))), n, jnp.float64, template=one)


# --- the repository explains itself -------------------------------------------------------------


def test_no_file_cites_anything_outside_the_repository():
    texts = [p for p in ROOT.rglob("*") if p.suffix in (".py", ".md", ".toml", ".sh", ".json")
             and not {".venv", ".git", "build"} & set(p.parts)]
    assert (ROOT / "docs" / "model.md").is_file()
    # the names of what a clone does not have, built so that this file does not contain them
    outside = ("SPEC" + ".md", ".." + "/shared", "SPEC" + " section")
    bad = [str(p.relative_to(ROOT)) for p in texts
           if any(s in p.read_text(errors="replace") for s in outside)]
    assert bad == []
