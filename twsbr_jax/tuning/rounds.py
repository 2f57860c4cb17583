"""Robust tuning (docs/robust-tuning.md): the tracking cost on the tuning's own plants, subject
to the requirements on an uncertainty box, against a scenario set that grows by search.

Round 0 searches the box at the initial gains (:func:`~twsbr_jax.worst_case`); its ``top``
worst points (each on ``realisations`` noise realisations: sample indices 0.. of the box's
plan) form the set. Each round then runs ``round_steps`` optimiser steps (a fresh optimiser
state each round) on::

    loss(z) = tracking(z) + penalty * tau * softplus((margin - r(z)) / tau)

``tracking`` the batch loss of the plain tuning (``make_loss``: the objective's statistic of
the per-sample cost, ``cost.py``), ``r`` the soft minimum at ``tau`` (``Robust.temperature``)
of the set's smooth robustness (``sim/requirements.py``), keeps the iterate of the lowest loss,
and searches the box at it. The round's line: the loss and the tracking cost achieved on the
set, the set's exact worst robustness, the worst robustness the search found, the set's size,
the simulations and the wall time. The loop stops when the search, at its full budget, finds
no violation and nothing worse than the set's worst by ``tolerance`` (``converged``; never at
round 0, the initial gains, so the tracking cost is always tuned for a round), or after
``rounds`` rounds; otherwise the search's worst points join the set, and where the set is
still violated the penalty is multiplied by ``growth``.

The set lives in one padded batch of ``rounds * top * realisations`` rows (a mask marks the
real ones), so the round's program is compiled once. Gradients are exact (``Gradient``:
forward mode, or reverse with checkpointed blocks). The search at round ``r`` draws from seed
``Search.seed + r``, a stream apart from the tuning's own (``seed``, the training plants).

Resumable round by round: ``out/robust_state.json`` (the plan's fingerprint and each finished
round's line) and ``out/round_NNN.npz`` (its gains in ``z`` and its set); a rerun of the same
plan continues after the last finished round, a different plan is refused.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import pathlib
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from twsbr_jax.analysis.worst import worst_case
from twsbr_jax.control.gainsets import gains_to_dict, save_gains
from twsbr_jax.core import validate
from twsbr_jax.core.types import StrPath
from twsbr_jax.io.files import atomic_write
from twsbr_jax.io.provenance import collect, png_metadata, write_csv
from twsbr_jax.io.store import guard_writes, output_lock
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import cast_tree, sample_axes
from twsbr_jax.sim.programs import cached
from twsbr_jax.sim.rollout import rollout
from twsbr_jax.study.batch import batch_from_rows
from twsbr_jax.tuning.loop import Prepared, loss_and_grad, make_loss, prepare_tuning
from twsbr_jax.tuning.plan import Adam, TunePlan
from twsbr_jax.tuning.report import flat_gains
from twsbr_jax.tuning.robust import Box, box_plan, check_robust
from twsbr_jax.viz.analysis import rounds_figure

STATE = "robust_state.json"
#: The columns of ``rounds.csv`` (then one per tuned gain entry).
ROUND_COLUMNS = ("round", "loss", "tracking_cost", "set_robustness", "search_robustness", "violated",
                 "converged", "set_size", "search_simulations", "tuning_simulations", "simulations",
                 "penalty", "nonfinite_grads", "wall_s")
_MASKED = 1e3  # the smooth robustness of a padding row: far above any real one


class RobustResult(NamedTuple):
    """What :func:`tune_robust` returns."""

    controller: str  # its name
    gains: Any  # the gains of the last round
    initial: Any
    initial_name: str
    rounds: pd.DataFrame  # one row a round (ROUND_COLUMNS, then the gains)
    converged: bool  # the last search found no violation and nothing worse than the set's worst
    worst: dict  # the last search (WorstCase.to_json())
    set_points: pd.DataFrame  # the scenario set: one row a point (its searched columns)
    meta: dict  # the settings, as the gains file records them
    seconds: float  # wall time of every round, resumed ones included [s]


class Scenarios:
    """The scenario set: points of the box (their searched columns) on ``realisations`` noise
    realisations each, as one padded batch of ``capacity`` rows with a mask."""

    def __init__(self, box: Box, realisations: int, capacity: int, dtype):
        self.box, self.R, self.capacity, self.dtype = box, realisations, capacity, dtype
        self.columns = [d.column for d in box.dims]
        self.points = pd.DataFrame({c: np.zeros(0) for c in self.columns})

    def add(self, points: pd.DataFrame) -> None:
        room = (self.capacity - self.size) // self.R
        self.points = pd.concat([self.points, points[self.columns].iloc[:room]], ignore_index=True)

    @property
    def size(self) -> int:
        return len(self.points) * self.R

    def batch(self):
        """``(params, scenario, mask)`` of the set, padded with copies of its first row."""
        n, ev = len(self.points), self.box.evaluator
        values = {c: np.tile(self.points[c].to_numpy(), self.R) for c in self.columns}
        rows = ev.rows(n * self.R, values, np.repeat(np.arange(self.R), n))
        rows = rows.iloc[np.concatenate([np.arange(len(rows)), np.zeros(self.capacity - len(rows), int)])]
        job = ev.job
        params, scen = batch_from_rows(rows.reset_index(drop=True), job.scenario, self.dtype, job.axes, job.seed)
        return params, scen, jnp.arange(self.capacity) < len(values[self.columns[0]])


def worst_points(history: pd.DataFrame, columns: list[str], k: int) -> pd.DataFrame:
    """The ``k`` lowest-robustness distinct points of a search's history."""
    h = history.sort_values("robustness", kind="stable")
    return h.drop_duplicates(subset=columns)[columns].head(k).reset_index(drop=True)


