"""The tuning loop: Adam on the batch loss, with exact gradients through the closed loop.

**Optimiser**: ``optax.chain(clip_by_global_norm(clip), adam(lr))``, the learning rate held
(``schedule="constant"``, default) or decayed by a cosine to ``lr / 100`` over the steps
(``"cosine"``). The gains returned are the iterate with the lowest training loss (the initial
one included). A non-finite gradient entry is replaced by zero and counted (``nonfinite_grads``
in ``tuning.csv``).
"""

from __future__ import annotations

import contextlib
import json
import math
import pathlib
import time
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    import optax
    import pandas as pd

from twsbr_jax.control import Controller, builtin_name, resolve_controller
from twsbr_jax.control.gainsets import load_gains, named_gains
from twsbr_jax.core import validate
from twsbr_jax.core.types import StrPath
from twsbr_jax.core.validate import dtype_name
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.store import output_lock
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.batching import cast_tree, sample_axes
from twsbr_jax.sim.programs import cached
from twsbr_jax.sim.rollout import make_config, program_record, rollout
from twsbr_jax.sim.sharding import (
    SAMPLE,
    SHARED,
    local_devices,
    over_samples,
    pad_batch,
    replicate,
    sample_specs,
    shard_batch,
)
from twsbr_jax.study import uncertainty
from twsbr_jax.study.batch import batch_from_rows
from twsbr_jax.study.plan import SimOptions, Space
from twsbr_jax.study.sweep import lower_space
from twsbr_jax.tuning.cost import CostWeights, aggregate, sample_cost
from twsbr_jax.tuning.parametrisation import Parametrisation, default_fields, make_parametrisation
from twsbr_jax.tuning.plan import (
    DEFAULT_INITIAL,
    DEFAULT_SPACE,
    Adam,
    Evaluation,
    Gradient,
    Objective,
    Robust,
    Tunable,
    TunePlan,
)
from twsbr_jax.tuning.report import evaluate_gains, flat_gains, write_outputs
from twsbr_jax.tuning.robust import check_robust
from twsbr_jax.tuning.samples import draw_table, sample_axis


def make_loss(controller, config, par: Parametrisation, n: int, T: float, weights: CostWeights,
              objective, dtype, devices=None):
    """``loss(z, params, model, scenario) -> (loss, (costs, metrics))`` over a (padded) batch
    whose first ``n`` rows are the real samples. With several ``devices`` the per-sample part is
    split over them (``sharding.over_samples``: each device its own shard, no communication); the
    aggregate is taken over the gathered costs."""

    def one_device(z, params, model, scen):  # a waypoint path unbatched (batching.is_shared)
        g = cast_tree(par.to_gains(z), dtype)
        run = lambda p, s: rollout(controller, config, g, p, model, s)
        metrics, _ = jax.vmap(run, in_axes=(0, sample_axes(scen)))(params, scen)
        return sample_cost(metrics, T, weights), metrics

    def per_sample(z, params, model, scen):
        f = over_samples(one_device, devices, (SHARED, SAMPLE, SHARED, sample_specs(scen)))
        return f(z, params, model, scen)

    def loss(z, params, model, scen):
        costs, metrics = per_sample(z, params, model, scen)
        costs = costs[:n]
        return aggregate(costs, objective), (costs, jax.tree_util.tree_map(lambda x: x[:n], metrics))

    return loss


def loss_and_grad(loss, mode: str = "forward"):
    """``(value, aux), grads`` of ``loss(z, *args) -> (value, aux)`` with respect to ``z``, by
    forward-mode (``jacfwd``) or reverse-mode (``jax.value_and_grad``) autodiff."""
    if mode == "reverse":
        return jax.value_and_grad(loss, has_aux=True)
    if mode != "forward":
        raise ValueError(f"grad mode must be forward or reverse, got {mode!r}")

    def f(z, *args):
        def both(z_):
            v, aux = loss(z_, *args)
            return v, (v, aux)

        grads, out = jax.jacfwd(both, has_aux=True)(z)
        return out, grads

    return f


def _guard(grads):
    """Zero every non-finite gradient entry; return the cleaned grads and how many there were."""
    bad = sum(jnp.sum(~jnp.isfinite(g)) for g in jax.tree_util.tree_leaves(grads))
    return jax.tree_util.tree_map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grads), bad


