"""``twsbr tune``: gradient-based tuning of controller gains over sampled plants.

Writes ``DIR/tuned_gains.json`` (loadable with ``--gains``), ``DIR/tuning.csv`` (one row per
optimisation step), ``DIR/tuning.png`` and ``DIR/tuning_eval.csv`` (held-out samples and the
paper's five cases, tuned against initial gains).

With ``--robust`` (docs/robust-tuning.md): the uncertainty flags give the box, as ``twsbr
worst-case`` takes them, and the training plants are drawn from it; the tuning meets the
``--require`` forms on the box against a scenario set grown by search, writing
``DIR/tuned_gains.json``, ``DIR/rounds.csv``, ``DIR/rounds.png`` and the state of its rounds, from
which a rerun continues.
"""

from __future__ import annotations

import dataclasses
import sys

from twsbr_jax.analysis.search import Search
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
from twsbr_jax.tuning.plan import ROBUST_SEARCH, Adam, Evaluation, Gradient, Objective, Robust, Tunable, TunePlan
from twsbr_jax.tuning.robust import box_space
from twsbr_jax.tuning.rounds import tune_robust


def register(commands) -> None:
    p = commands.add("tune", help="tune SMC / PID gains by gradient descent through the simulation")
    p.add("--controller", required=True,
          help="smc or pid (or lqr, smc-sign, smc-scheduled or pid-scheduled for both sets of a mass "
               "schedule from --init FILE, or lqr-design to tune the LQR's weights)")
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
    _add_robust_args(p)
    add_scheduler_args(p)
    add_simulation_args(p)
    add_uncertainty_args(p)
    p.job(build, run)


def _add_robust_args(p) -> None:
    d = Robust.__dataclass_fields__
    g = p.group("robust tuning (docs/robust-tuning.md)")
    g.add("--robust", action="store_true",
          help="tune the tracking subject to --require on the box of the uncertainty flags (as "
               "twsbr worst-case takes them), against a scenario set grown by search")
    g.add("--require", action="append", default=[], metavar="REQUIREMENT",
          help="a requirement held on the box (repeatable; default no-fall): no-fall, METRIC<=VALUE, "
               "always[T0,T1] SIGNAL<=VALUE, settle[T1] SIGNAL<=VALUE")
    g.add("--mass", default=None, metavar="M", help="the required mass [kg]: the box's Mp cut to [lo, M]")
    for flag, name, what in (("--rounds", "rounds", "rounds at most"),
                             ("--round-steps", "round_steps", "optimiser steps a round"),
                             ("--top", "top", "worst points of a search joining the set"),
                             ("--set-realisations", "realisations", "noise realisations a set point"),
                             ("--tolerance", "tolerance", "worse than the set's worst by this: not converged"),
                             ("--penalty", "penalty", "weight of the requirement's penalty"),
                             ("--margin", "margin", "robustness aimed for on the set"),
                             ("--robust-temperature", "temperature", "of the set's smooth robustness"),
                             ("--growth", "growth", "penalty factor after a round whose set is violated"),
                             ("--robust-truncation", "truncation", "window [s] of the set's truncated gradient "
                                                                   "(0: the exact gradient)")):
        g.add(flag, default=str(d[name].default), help=f"{what} (default {d[name].default})")
    g.add("--fall-slope", action="store_true",
          help="a fallen set point's smooth no-fall value also falls with the share of the horizon it "
               "lost, so the penalty keeps a slope past the fall")
    s = ROBUST_SEARCH
    g.add("--method", default=s.method, help=f"the search after each round: cem, random, gradient or "
                                             f"auto (default {s.method})")
    g.add("--budget", default=str(s.budget), help=f"simulations of each search (default {s.budget})")
    g.add("--population", default=str(s.population), help=f"candidates a generation (default {s.population})")
    g.add("--realisations", default="1", help="noise realisations a search candidate (default 1)")
    g.add("--quantile", default=None, help="value a candidate by this quantile over them")
    g.add("--search-seed", default="0", help="seed of the search's own draws, + the round (default 0)")


