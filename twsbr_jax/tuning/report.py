"""What a tuning reports: the held-out evaluation, the output files and the figure."""

from __future__ import annotations

import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.control.gainsets import save_gains
from twsbr_jax.core import validate
from twsbr_jax.io.provenance import png_metadata, write_csv
from twsbr_jax.io.store import guard_writes
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import broadcast_tree, cast_tree
from twsbr_jax.sim.metrics import METRIC_NAMES, Metrics
from twsbr_jax.sim.rollout import Scenario, make_config
from twsbr_jax.sim.sharding import simulate_sharded
from twsbr_jax.study import uncertainty
from twsbr_jax.study.batch import batch_from_rows
from twsbr_jax.study.cases import PAPER_CASES, run_cases
from twsbr_jax.study.plan import SimOptions
from twsbr_jax.tuning.cost import CostWeights, sample_cost
from twsbr_jax.tuning.samples import draw_table, sample_axis


def flat_gains(gains) -> dict:
    """``{"c1": .., "c2": .., "k_v": ..}``: every entry of a gains NamedTuple as a float."""
    out = {}
    for k, v in gains._asdict().items():
        a = np.asarray(v, dtype=float).ravel()
        if a.size == 1:
            out[k] = float(a[0])
        else:
            out.update({f"{k}{i + 1}": float(x) for i, x in enumerate(a)})
    return out


def evaluate_gains(ctrl, gain_sets: dict, mp, disturbance, n: int, seed: int, *,
                   sim: SimOptions = SimOptions(), weights: CostWeights = CostWeights(),
                   scenario: Scenario | None = None, axes=(), nominal: PlantParams | None = None):
    """Each named gain set on a fresh sample set (drawn from ``seed``, with the uncertainty
    ``axes`` of the tuning) and on the paper's five cases (ideal hardware), forward only, with
    the horizon, period, dtype and plant of ``sim``. Returns ``(per-sample DataFrame, summary
    DataFrame)``."""
    T, dt, dtype, plant = sim.T, sim.dt, validate.dtype(sim.dtype), sim.plant
    import pandas as pd

    mp_ax, ud_ax = sample_axis("mp", mp, positive=True), sample_axis("disturbance", disturbance)

    table = draw_table(mp_ax, ud_ax, axes, n, jax.random.PRNGKey(seed), held_out=True)
    uncertainty.check_drawn(axes, table)
    mp_v, ud_v = table["Mp_kg"].to_numpy(), table["disturbance_Nm"].to_numpy()
    params, scen = batch_from_rows(table, Scenario() if scenario is None else scenario, dtype,
                                   axes, seed)
    config = make_config(T, dt, plant=plant, **uncertainty.program_settings(
        axes, None if scenario is None else scenario.hardware))
    model = cast_tree(PlantParams() if nominal is None else nominal, dtype)
    rows = []
    for name, g in gain_sets.items():
        m, _ = simulate_sharded(ctrl, config, broadcast_tree(g, n, dtype), params, model, scen)
        m = jax.device_get(m)
        cost = np.asarray(sample_cost(m, T, weights))
        for i in range(n):
            rows.append({"split": "heldout", "case": "", "gains": name, "Mp_kg": mp_v[i],
                         "disturbance_Nm": ud_v[i], "cost": cost[i],
                         **{spec.column: table[spec.column].iloc[i] for spec, _ in axes},
                         **{k: np.asarray(getattr(m, k)[i]).item() for k in METRIC_NAMES}})
    runs = [(ctrl, name) for name in gain_sets]

    df, _ = run_cases(runs, PAPER_CASES, sim=SimOptions(T=T, dt=dt, dtype=dtype, plant=plant), record_every=0,
                      scenario=scenario, extra_gains={(ctrl.name, k): v for k, v in gain_sets.items()})
    cases = df.drop(columns=["controller"]).assign(split="paper_case")
    columns: list[Any] = [jnp.asarray(cases[k].to_numpy()) for k in METRIC_NAMES]  # no robustness
    cases["cost"] = np.asarray(sample_cost(Metrics(*columns), T, weights))
    ev = pd.concat([pd.DataFrame(rows), cases], ignore_index=True)
    ev["fell"] = ev["fell"].astype(bool)
    ev = ev[["split", "case", "gains", "Mp_kg", "disturbance_Nm",
             *[spec.column for spec, _ in axes], "cost", *METRIC_NAMES]]
    summary = (ev.groupby(["split", "gains"], sort=False)
               .agg(n=("cost", "size"), mean_cost=("cost", "mean"),
                    mean_rms_tracking_error_m=("rms_tracking_error_m", "mean"),
                    max_rms_tracking_error_m=("rms_tracking_error_m", "max"),
                    max_abs_theta_deg=("max_abs_theta_deg", "max"),
                    mean_chattering_Nm_per_s=("chattering_Nm_per_s", "mean"),
                    n_fell=("fell", "sum"))
               .reset_index())
    return ev, summary


def write_outputs(result, out) -> None:
    """``tuned_gains.json``, ``tuning.csv``, ``tuning_eval.csv`` and ``tuning.png`` in ``out``."""
    out = pathlib.Path(out)
    with guard_writes(out):  # a full or read-only disk: one line (WriteError), not a traceback
        save_gains(out / "tuned_gains.json", result.controller, "tuned", result.gains, **result.meta)
        write_csv(result.history, out / "tuning.csv", result.provenance, "%.10g")
        if result.evaluation is not None:
            write_csv(result.evaluation, out / "tuning_eval.csv", result.provenance, "%.10g")
        tuning_figure(result).savefig(out / "tuning.png", dpi=110, metadata=png_metadata("tuning.csv"))


def tuning_figure(result):
    """Loss, gradient norm and gains over the steps of a :class:`TuneResult`: a matplotlib
    ``Figure`` (drawn without pyplot, so no backend is chosen)."""
    from matplotlib.figure import Figure

    h = result.history
    fig = Figure(figsize=(15, 4.2))
    ax = fig.subplots(1, 3)
    ax[0].plot(h["step"], h["loss"], "k.-", label="loss")
    ax[0].plot(h["step"], h["mean_rms_tracking_error_m"], "r.--", label="mean RMS tracking error [m]")
    ax[0].axvline(result.best_step, color="tab:green", lw=0.8, label=f"best step {result.best_step}")
    ax[0].set(xlabel="step", title="training loss")
    ax[1].semilogy(h["step"], h["grad_norm"].clip(lower=1e-300), "b.-")
    ax[1].set(xlabel="step", title="gradient norm (before clipping)")
    init = flat_gains(result.initial)
    for k, v0 in init.items():
        if k in h and v0 != 0 and not np.allclose(h[k], v0):
            ax[2].plot(h["step"], h[k] / v0, label=k)
    ax[2].set_yscale("log")
    ax[2].set(xlabel="step", title=f"gains / initial ({result.initial_name})")
    for a in ax:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=8)
    fig.suptitle(f"twsbr tune {result.controller}: Mp {result.meta['mp']}, "
                 f"{result.meta['samples']} samples, T = {result.meta['T']:g} s")
    fig.tight_layout()
    return fig