class TuneResult(NamedTuple):
    controller: str  # its name
    gains: Any  # tuned gains: the iterate with the lowest training loss
    initial: Any  # the starting gains
    initial_name: str
    best_step: int
    history: pd.DataFrame  # one row per evaluated step
    evaluation: pd.DataFrame | None  # the held-out evaluation (None if skipped)
    summary: pd.DataFrame  # per (split, gains) aggregates
    meta: dict  # the settings, for the gains file
    seconds: float  # wall time of the optimisation loop [s]
    provenance: dict | None = None  # of the written files (twsbr_jax.io.provenance), with out


class Prepared(NamedTuple):
    """A :class:`~twsbr_jax.tuning.plan.TunePlan` made ready to run: the training table, the
    program's configuration, the parametrisation and what the plan leaves to defaults."""

    config: Any
    par: Parametrisation
    mp_ax: Any
    ud_ax: Any
    axes: list  # the uncertainty axes (_uncertainty.parse_axes)
    nominal: PlantParams  # the controllers' model
    path_text: str  # the reference path, as the gains file records it
    table: Any  # the training sample table
    scenario: Any  # the base scenario
    dtype: Any
    checkpoint_every: int
    eval_samples: int
    eval_seed: int
    eval_T: float


def prepare_tuning(plan, *, seeds: int = 1) -> Prepared:
    """Every check of a tuning and its derived settings (``seeds``: the held-out seed defaults to
    the training seed + ``seeds``)."""
    sim = plan.sim
    T, dt = sim.T, sim.dt
    ev = plan.evaluation
    eval_T = T if ev is None or ev.T is None else validate.horizon(ev.T, dt, name="eval_T")[0]
    eval_samples = plan.samples if ev is None or ev.samples is None else ev.samples
    eval_seed = plan.seed + seeds if ev is None or ev.seed is None else ev.seed
    dtype = validate.dtype(sim.dtype)
    low = lower_space(plan.space)
    base = low.pop("base")
    low.pop("gain_axes")
    mp_ax, ud_ax = sample_axis("mp", low.pop("mp"), positive=True), sample_axis("disturbance", low.pop("disturbance"))
    n_steps = int(round(T / dt))
    checkpoint_every = plan.gradient.checkpoint_every
    if checkpoint_every is None:  # only reverse mode stores the carries
        checkpoint_every = max(100, int(round(math.sqrt(n_steps)))) if plan.gradient.mode == "reverse" else 0
    model = {f: v for f, v in plan.model._asdict().items() if v != getattr(PlantParams(), f)}
    path, path_text, axes, nominal = uncertainty.parse(model=model, **low)
    par = make_parametrisation(builtin_name(plan.controller), plan.initial, plan.fields, plan.controller.name)
    scenario = base._replace(trajectory=path)
    table = draw_table(mp_ax, ud_ax, axes, plan.samples, jax.random.PRNGKey(plan.seed))
    uncertainty.check_drawn(axes, table)
    config = make_config(T, dt, plant=sim.plant, checkpoint_every=int(checkpoint_every),
                         **uncertainty.program_settings(axes, scenario.hardware))
    return Prepared(config, par, mp_ax, ud_ax, axes, nominal, path_text, table, scenario, dtype,
                    int(checkpoint_every), eval_samples, eval_seed, eval_T)


