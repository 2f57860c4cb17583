"""Tune the SMC's sliding-surface slopes ``c`` and switching gains ``eta`` over Mp in [3, 50] kg.

* training: 64 plants with Mp drawn uniformly from [3, 50] kg (seed 0), the full 150 s figure
  eight at 1 kHz, the per-sample cost of ``twsbr_jax/tuning/cost.py`` averaged over the batch, Adam
  (lr 0.1 in log-gain units, gradient norm clipped at 1) for 60 steps from Table 2's gains
  (``sigma = +1`` kept);
* held-out evaluation (by :func:`twsbr_jax.tune`): 64 fresh uniform draws (seed 1) and the
  paper's five cases, 150 s, Table 2 against tuned;
* acceptance check: Mp = 1, 2, ..., 100 kg (``1:100:100``), 150 s, both gain sets: the tuned
  gains must lower the mean tracking error and must not fall at any mass where Table 2's do not.

Writes to ``results/tune_smc/``: ``tuned_gains.json`` (usable as ``twsbr paper --gains``),
``tuning.csv``, ``tuning.png``, ``tuning_eval.csv``, ``mass_grid.csv``, ``mass_grid.png`` and
``summary.json``. Run: ``python experiments/tune_smc.py`` (a few minutes on two cores).

``python experiments/tune_smc.py --memory`` instead compiles one gradient of the training batch
(64 samples, 150 s) in each mode and writes XLA's buffer sizes to ``memory.json``: forward mode,
reverse mode with the default checkpoint block, and reverse mode without checkpointing (compiled
only; it would need several GiB).

The tuning as a study file: ``twsbr run experiments/tune_smc.toml`` writes ``tuned_gains.json``,
``tuning.csv``, ``tuning.png`` and ``tuning_eval.csv`` (the same bytes, but for ``tuning.csv``'s
``wall_s`` timings); ``python experiments/tune_smc.py --after-study`` then runs the acceptance
check from ``tuned_gains.json`` and writes ``mass_grid.csv`` and ``mass_grid.png``
(``summary.json``, timings and all, only comes from the whole script).
"""

from __future__ import annotations

import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

import twsbr_jax as tj
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import broadcast_tree, cast_tree
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.rollout import Scenario, make_config
from twsbr_jax.sim.sharding import simulate_sharded
from twsbr_jax.study.axes import Uniform

OUT = pathlib.Path(__file__).resolve().parents[1] / "results" / "tune_smc"

# training
MP_AXIS = Uniform(3.0, 50.0)
SAMPLES = 64
SEED = 0
STEPS = 60
LR = 0.1
T_TUNE = 150.0  # [s] the full horizon
GRAD = "forward"  # jacfwd: 6 tangents; see twsbr_jax/tuning/loop.py for the reverse-mode option
# evaluation
T_EVAL = 150.0  # [s]
GRID = np.linspace(1.0, 100.0, 100)  # Mp 1:100:100 [kg]


def mass_grid(gain_sets: dict, T: float = T_EVAL, dt: float = 1e-3) -> pd.DataFrame:
    """Each gain set on Mp = GRID, no disturbance, broadcast gains, sharded over the devices."""
    n = len(GRID)
    dtype = jnp.float64
    params = broadcast_tree(PlantParams(), n, dtype)._replace(Mp=jnp.asarray(GRID, dtype))
    scen = broadcast_tree(Scenario(), n, dtype)
    model = cast_tree(PlantParams(), dtype)
    config = make_config(T, dt)
    rows = []
    for name, g in gain_sets.items():
        m, _ = simulate_sharded(tj.SMC, config, broadcast_tree(g, n, dtype), params, model, scen)
        m = jax.device_get(m)
        for i in range(n):
            rows.append({"gains": name, "Mp_kg": GRID[i],
                         **{k: np.asarray(getattr(m, k)[i]).item() for k in METRIC_NAMES}})
    df = pd.DataFrame(rows)
    df["fell"] = df["fell"].astype(bool)
    return df