def truncation_steps(window: float, dt: float) -> int:
    """The truncation window ``window`` [s] in periods of ``dt`` (0: none; at least one period)."""
    return 0 if window <= 0 else max(1, int(round(window / dt)))


def make_robust_loss(plan: TunePlan, prep: Prepared, box: Box):
    """``loss(z, penalty, params, nominal, scenario, set_params, set_scenario, mask) -> (loss,
    (tracking cost, the set's exact worst robustness, falls on the training plants))``: the
    penalised loss of the module docstring, the set's padding rows masked out."""
    r, ctrl, par, dtype = plan.robust, plan.controller, prep.par, prep.dtype
    assert r is not None
    track = make_loss(ctrl, prep.config, par, plan.samples, plan.sim.T, plan.objective.weights,
                      plan.objective.pair, dtype)
    cfg = box.evaluator.config._replace(temperature=r.temperature, checkpoint_every=prep.checkpoint_every,
                                        truncate_every=truncation_steps(r.truncation, plan.sim.dt),
                                        fall_slope=r.fall_slope)
    model = cast_tree(PlantParams() if box.evaluator.job.model is None else box.evaluator.job.model, dtype)
    tau = r.temperature

    def loss(z, penalty, params, nominal, scen, s_params, s_scen, mask):
        cost, (_, metrics) = track(z, params, nominal, scen)
        g = cast_tree(par.to_gains(z), dtype)
        run = lambda p, s: rollout(ctrl, cfg, g, p, model, s)[0].robustness
        rob: Any = jax.vmap(run, in_axes=(0, sample_axes(s_scen)))(s_params, s_scen)
        soft = -tau * jax.nn.logsumexp(-jnp.where(mask, rob.soft, _MASKED) / tau)
        worst = jnp.min(jnp.where(mask, rob.value, jnp.inf))
        total = cost + penalty * tau * jax.nn.softplus((r.margin - soft) / tau)
        return total, (cost, worst, jnp.sum(metrics.fell))

    return loss


def _program(plan: TunePlan, prep: Prepared, box: Box):
    """The jitted ``step(z, opt_state, penalty, train, set) -> (z, opt_state, info)`` and the
    optimiser of a round (compiled once per plan in a process: a resumed run reuses it)."""
    r = plan.robust
    assert r is not None
    opt = plan.optimizer.transform(r.round_steps) if isinstance(plan.optimizer, Adam) else plan.optimizer
    return cached(("robust-tune", fingerprint(plan)), lambda: _build_step(plan, prep, box, opt)), opt