def plan_tuning(controller: str | Controller, space: Space | None = None, *, gains: Tunable | None = None,
                model: PlantParams | None = None, optimizer: Adam | optax.GradientTransformation | None = None,
                steps: int = 50,
                objective: Objective | Robust | None = None, evaluation: Evaluation | None = Evaluation(),
                sim: SimOptions | None = None, gradient: Gradient | None = None, samples: int = 32,
                seed: int = 0) -> TunePlan:
    """The plan of a tuning of ``controller``'s gains over the training plants of ``space``
    (default Mp ~ U(3, 50) kg): ``samples`` plants drawn from ``seed``, ``steps`` steps of
    ``optimizer`` on ``objective``, gradients by ``gradient``; ``evaluation`` None skips the
    held-out evaluation. ``objective`` a :class:`~twsbr_jax.tuning.plan.Robust`: a robust
    tuning (its tracking part ``Robust.objective``; run by
    :func:`~twsbr_jax.tuning.rounds.tune_robust`). Everything is checked here, before anything
    is compiled."""
    ctrl = resolve_controller(controller)
    space = DEFAULT_SPACE if space is None else space
    if not isinstance(space, Space):
        raise ValueError(f"space must be a twsbr_jax.Space, got {type(space).__name__}")
    if space.gains:
        raise ValueError(f"a tuning's space has no gain axes ({', '.join(space.gains)}): the gains "
                         "are what it tunes")
    gains = Tunable() if gains is None else gains
    optimizer = Adam() if optimizer is None else optimizer
    if not isinstance(optimizer, Adam) and not (hasattr(optimizer, "init") and hasattr(optimizer, "update")):
        raise ValueError("optimizer must be twsbr_jax.Adam or an optax.GradientTransformation")
    model = PlantParams() if model is None else model
    initial = gains.initial if gains.initial is not None else DEFAULT_INITIAL.get(builtin_name(ctrl), "paper")
    init_name, init_gains = _initial(ctrl, initial)
    fields = gains.fields if gains.fields is not None else tuple(default_fields(builtin_name(ctrl), init_gains))
    if objective is not None and not isinstance(objective, (Objective, Robust)):
        raise ValueError(f"objective must be a twsbr_jax.Objective or Robust, got {type(objective).__name__}")
    robust = objective if isinstance(objective, Robust) else None
    plain = objective if isinstance(objective, Objective) else Objective()
    tracking = robust.objective if robust is not None else plain
    plan = TunePlan(controller=ctrl, space=space, initial_name=init_name, initial=init_gains,
                    fields=fields, model=model, optimizer=optimizer,
                    steps=validate.count("steps", steps),
                    objective=tracking, evaluation=evaluation,
                    sim=SimOptions() if sim is None else sim,
                    gradient=Gradient() if gradient is None else gradient,
                    samples=validate.count("samples", samples),
                    seed=validate.integer("seed", seed, minimum=0), robust=robust)
    prepare_tuning(plan)  # every check, nothing compiled
    check_robust(plan)
    return plan


def _initial(ctrl: Controller, initial):
    if isinstance(initial, (str, pathlib.Path)):
        initial = str(initial)
        if initial.endswith(".json"):
            return load_gains(initial, ctrl)
        return initial, named_gains(ctrl, initial)
    base = ctrl.default_gains()
    if type(initial) is not type(base):
        raise ValueError(f"initial gains for {ctrl.name} must be a gain-set name, a gains file or a "
                         f"{type(base).__name__}, got {type(initial).__name__}")
    return "initial", initial


def tune(plan: TunePlan, *, out: StrPath | None = None, progress: bool = False,
         invocation: dict | None = None) -> TuneResult:
    """Run the tuning ``plan`` (:func:`twsbr_jax.plan_tuning`): the optimiser on the batch loss
    (``_tuning/cost.py``) with exact gradients through the closed loop, then the held-out
    evaluation. ``out``: a directory to receive ``tuned_gains.json``, ``tuning.csv``,
    ``tuning.png`` and ``tuning_eval.csv``; the CSVs carry their provenance in ``FILE.meta.json``
    (``twsbr_jax.io.provenance``), ``invocation`` recorded in it verbatim. Returns the iterate with
    the lowest training loss (the initial one included)."""
    if not isinstance(plan, TunePlan):
        raise ValueError(f"tune takes a TunePlan (twsbr_jax.plan_tuning), got {type(plan).__name__}")
    if plan.robust is not None:
        raise ValueError("a robust tuning plan runs by twsbr_jax.tune_robust")
    out_dir = None if out is None else validate.writable_dir(out)
    # one writer per output directory, held from here until the files are written
    with output_lock(out_dir) if out_dir is not None else contextlib.nullcontext():
        return _optimise(plan, prepare_tuning(plan), out_dir, progress, invocation)


def _training_batch(plan, prep: Prepared, devices):
    """``(params, scenario, model)`` of the training table, padded to a multiple of ``devices``
    and, with several, split over them."""
    params, scen = batch_from_rows(prep.table, prep.scenario, prep.dtype, prep.axes, plan.seed)
    k = len(devices)
    params, scen = (pad_batch(t, plan.samples, k) for t in (params, scen))
    if k > 1:
        params, scen = (shard_batch(t, devices) for t in (params, scen))
    return params, scen, cast_tree(prep.nominal, prep.dtype)