def grid_figure(df: pd.DataFrame, path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 4.2))
    ax = fig.subplots(1, 3)
    for name, style in (("paper", "k-"), ("tuned", "r-")):
        d = df[df["gains"] == name]
        label = f"{name} ({int(d['fell'].sum())} fell)"
        ax[0].plot(d["Mp_kg"], d["rms_tracking_error_m"], style, label=label)
        ax[1].plot(d["Mp_kg"], d["max_abs_theta_deg"], style, label=name)
        ax[2].semilogy(d["Mp_kg"], d["chattering_Nm_per_s"], style, label=name)
    ax[0].axvspan(3, 50, color="tab:green", alpha=0.08, label="tuning range")
    ax[0].set(xlabel="Mp [kg]", ylabel="RMS tracking error [m]", title="tracking, T = 150 s")
    ax[1].set(xlabel="Mp [kg]", ylabel="max |theta| [deg]", title="peak body angle")
    ax[2].set(xlabel="Mp [kg]", ylabel="total variation of C_theta [N m/s]",
              title="chattering (1 kg: the 1 kHz loop is unstable)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("SMC, Table 2 against tuned gains, Mp = 1..100 kg")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def memory_report() -> dict:
    """XLA's temporary-buffer size of one compiled gradient of the training batch, per mode."""
    from twsbr_jax import tuning as tu
    from twsbr_jax.sim.sharding import local_devices, pad_batch, shard_batch

    dtype = jnp.float64
    par = tu.make_parametrisation("smc", tj.SMC.default_gains(), ("c", "eta"))
    mp, ud = tu.draw_samples(tu.sample_axis("mp", MP_AXIS), tu.sample_axis("u_d", "0"), SAMPLES,
                             jax.random.PRNGKey(SEED))
    params, scen = tu.sample_batch(mp, ud, dtype)
    devs = local_devices()
    params, scen = (shard_batch(pad_batch(t, SAMPLES, len(devs)), devs) for t in (params, scen))
    model = cast_tree(PlantParams(), dtype)
    n_steps = int(round(T_TUNE / 1e-3))
    block = max(100, int(round(np.sqrt(n_steps))))
    rows = []
    for mode, ce in (("forward", 0), ("reverse", block), ("reverse", 0)):
        config = make_config(T_TUNE, 1e-3, checkpoint_every=ce)
        loss = tu.make_loss(tj.SMC, config, par, SAMPLES, T_TUNE, tu.CostWeights(), ("mean", 1.0),
                            dtype, devs)
        compiled = jax.jit(tu.loss_and_grad(loss, mode)).lower(
            par.initial_z(), params, model, scen).compile()
        ma = compiled.memory_analysis()
        rows.append({"grad": mode, "checkpoint_every": ce, "devices": len(devs),
                     "temp_MiB_per_device": ma.temp_size_in_bytes / 2**20,
                     "temp_MiB_total": len(devs) * ma.temp_size_in_bytes / 2**20})
        print(rows[-1])
    doc = {"samples": SAMPLES, "T": T_TUNE, "dt": 1e-3, "n_steps": n_steps, "programs": rows}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "memory.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


def after_study() -> int:
    """The acceptance check on the gains of ``twsbr run experiments/tune_smc.toml``."""
    from twsbr_jax.control.gainsets import load_gains

    _, tuned = load_gains(str(OUT / "tuned_gains.json"), "smc")
    df = mass_grid({"paper": tj.SMC.default_gains(), "tuned": tuned})
    df.to_csv(OUT / "mass_grid.csv", index=False, float_format="%.10g")
    grid_figure(df, OUT / "mass_grid.png")
    p, t = (df[df["gains"] == k].reset_index(drop=True) for k in ("paper", "tuned"))
    new_falls = GRID[(t["fell"] & ~p["fell"]).to_numpy()].tolist()
    ok = t["rms_tracking_error_m"].mean() < p["rms_tracking_error_m"].mean() and not new_falls
    print(f"Mp 1..100 kg: mean RMS tracking error {p['rms_tracking_error_m'].mean():.4f} m "
          f"(Table 2) -> {t['rms_tracking_error_m'].mean():.4f} m (tuned); new falls at "
          f"{new_falls or 'none'}; {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    plan = tj.plan_tuning("smc", tj.Space(plant=tj.PlantParams(Mp=MP_AXIS)), optimizer=tj.Adam(lr=LR),
                          steps=STEPS, evaluation=tj.Evaluation(T=T_EVAL), sim=tj.SimOptions(T=T_TUNE),
                          gradient=tj.Gradient(GRAD), samples=SAMPLES, seed=SEED)
    r = tj.tune(plan, out=OUT, progress=True)
    t_tune = time.perf_counter() - t0
    df = mass_grid({"paper": r.initial, "tuned": r.gains})
    df.to_csv(OUT / "mass_grid.csv", index=False, float_format="%.10g")
    grid_figure(df, OUT / "mass_grid.png")
    p, t = (df[df["gains"] == k].reset_index(drop=True) for k in ("paper", "tuned"))
    new_falls = GRID[(t["fell"] & ~p["fell"]).to_numpy()].tolist()
    h = r.history
    summary = {
        "loss_initial": float(h["loss"].iloc[0]), "loss_tuned": float(h["loss"].iloc[r.best_step]),
        "best_step": r.best_step, "tuning_loop_s": r.seconds, "tune_and_eval_s": t_tune,
        "total_s": time.perf_counter() - t0,
        "tuned_gains": {k: np.asarray(v).tolist() for k, v in r.gains._asdict().items()},
        "eval": r.summary.to_dict(orient="records"),
        "grid_mean_rms_tracking_error_m": {"paper": float(p["rms_tracking_error_m"].mean()),
                                           "tuned": float(t["rms_tracking_error_m"].mean())},
        "grid_masses_where_tuned_is_better": int((t["rms_tracking_error_m"]
                                                  < p["rms_tracking_error_m"]).sum()),
        "grid_fell": {"paper": int(p["fell"].sum()), "tuned": int(t["fell"].sum())},
        "grid_new_falls_kg": new_falls,
        "grid_max_abs_theta_deg": {"paper": float(p["max_abs_theta_deg"].max()),
                                   "tuned": float(t["max_abs_theta_deg"].max())},
    }
    (OUT / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(r.summary.to_string(index=False))
    g = summary["grid_mean_rms_tracking_error_m"]
    ok = g["tuned"] < g["paper"] and not new_falls
    print(f"Mp 1..100 kg, T = {T_EVAL:g} s: mean RMS tracking error {g['paper']:.4f} m (Table 2) -> "
          f"{g['tuned']:.4f} m (tuned); falls {summary['grid_fell']['paper']} -> "
          f"{summary['grid_fell']['tuned']}; new falls at {new_falls or 'none'}; "
          f"{'PASS' if ok else 'FAIL'}; {summary['total_s']:.0f} s in all")
    return 0 if ok else 1


if __name__ == "__main__":
    tj.configure_cpu()  # a JAX host device per core and the XLA:CPU options, as the CLI does
    jax.config.update("jax_enable_x64", True)
    if "--memory" in sys.argv[1:]:
        memory_report()
        sys.exit(0)
    if "--after-study" in sys.argv[1:]:
        sys.exit(after_study())
    sys.exit(main())