def _build_step(plan: TunePlan, prep: Prepared, box: Box, opt):
    import optax

    loss = make_robust_loss(plan, prep, box)

    @jax.jit
    def step(z, opt_state, penalty, train, s):
        (value, (cost, worst, fell)), grads = loss_and_grad(loss, plan.gradient.mode)(z, penalty, *train, *s)
        bad = sum(jnp.sum(~jnp.isfinite(g)) for g in jax.tree_util.tree_leaves(grads))
        grads = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x) & jnp.isfinite(value), x, 0.0),
                                       grads)
        updates, new_state = opt.update(grads, opt_state, z)
        return optax.apply_updates(z, updates), new_state, dict(loss=value, tracking_cost=cost,
                                                                set_robustness=worst, fell=fell,
                                                                nonfinite_grads=bad)

    return step


def fingerprint(plan: TunePlan) -> str:
    """A digest of everything a robust tuning computes (a rerun in the same directory must match)."""
    opt = plan.optimizer
    rec = dict(controller=plan.controller.name, initial=plan.initial_name,
               initial_gains=gains_to_dict(plan.initial), fields=list(plan.fields),
               space=plan.space.to_dict(), model=plan.model._asdict(),
               optimizer=[opt.lr, opt.schedule, opt.clip] if isinstance(opt, Adam) else "optax",
               sim=[plan.sim.T, plan.sim.dt, plan.sim.dtype, plan.sim.plant],
               gradient=[plan.gradient.mode, plan.gradient.checkpoint_every], samples=plan.samples,
               seed=plan.seed, robust=plan.robust.to_dict() if plan.robust is not None else None)
    return hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode()).hexdigest()


class State(NamedTuple):
    """The finished rounds read back: their lines, the last one's gains (``z``), set and penalty,
    the last search's record."""

    rows: list
    z: Any
    points: pd.DataFrame
    penalty: float
    worst: dict


def load_state(out: pathlib.Path | None, plan: TunePlan, par) -> State | None:
    """The state of the finished rounds in ``out``, None where none is there; a directory holding
    another plan's rounds is refused."""
    if out is None or not (out / STATE).exists():
        return None
    rec = json.loads((out / STATE).read_text())
    if rec.get("fingerprint") != fingerprint(plan):
        raise ValueError(f"{out} holds a robust tuning of another plan ({STATE}): give another "
                         "directory or remove it")
    if not rec["rounds"]:
        return None
    last = rec["rounds"][-1]["round"]
    with np.load(out / f"round_{last:03d}.npz") as f:
        z = {k[2:]: jnp.asarray(f[k]) for k in f.files if k.startswith("z_")}
        points = pd.DataFrame({k[4:]: f[k] for k in f.files if k.startswith("set_")})
        penalty = float(f["penalty"])
    return State(rec["rounds"], {k: z[k] for k in par.fields}, points, penalty, rec["worst"])


def save_state(out: pathlib.Path | None, plan: TunePlan, state: State) -> None:
    """The finished rounds into ``out`` (the round's arrays first, then the JSON that names it)."""
    if out is None:
        return
    r = state.rows[-1]["round"]
    arrays: dict[str, Any] = {f"z_{k}": np.asarray(v, np.float64) for k, v in state.z.items()}
    arrays.update({f"set_{c}": state.points[c].to_numpy(np.float64) for c in state.points.columns})
    path = out / f"round_{r:03d}.npz"
    with open(path.with_suffix(".tmp.npz"), "wb") as fh:
        np.savez(fh, **{"penalty": np.float64(state.penalty), **arrays})
    path.with_suffix(".tmp.npz").replace(path)
    rec = dict(fingerprint=fingerprint(plan), rounds=[_finite(r) for r in state.rows], worst=_finite(state.worst))
    atomic_write(out / STATE, (json.dumps(rec, indent=1, allow_nan=False) + "\n").encode())


def _finite(rec: dict) -> dict:
    """``rec`` with every non-finite float as None (JSON has no NaN; read back, a NaN)."""
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in rec.items()}


def _search(plan: TunePlan, par, z, r: int, progress: bool):
    """The box searched at the gains ``z`` with the round's seed, at its full budget."""
    robust = plan.robust
    assert robust is not None
    gains = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), par.to_gains(z))
    search = dataclasses.replace(robust.search, seed=robust.search.seed + r, stop_at_violation=False)
    return worst_case(box_plan(plan, gains), search, progress=progress)