def _step_key(plan, prep: Prepared, devices):
    """What the step program of :func:`_step_program` is a function of, but for its traced
    arguments: the controller, the loop's configuration, the gains it starts from (the fields not
    tuned are constants of the program) and the signs of the tuned ones, the batch size, the
    horizon, the cost and its aggregate, the type, the devices, the gradient's mode and the
    optimiser. Not the seed, which draws the training plants (an argument): the seeds of a
    multi-start tuning, or a command run twice, share one compiled program. ``None`` for an
    optimiser given as an optax object (no key says what it computes)."""
    if not isinstance(plan.optimizer, Adam):
        return None
    par = prep.par
    base = {f: np.asarray(getattr(par.base, f)).tolist() for f in par.base._fields}
    signs = {f: np.asarray(par.signs[f]).tolist() for f in par.fields}
    gains = json.dumps(dict(base=base, fields=list(par.fields), signs=signs), sort_keys=True)
    opt = plan.optimizer
    return ("tune-step", plan.controller, prep.config, gains, plan.samples, plan.sim.T, plan.objective.weights,
            plan.objective.pair, dtype_name(prep.dtype), tuple(devices), plan.gradient.mode,
            (opt.lr, opt.schedule, opt.clip, plan.steps))


def _step_program(plan, prep: Prepared, devices):
    """``(step, optimiser)``: the jitted ``step(z, opt_state, params, model, scenario) -> (z,
    opt_state, info)``, one optimiser step on the batch loss with its diagnostics, from the
    package's program cache (``twsbr_jax.sim.programs``) under :func:`_step_key`."""
    opt = plan.optimizer.transform(plan.steps) if isinstance(plan.optimizer, Adam) else plan.optimizer
    key = _step_key(plan, prep, devices)
    build = lambda: _build_step(plan, prep, devices, opt)  # noqa: E731
    return (build() if key is None else cached(key, build)), opt


def _build_step(plan, prep: Prepared, devices, opt):
    import optax

    grad = plan.gradient.mode
    loss_fn = make_loss(plan.controller, prep.config, prep.par, plan.samples, plan.sim.T,
                        plan.objective.weights, plan.objective.pair, prep.dtype, devices)

    @jax.jit
    def step_fn(z, opt_state, params, model, scen):
        (loss, (costs, metrics)), grads = loss_and_grad(loss_fn, grad)(z, params, model, scen)
        grads, n_bad = _guard(grads)
        finite = jnp.isfinite(loss)
        grads = jax.tree_util.tree_map(lambda g: jnp.where(finite, g, 0.0), grads)
        gnorm = optax.tree.norm(grads)
        updates, new_state = opt.update(grads, opt_state, z)
        new_z = optax.apply_updates(z, updates)
        info = dict(loss=loss, grad_norm=gnorm, nonfinite_grads=n_bad, n_fell=jnp.sum(metrics.fell),
                    mean_rms_tracking_error_m=jnp.mean(metrics.rms_tracking_error_m),
                    max_abs_theta_deg=jnp.max(metrics.max_abs_theta_deg))
        return new_z, new_state, info

    return step_fn


def _descend(plan, par: Parametrisation, step_fn, z, opt_state, batch, progress: bool):
    """The optimiser's loop from ``(z, opt_state)`` on ``batch`` (``(params, model, scenario)``):
    ``(rows, (best loss, its step, its z), seconds)``, a row per step, the last one only scoring
    the final iterate."""
    from tqdm.auto import tqdm

    steps = plan.steps
    rows, best = [], (math.inf, 0, z)
    t0 = time.perf_counter()
    bar = tqdm(range(steps + 1), desc=f"tune {plan.controller.name}", unit="step", disable=not progress)
    for i in bar:
        ts = time.perf_counter()
        new_z, new_state, info = step_fn(z, opt_state, *batch)
        info = {k_: np.asarray(v).item() for k_, v in jax.device_get(info).items()}
        info["wall_s"] = time.perf_counter() - ts  # the first includes compilation
        rows.append({"step": i, **info, **flat_gains(par.to_gains(z))})
        if math.isfinite(info["loss"]) and info["loss"] < best[0]:
            best = (info["loss"], i, z)
        bar.set_postfix(loss=f"{info['loss']:.5g}", gnorm=f"{info['grad_norm']:.3g}",
                        fell=int(info["n_fell"]))
        if i < steps:  # the last evaluation only scores the final iterate
            z, opt_state = new_z, new_state
    return rows, best, time.perf_counter() - t0


