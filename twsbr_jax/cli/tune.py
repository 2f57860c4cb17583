"""``twsbr tune``: gradient-based tuning of controller gains over sampled plants.

Writes ``DIR/tuned_gains.json`` (loadable with ``--gains``), ``DIR/tuning.csv`` (one row per
optimisation step), ``DIR/tuning.png`` and ``DIR/tuning_eval.csv`` (held-out samples and the
paper's five cases, tuned against initial gains).
"""

from __future__ import annotations

import dataclasses
import sys

from twsbr_jax.cli import choices, plans
from twsbr_jax.cli.common import add_scheduler_args, add_simulation_args, add_uncertainty_args
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.control import resolve_controller
from twsbr_jax.core import validate
from twsbr_jax.model.params import PlantParams
from twsbr_jax.runtime.cluster import open_executor
from twsbr_jax.study.text import CONVERTERS, model_value
from twsbr_jax.tuning import tune, tune_multistart
from twsbr_jax.tuning.cost import parse_objective
from twsbr_jax.tuning.loop import plan_tuning
from twsbr_jax.tuning.plan import Adam, Evaluation, Gradient, Objective, Tunable, TunePlan


def register(commands) -> None:
    p = commands.add("tune", help="tune SMC / PID gains by gradient descent through the simulation")
    p.add("--controller", required=True, help="smc or pid (or lqr, smc-sign, or lqr-design to tune the LQR's weights)")
    p.add("--mp", default=None, metavar="AXIS",
          help="body mass of the training plants [kg] (default uniform:3:50)")
    p.add("--disturbance", default="0", metavar="AXIS",
          help="pulse amplitude u_d [N m], 1 s from 10 s (default 0)")
    p.add("--samples", default="32", help="training plants per step (default 32)")
    p.add("--seed", default="0", help="seed of the training draw (default 0; held-out: seed+1)")
    p.add("--steps", default="50", help="optimisation steps (default 50)")
    p.add("--lr", default="0.1", help="Adam learning rate in log-gain units (default 0.1)")
    p.add("--schedule", default="constant",
          help="learning rate: constant (default) or cosine (decayed to lr/100 over the steps)")
    p.add("--clip", default="1.0", help="global gradient-norm clip (default 1)")
    p.add("--objective", default="mean", help="mean or cvar:ALPHA (default mean)")
    p.add("--fields", default=None,
          help=f"comma-separated gains to tune: {choices.tunable_fields()}")
    p.add("--init", default=None, metavar="NAME|FILE.json",
          help="starting gains (default: paper for smc, search for pid, nominal for lqr-design): a gain set, "
               f"{choices.gain_sets(lqr_designs=False)}; or FILE.json")
    p.add("--grad", default="forward",
          help="forward (jacfwd, default: fastest for a few gains) or reverse "
               "(checkpointed value_and_grad)")
    p.add("--checkpoint-every", default=None,
          help="steps per rematerialised block in reverse mode (default ~sqrt(n); 0: none)")
    p.add("--eval-T", default=None, help="horizon of the held-out evaluation [s] (default --T)")
    p.add("--eval-samples", default=None, help="held-out plants (default --samples)")
    p.add("--no-eval", action="store_true", help="skip the held-out evaluation")
    p.add("--seeds", default="1", metavar="K",
          help="multi-start: K tunings from training seeds SEED..SEED+K-1, the best on one "
               "held-out set (seed SEED+K) reported; one task each with --scheduler")
    p.add("--out", required=True, metavar="DIR", help="output directory")
    add_scheduler_args(p)
    add_simulation_args(p)
    add_uncertainty_args(p)
    p.job(build, run)


@dataclasses.dataclass(frozen=True)
class TuneJob:
    """A ``twsbr tune``: its plan, the multi-start's seeds and the output, as the flags or a
    study job's keys give them (``objective``: its text, as reported)."""

    plan: TunePlan
    seeds: int
    out: str
    objective: str
    scheduler: str | None = None
    scheduler_file: str | None = None


