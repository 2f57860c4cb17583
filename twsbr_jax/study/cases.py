"""The paper's five cases (its section 3; docs/model.md §7) as one batched program per controller."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from twsbr_jax.control import CONTROLLERS, resolve_controller
from twsbr_jax.control.design import option_gains
from twsbr_jax.control.gainsets import builtin_gains
from twsbr_jax.core import validate
from twsbr_jax.model.hardware import noise_keys, program_settings
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import broadcast_tree, cast_tree
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.rollout import Scenario, make_config, simulate_batch
from twsbr_jax.study.plan import SimOptions


class Case(NamedTuple):
    number: int
    Mp: float  # body mass of the true plant [kg]
    disturbance: float  # pulse amplitude [N m], 1 s from 10 s by default


PAPER_CASES = (Case(1, 3.0, 0.0), Case(2, 3.0, 0.5), Case(3, 6.0, 0.0), Case(4, 10.0, 0.0),
               Case(5, 50.0, 0.0))

# (controller, gain-set name): Table 2 for all three, the PID set that stabilises (docs/model-choices.md), and
# LQR designed by Riccati on the plant in use: once at 3 kg ("nominal") and per case ("scheduled")
DEFAULT_RUNS = (("lqr", "paper"), ("smc", "paper"), ("pid", "paper"), ("pid", "search"),
                ("lqr", "nominal"), ("lqr", "scheduled"))


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def run_cases(runs=DEFAULT_RUNS, cases=PAPER_CASES, *, sim=None, record_every=100,
              scenario: Scenario | None = None,
              extra_gains: dict | None = None, progress: bool = False,
              plant_params: PlantParams | None = None, model: PlantParams | None = None,
              seed: int = 0, gains_used: dict | None = None, noise: np.ndarray | None = None):
    """Every case for every ``(controller, gain-set)``: returns ``(DataFrame, trajectories)``.

    A controller is a built-in name or a :class:`~twsbr_jax.control.Controller`; ``sim`` a
    :class:`~twsbr_jax.SimOptions` (T, dt, dtype, plant; default 150 s at 1 ms, float64).

    ``trajectories[(controller, gains_name)]`` is a batched :class:`Trajectory` (case axis
    first) or ``None`` when ``record_every = 0``. ``extra_gains`` maps
    ``(controller, name) -> gains`` for sets not built in (``--gains FILE``).

    ``scenario`` may carry hardware (docs/model.md §12; case ``i``'s sensor noise from
    ``noise_keys(seed, i)``); ``plant_params``: the true plants' parameters other than the
    cases' ``Mp`` (default Table 1); ``model``: the controllers' nominal model (default Table 1,
    also the plant the ``nominal`` LQR is designed on). ``gains_used``: a dict that receives
    ``"controller/gains" ->`` the gains each run used, one set per case (for the provenance).
    ``noise``: the ``(n, 2)`` noise keys, one a case, in place of ``noise_keys(seed, i)`` (several
    noise realisations of the same cases in one batch).
    """
    sim = SimOptions() if sim is None else sim
    dtype, T, dt, plant = validate.dtype(sim.dtype), sim.T, sim.dt, sim.plant
    record_every = validate.integer("record_every", record_every, minimum=0)
    scenario = Scenario() if scenario is None else scenario
    base = PlantParams() if plant_params is None else plant_params
    model = PlantParams() if model is None else model
    extra_gains = extra_gains or {}
    settings = program_settings(scenario.hardware)
    hardware = settings["hardware"]
    config = make_config(T, dt, record_every=record_every, plant=plant, **settings)
    n = len(cases)
    params = cast_tree(_stack([base._replace(Mp=c.Mp) for c in cases]), dtype)
    scen = cast_tree(_stack([scenario._replace(disturbance=c.disturbance) for c in cases]), dtype)
    if hardware:
        scen = scen._replace(hardware=scen.hardware._replace(
            noise_key=jnp.asarray(noise_keys(seed, np.arange(n)) if noise is None else noise)))
    nominal = model
    model = cast_tree(model, dtype)
    rows, trajs = [], {}
    from tqdm.auto import tqdm

    for controller, gname in tqdm(runs, desc="controllers", unit="run", disable=not progress):
        ctrl = resolve_controller(controller)
        ctrl_name = ctrl.name
        if ctrl is CONTROLLERS["lqr"] and gname in ("nominal", "scheduled"):
            g = cast_tree(option_gains(gname, plant, params, nominal=nominal), dtype)
        else:
            g = extra_gains.get((ctrl_name, gname)) or builtin_gains(ctrl, gname)
            g = broadcast_tree(g, n, dtype, template=ctrl.default_gains())  # one set, or one a case
        if gains_used is not None:
            gains_used[f"{ctrl_name}/{gname}"] = jax.device_get(g)
        metrics, traj = simulate_batch(ctrl, config, g, params, model, scen)
        metrics = jax.device_get(metrics)
        trajs[(ctrl_name, gname)] = traj
        for i, c in enumerate(cases):
            row = {"case": c.number, "controller": ctrl_name, "gains": gname, "Mp_kg": c.Mp,
                   "disturbance_Nm": c.disturbance}
            row.update({k: np.asarray(getattr(metrics, k)[i]).item() for k in METRIC_NAMES})
            rows.append(row)
    df = pd.DataFrame(rows)
    df["fell"] = df["fell"].astype(bool)
    if record_every > 0:
        df["dtheta_vs_case1_deg"] = _deviation_from_first_case(df, trajs, cases)
    return df, trajs


def _deviation_from_first_case(df, trajs, cases):
    """max_t |theta(t) - theta_case1(t)| [deg] at the record times, while both runs are alive:
    the part of the tilt that a case's disturbance or mass change adds (the start transient,
    common to all cases, dominates ``max_abs_theta_deg``)."""
    out = np.full(len(df), np.nan)
    for j, row in enumerate(df.itertuples()):
        tr = trajs[(row.controller, row.gains)]
        i = [c.number for c in cases].index(row.case)
        th = np.asarray(tr.state.theta)
        alive = np.asarray(tr.alive)
        both = alive[i] & alive[0]
        if both.any():
            out[j] = float(np.degrees(np.abs(th[i] - th[0])[both].max()))
    return out