def _meta(plan, prep: Prepared, history, best) -> dict:
    """The settings and the outcome of a tuning, as the gains file records them."""
    obj = plan.objective.pair
    opt_meta = (dict(lr=plan.optimizer.lr, schedule=plan.optimizer.schedule, clip=plan.optimizer.clip)
                if isinstance(plan.optimizer, Adam) else dict(optimizer="an optax GradientTransformation"))
    meta = dict(note=f"found by twsbr tune ({obj[0]}{'' if obj[0] == 'mean' else f':{obj[1]:g}'} "
                     f"of the per-sample cost of twsbr_jax/tuning/cost.py) from the {plan.initial_name!r} set",
                mp=prep.mp_ax.text(), disturbance=prep.ud_ax.text(), samples=plan.samples, seed=plan.seed,
                steps=plan.steps, **opt_meta, T=plan.sim.T, dt=plan.sim.dt, fields=list(plan.fields),
                grad=plan.gradient.mode, checkpoint_every=prep.checkpoint_every,
                initial_loss=float(history["loss"].iloc[0]), best_loss=float(best[0]),
                best_step=int(best[1]))
    if prep.axes or prep.nominal != PlantParams() or prep.path_text != "figure8":
        meta["uncertainty"] = dict(uncertainty.fingerprint(prep.axes, prep.nominal), reference=prep.path_text)
    return meta


def _optimise(plan, prep: Prepared, out_dir, progress: bool, invocation) -> TuneResult:
    """The body of :func:`tune`: the optimiser's loop, the evaluation, the files."""
    import pandas as pd

    ctrl, par, dtype, dt, weights = plan.controller, prep.par, prep.dtype, plan.sim.dt, plan.objective.weights
    init_name, init_gains, scenario, config = plan.initial_name, plan.initial, prep.scenario, prep.config
    devices = local_devices()
    devices = devices[:min(len(devices), plan.samples)]
    params, scen, model = _training_batch(plan, prep, devices)
    step_fn, opt = _step_program(plan, prep, devices)
    z = par.initial_z()
    opt_state = opt.init(z)
    if len(devices) > 1:  # replicated, as step_fn returns them, so that the first call's program is reused
        z, opt_state = replicate((z, opt_state), devices)
    rows, best, seconds = _descend(plan, par, step_fn, z, opt_state, (params, model, scen), progress)
    history = pd.DataFrame(rows)
    tuned = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), par.to_gains(best[2]))
    if builtin_name(ctrl) == "pid":
        tuned = tuned._replace(n_filter=jnp.asarray(init_gains.n_filter, jnp.float64))
    meta = _meta(plan, prep, history, best)

    evaluation = summary = None
    evaluate, plant = plan.evaluation is not None, plan.sim.plant
    if evaluate:
        evaluation, summary = evaluate_gains(
            ctrl, {init_name: init_gains, "tuned": tuned}, prep.mp_ax, prep.ud_ax, prep.eval_samples,
            prep.eval_seed, sim=SimOptions(T=prep.eval_T, dt=dt, dtype=dtype, plant=plant), weights=weights,
            scenario=scenario, axes=prep.axes, nominal=prep.nominal)
    provenance = None
    if out_dir is not None:
        provenance = _provenance.collect("tune", dict(
            meta, controller=ctrl.name, initial=init_name, initial_gains=init_gains,
            tuned_gains=tuned, objective=list(plan.objective.pair), weights=weights._asdict(),
            dtype=dtype_name(dtype), plant=plant, program=program_record(config),
            scenario=scenario._replace(trajectory=dict(type=type(scenario.trajectory).__name__,
                                                       **scenario.trajectory._asdict())),
            evaluate=evaluate, eval_samples=prep.eval_samples, eval_seed=prep.eval_seed, eval_T=prep.eval_T),
            invocation=invocation)
    result = TuneResult(ctrl.name, tuned, init_gains, init_name, int(best[1]), history,
                        evaluation, summary, meta, seconds, provenance)
    if out_dir is not None:
        write_outputs(result, out_dir)
    return result