def build(v) -> TuneJob:
    """A tuning's objects from its values (the flags' or a study job's), each key checked."""
    ctrl = v.one("controller", resolve_controller)
    sp = plans.space(v, ctrl, plans.Axes(v, v.one("reference", CONVERTERS["reference"])),
                     mp_default="uniform:3:50")
    model = PlantParams()._replace(**v.table("model", model_value))
    evaluation = None if v.flag("no-eval") else v.check(
        None, lambda: Evaluation(samples=v.one("eval-samples", lambda t: Evaluation(samples=t).samples),
                                 T=v.one("eval-T", lambda t: Evaluation(T=t).T)))
    optimizer = Adam(lr=v.one("lr", lambda t: Adam(lr=t).lr),
                     schedule=v.one("schedule", lambda t: Adam(schedule=t).schedule),
                     clip=v.one("clip", lambda t: Adam(clip=t).clip))
    gains = Tunable(initial=v.text("init"), fields=v.one("fields", lambda t: Tunable(fields=t).fields))
    gradient = v.check(None, lambda: Gradient(v.one("grad", lambda t: Gradient(t).mode),
                                              v.one("checkpoint-every",
                                                    lambda t: Gradient(checkpoint_every=t).checkpoint_every)))
    plan = v.check(None, lambda: plan_tuning(
        ctrl, sp, gains=gains, model=model, optimizer=optimizer,
        steps=v.one("steps", lambda t: validate.count("steps", t)),
        objective=v.one("objective", lambda t: Objective(*parse_objective(t))), evaluation=evaluation,
        sim=plans.sim_options(v), gradient=gradient,
        samples=v.one("samples", lambda t: validate.count("samples", t)),
        seed=v.one("seed", lambda t: validate.integer("seed", t, minimum=0))))
    seeds = v.one("seeds", lambda t: validate.count("seeds", t))
    out = v.one("out", lambda t: (validate.writable_dir(t, create=False), t)[1])
    return TuneJob(plan, seeds, out, v.text("objective"), *plans.scheduler(v))


def run(job: TuneJob, *, invocation=None, check_only: bool = False) -> None:
    if check_only:
        return
    run = dict(out=job.out, progress=_progress(), invocation=invocation)
    with open_executor(job.scheduler, job.scheduler_file) as executor:
        if job.seeds > 1 or executor is not None:
            r = tune_multistart(job.plan, seeds=job.seeds, executor=executor, **run)
        else:
            r = tune(job.plan, **run)
    _report(r, job)


def _report(r, job: TuneJob) -> None:
    h, m = r.history, r.meta
    print(f"twsbr tune {r.controller}: Mp {m['mp']}, disturbance {m['disturbance']}, "
          f"{m['samples']} samples, {m['steps']} steps, objective {job.objective}, "
          f"T={m['T']:g} s, dt={m['dt']:g} s, {job.plan.sim.dtype}, plant={job.plan.sim.plant}, "
          f"{m['grad']}-mode gradients: loss {h['loss'].iloc[0]:.6g} ({r.initial_name}) -> "
          f"{h['loss'].iloc[r.best_step]:.6g} (tuned, step {r.best_step}) in {r.seconds:.1f} s",
          file=sys.stderr)
    if "multistart" in m:
        import pandas as pd

        print(f"multi-start: {m['seeds']} tunings, the best on the held-out set (seed {m['eval_seed']}) "
              f"is seed {m['best_seed']}:", file=sys.stderr)
        print(pd.DataFrame(m["multistart"]).to_string(index=False))
    if r.summary is not None:
        print(r.summary.to_string(index=False))
    print(f"wrote tuned_gains.json, tuning.csv, tuning.png"
          f"{'' if r.evaluation is None else ', tuning_eval.csv'} to {job.out}/", file=sys.stderr)