def _robust(v, sp, T: float) -> Robust | None:
    """The robust part of a tuning from its values (None without ``--robust``)."""
    if not v.flag("robust"):
        return None
    search = v.check(None, lambda: Search(
        method=v.text("method"), budget=v.text("budget"), population=v.text("population"),
        realisations=v.text("realisations"), quantile=v.text("quantile"), seed=v.text("search-seed")))
    names = dict(rounds="rounds", round_steps="round-steps", top="top", realisations="set-realisations",
                 tolerance="tolerance", penalty="penalty", margin="margin", temperature="robust-temperature",
                 growth="growth", truncation="robust-truncation")
    kw = {name: v.one(key, lambda t, name=name: getattr(Robust(sp, **{name: t}), name))
          for name, key in names.items()}
    reqs = plans.requirements(v, T) or ("no-fall",)
    mass = v.one("mass", lambda t: validate.positive("--mass", t))
    return v.check(None, lambda: Robust(sp, requirements=reqs, mass=mass, search=search,
                                        fall_slope=v.flag("fall-slope"), **kw))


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
    sim = plans.sim_options(v)
    robust = _robust(v, sp, sim.T)
    objective = v.one("objective", lambda t: Objective(*parse_objective(t)))
    if robust is not None:
        robust = v.check(None, lambda: dataclasses.replace(robust, objective=objective))
        sp = v.check("mass", box_space, robust)
    gradient = v.check(None, lambda: Gradient(v.one("grad", lambda t: Gradient(t).mode),
                                              v.one("checkpoint-every",
                                                    lambda t: Gradient(checkpoint_every=t).checkpoint_every)))
    plan = v.check(None, lambda: plan_tuning(
        ctrl, sp, gains=gains, model=model, optimizer=optimizer,
        steps=v.one("steps", lambda t: validate.count("steps", t)),
        objective=objective if robust is None else robust, evaluation=evaluation,
        sim=sim, gradient=gradient,
        samples=v.one("samples", lambda t: validate.count("samples", t)),
        seed=v.one("seed", lambda t: validate.integer("seed", t, minimum=0))))
    seeds = v.one("seeds", lambda t: validate.count("seeds", t))
    if robust is not None and (seeds > 1 or v.text("scheduler") or v.text("scheduler-file")):
        raise v.fail("robust", "--robust runs one tuning here: no --seeds, --scheduler or --scheduler-file")
    out = v.one("out", lambda t: (validate.writable_dir(t, create=False), t)[1])
    return TuneJob(plan, seeds, out, v.text("objective"), *plans.scheduler(v))


def run(job: TuneJob, *, invocation=None, check_only: bool = False) -> None:
    if check_only:
        return
    run = dict(out=job.out, progress=_progress(), invocation=invocation)
    if job.plan.robust is not None:
        _report_robust(tune_robust(job.plan, **run), job)
        return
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


def _report_robust(r, job: TuneJob) -> None:
    last = r.rounds.iloc[-1]
    print(f"twsbr tune --robust {r.controller}: {len(r.rounds) - 1} rounds, "
          f"{'converged' if r.converged else 'NOT converged (round limit)'}: the search's worst "
          f"robustness {r.rounds['search_robustness'].iloc[0]:.4g} ({r.initial_name}) -> "
          f"{last['search_robustness']:.4g}, tracking cost {r.rounds['tracking_cost'].iloc[0]:.6g} -> "
          f"{last['tracking_cost']:.6g}, set of {int(last['set_size'])}, "
          f"{int(r.rounds['simulations'].sum())} simulations, {r.seconds:.1f} s", file=sys.stderr)
    print(r.rounds[["round", "loss", "tracking_cost", "set_robustness", "search_robustness", "set_size",
                    "simulations", "wall_s"]].to_string(index=False))
    print(f"wrote tuned_gains.json, rounds.csv, rounds.png to {job.out}/", file=sys.stderr)