def _round(plan: TunePlan, par, step, opt, z, penalty: float, train, s_batch):
    """``round_steps`` optimiser steps from ``z`` (the last evaluation only scores): the iterate
    of the lowest loss and its line's numbers."""
    robust = plan.robust
    assert robust is not None
    opt_state = opt.init(z)
    best: tuple[float, Any, dict] = (math.inf, z, {})
    bad = 0
    for i in range(robust.round_steps + 1):
        new_z, new_state, info = step(z, opt_state, jnp.asarray(penalty), train, s_batch)
        info = {k: float(v) for k, v in jax.device_get(info).items()}
        bad += int(info["nonfinite_grads"]) if i < robust.round_steps else 0
        if math.isfinite(info["loss"]) and (info["loss"] < best[0] or not best[2]):
            best = (info["loss"], z, info)
        last = info
        z, opt_state = new_z, new_state
    z, info = (best[1], best[2]) if best[2] else (z, last)
    return z, dict(info, nonfinite_grads=bad)


def _line(r: int, info: dict, wc, s: Scenarios, penalty: float, sims: int, wall: float, par, z,
          tolerance: float) -> dict:
    """A round's line of ``rounds.csv``."""
    # round 0 has not tuned: a front's design that meets the box at its initial gains still
    # minimises its tracking cost for a round before it may stop
    converged = bool(r > 0 and wc.robustness >= 0 and wc.robustness >= info["set_robustness"] - tolerance)
    return dict(round=r, loss=info["loss"], tracking_cost=info["tracking_cost"],
                set_robustness=info["set_robustness"], search_robustness=float(wc.robustness),
                violated=bool(wc.violated), converged=converged, set_size=s.size,
                search_simulations=int(wc.simulations), tuning_simulations=sims,
                simulations=int(wc.simulations) + sims, penalty=penalty,
                nonfinite_grads=int(info.get("nonfinite_grads", 0)), wall_s=wall,
                **flat_gains(par.to_gains(z)))


def tune_robust(plan: TunePlan, *, out: StrPath | None = None, progress: bool = False,
                each: Callable[[dict], None] | None = None, invocation: dict | None = None) -> RobustResult:
    """Run the robust tuning ``plan`` (:func:`~twsbr_jax.plan_tuning` with ``objective`` a
    :class:`~twsbr_jax.Robust`; module docstring). ``out``: a directory to receive
    ``tuned_gains.json`` (loadable by ``--gains``), ``rounds.csv`` (with its provenance
    sidecar), ``rounds.png`` and the state of the finished rounds, from which a rerun continues;
    ``each(line)`` after every round; ``progress``: a bar over the rounds and the searches'."""
    from tqdm.auto import tqdm

    if not isinstance(plan, TunePlan) or plan.robust is None:
        raise ValueError("tune_robust takes a robust TunePlan (twsbr_jax.plan_tuning with objective=Robust(...))")
    out_dir = None if out is None else validate.writable_dir(out)
    robust = plan.robust
    with output_lock(out_dir) if out_dir is not None else contextlib.nullcontext():
        prep = prepare_tuning(plan)
        box = check_robust(plan, build=True)
        assert box is not None
        par = prep.par
        s = Scenarios(box, robust.realisations, robust.rounds * robust.top * robust.realisations, prep.dtype)
        state = load_state(out_dir, plan, par)
        step, opt = _program(plan, prep, box)
        params, scen = batch_from_rows(prep.table, prep.scenario, prep.dtype, prep.axes, plan.seed)
        train = (params, cast_tree(prep.nominal, prep.dtype), scen)
        bar = tqdm(total=robust.rounds + 1, desc=f"robust tune {plan.controller.name}", unit="round",
                   disable=not progress)
        if state is None:
            t0 = time.perf_counter()
            z = par.initial_z()
            wc = _search(plan, par, z, 0, progress)
            s.add(worst_points(wc.history, s.columns, robust.top))
            info = _score(step, opt, z, robust.penalty, train, s.batch())
            line = _line(0, info, wc, s, robust.penalty, s.size + plan.samples, time.perf_counter() - t0, par, z,
                         robust.tolerance)
            state = State([line], z, s.points, robust.penalty, wc.to_json())
            save_state(out_dir, plan, state)
            if each is not None:
                each(line)
        else:
            s.add(state.points)
        bar.update(len(state.rows))
        state = _rounds(plan, par, step, opt, train, s, state, out_dir, bar, each, progress)
        bar.close()
        return _finish(plan, prep, par, state, s, out_dir, invocation)


