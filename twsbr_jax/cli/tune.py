"""``twsbr tune``: gradient-based tuning of controller gains over sampled plants.

Writes ``DIR/tuned_gains.json`` (loadable with ``--gains``), ``DIR/tuning.csv`` (one row per
optimisation step), ``DIR/tuning.png`` and ``DIR/tuning_eval.csv`` (held-out samples and the
paper's five cases, tuned against initial gains).
"""

from __future__ import annotations

import sys

from twsbr_jax.cli import choices
from twsbr_jax.cli.common import add_scheduler_args, add_simulation_args, add_uncertainty_args, uncertainty_kwargs
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.core import validate
from twsbr_jax.runtime.cluster import open_executor
from twsbr_jax.study.plan import SimOptions
from twsbr_jax.study.text import model_from_text, space_from_text
from twsbr_jax.tuning import tune, tune_multistart
from twsbr_jax.tuning.cost import parse_objective
from twsbr_jax.tuning.loop import plan_tuning
from twsbr_jax.tuning.plan import Adam, Evaluation, Gradient, Objective, Tunable


def register(sub) -> None:
    p = sub.add_parser("tune", help="tune SMC / PID gains by gradient descent through the simulation")
    p.add_argument("--controller", required=True, help="smc or pid (or lqr, smc-sign)")
    p.add_argument("--mp", default=None, metavar="AXIS",
                   help="body mass of the training plants [kg] (default uniform:3:50)")
    p.add_argument("--disturbance", default="0", metavar="AXIS",
                   help="pulse amplitude u_d [N m], 1 s from 10 s (default 0)")
    p.add_argument("--samples", default="32", help="training plants per step (default 32)")
    p.add_argument("--seed", default="0", help="seed of the training draw (default 0; held-out: seed+1)")
    p.add_argument("--steps", default="50", help="optimisation steps (default 50)")
    p.add_argument("--lr", default="0.1", help="Adam learning rate in log-gain units (default 0.1)")
    p.add_argument("--schedule", default="constant",
                   help="learning rate: constant (default) or cosine (decayed to lr/100 over the steps)")
    p.add_argument("--clip", default="1.0", help="global gradient-norm clip (default 1)")
    p.add_argument("--objective", default="mean", help="mean or cvar:ALPHA (default mean)")
    p.add_argument("--fields", default=None,
                   help=f"comma-separated gains to tune: {choices.tunable_fields()}")
    p.add_argument("--init", default=None, metavar="NAME|FILE.json",
                   help="starting gains (default: paper for smc, search for pid): a gain set, "
                        f"{choices.gain_sets(lqr_designs=False)}; or FILE.json")
    p.add_argument("--grad", default="forward",
                   help="forward (jacfwd, default: fastest for a few gains) or reverse "
                        "(checkpointed value_and_grad)")
    p.add_argument("--checkpoint-every", default=None,
                   help="steps per rematerialised block in reverse mode (default ~sqrt(n); 0: none)")
    p.add_argument("--eval-T", default=None, help="horizon of the held-out evaluation [s] (default --T)")
    p.add_argument("--eval-samples", default=None, help="held-out plants (default --samples)")
    p.add_argument("--no-eval", action="store_true", help="skip the held-out evaluation")
    p.add_argument("--seeds", default="1", metavar="K",
                   help="multi-start: K tunings from training seeds SEED..SEED+K-1, the best on one "
                        "held-out set (seed SEED+K) reported; one task each with --scheduler")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    add_scheduler_args(p)
    add_simulation_args(p)
    add_uncertainty_args(p)
    p.set_defaults(func=run)


def tuning_plan(args):
    """The tuning's :class:`~twsbr_jax.TunePlan` from its flags (every value checked)."""
    kw = uncertainty_kwargs(args, "uniform:3:50")
    model = model_from_text(kw.pop("model"))
    space = space_from_text(disturbance=args.disturbance, **kw)
    evaluation = None if args.no_eval else Evaluation(samples=args.eval_samples, T=args.eval_T)
    return plan_tuning(
        args.controller, space, gains=Tunable(initial=args.init, fields=args.fields), model=model,
        optimizer=Adam(lr=args.lr, schedule=args.schedule, clip=args.clip),
        steps=validate.count("steps", args.steps), objective=Objective(*parse_objective(args.objective)),
        evaluation=evaluation, sim=SimOptions(T=args.T, dt=args.dt, dtype=args.dtype, plant=args.plant),
        gradient=Gradient(args.grad, args.checkpoint_every), samples=validate.count("samples", args.samples),
        seed=validate.integer("seed", args.seed, minimum=0))


def run(args, check_only: bool = False) -> None:
    plan = tuning_plan(args)
    seeds = validate.count("seeds", args.seeds)
    validate.writable_dir(args.out, create=False)
    if check_only:
        return
    run = dict(out=args.out, progress=_progress(), invocation=getattr(args, "invocation", None))
    with open_executor(args.scheduler, args.scheduler_file) as executor:
        if seeds > 1 or executor is not None:
            r = tune_multistart(plan, seeds=seeds, executor=executor, **run)
        else:
            r = tune(plan, **run)
    _report(r, args)


def _report(r, args) -> None:
    h, m = r.history, r.meta
    print(f"twsbr tune {r.controller}: Mp {m['mp']}, disturbance {m['disturbance']}, "
          f"{m['samples']} samples, {m['steps']} steps, objective {args.objective}, "
          f"T={m['T']:g} s, dt={m['dt']:g} s, {args.dtype}, plant={args.plant}, "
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
          f"{'' if r.evaluation is None else ', tuning_eval.csv'} to {args.out}/", file=sys.stderr)