def _score(step, opt, z, penalty: float, train, s_batch) -> dict:
    """The loss and its parts at ``z`` (one evaluation, no step kept)."""
    _, _, info = step(z, opt.init(z), jnp.asarray(penalty), train, s_batch)
    return {k: float(v) for k, v in jax.device_get(info).items()}


def _rounds(plan: TunePlan, par, step, opt, train, s: Scenarios, state: State, out_dir, bar, each,
            progress: bool) -> State:
    """The rounds after the finished ones in ``state``, each saved as it ends."""
    robust = plan.robust
    assert robust is not None
    z, penalty = state.z, state.penalty
    while not state.rows[-1]["converged"] and state.rows[-1]["round"] < robust.rounds:
        r = state.rows[-1]["round"] + 1
        t0 = time.perf_counter()
        z, info = _round(plan, par, step, opt, z, penalty, train, s.batch())
        sims = (robust.round_steps + 1) * (plan.samples + s.size)
        wc = _search(plan, par, z, r, progress)
        line = _line(r, info, wc, s, penalty, sims, time.perf_counter() - t0, par, z, robust.tolerance)
        if not line["converged"]:
            s.add(worst_points(wc.history, s.columns, robust.top))
            if info["set_robustness"] < 0:
                penalty *= robust.growth
        state = State(state.rows + [line], z, s.points, penalty, wc.to_json())
        save_state(out_dir, plan, state)
        bar.update(1)
        if each is not None:
            each(line)
    return state


def _finish(plan: TunePlan, prep: Prepared, par, state: State, s: Scenarios, out_dir, invocation) -> RobustResult:
    """The result and, with ``out_dir``, its files."""
    robust = plan.robust
    assert robust is not None
    rows = pd.DataFrame(state.rows)
    gains = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), par.to_gains(state.z))
    if hasattr(plan.initial, "n_filter"):  # the PID's filter is not tuned
        gains = gains._replace(n_filter=jnp.asarray(plan.initial.n_filter, jnp.float64))
    last = state.rows[-1]
    meta = dict(note=f"found by a robust tuning (docs/robust-tuning.md) from the {plan.initial_name!r} set: "
                     f"{' and '.join(robust.requirements)} on the box, the tracking cost on the tuning's plants",
                mp=prep.mp_ax.text(), disturbance=prep.ud_ax.text(), samples=plan.samples, seed=plan.seed,
                T=plan.sim.T, dt=plan.sim.dt, fields=list(plan.fields), grad=plan.gradient.mode,
                model={k: float(v) for k, v in plan.model._asdict().items()},
                robust=robust.to_dict(), rounds=int(last["round"]), converged=bool(last["converged"]),
                search_robustness=float(last["search_robustness"]), fingerprint=fingerprint(plan))
    result = RobustResult(plan.controller.name, gains, plan.initial, plan.initial_name, rows,
                          bool(last["converged"]), state.worst, s.points.copy(), meta,
                          float(rows["wall_s"].sum()))
    if out_dir is not None:
        rec = collect("tune", dict(meta, controller=plan.controller.name, initial=plan.initial_name,
                                   tuned_gains=gains), invocation=invocation)
        with guard_writes(out_dir):
            save_gains(out_dir / "tuned_gains.json", plan.controller, "tuned", gains, **meta)
            write_csv(rows, out_dir / "rounds.csv", rec, "%.10g")
            s.points.to_csv(out_dir / "scenario_set.csv", index=False, float_format="%.10g")
            rounds_figure(rows, out_dir / "rounds.png", f"robust tuning of {plan.controller.name}: "
                          f"{' and '.join(robust.requirements)}", metadata=png_metadata("rounds.csv"))
    return result
