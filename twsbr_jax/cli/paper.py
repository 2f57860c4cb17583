"""``twsbr paper``: the paper's five cases x every controller and gain set, CSV and figures."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Any, cast

from twsbr_jax.cli.common import add_simulation_args, add_uncertainty_args, uncertainty_kwargs
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.control.gainsets import controller_of_file, load_gains
from twsbr_jax.core import validate
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.store import guard_writes, output_lock
from twsbr_jax.model.plant import check_plant
from twsbr_jax.sim.rollout import Scenario
from twsbr_jax.study import uncertainty
from twsbr_jax.study.cases import DEFAULT_RUNS, PAPER_CASES, run_cases
from twsbr_jax.study.plan import SimOptions
from twsbr_jax.viz.plots import case_figure


def register(commands) -> None:
    p = commands.add("paper", help="the paper's five cases x three controllers: CSV and figures")
    p.add("--out", default="results", help="output directory (default results/)")
    p.add("--gains", action="append", default=[], metavar="FILE.json",
          help="an extra gain set to run beside Table 2's (repeatable)")
    p.add("--seed", default="0", help="seed of the sensor noise (default 0)")
    p.add("--mp", default=None, help=argparse.SUPPRESS)  # the cases fix the mass
    add_simulation_args(p)
    add_uncertainty_args(p)
    p.job(build, run)


@dataclasses.dataclass(frozen=True)
class PaperJob:
    """``twsbr paper``: the simulation, the noise seed, the cases' setting (the scenario, the
    plant's fixed values, the controllers' nominal model), the extra gain files and the output."""

    sim: SimOptions
    seed: int
    scenario: Scenario
    plant_params: dict
    model: Any
    out: str
    gains: tuple[str, ...] = ()


def build(v) -> PaperJob:
    """The paper's run from its values (the flags' or a study job's), every value checked."""
    T, dt = v.check(None, validate.horizon, v.text("T"), v.text("dt"))
    dtype = v.one("dtype", lambda t: validate.dtype_name(validate.dtype(t)))
    plant = v.one("plant", check_plant)
    seed = v.one("seed", lambda t: validate.integer("seed", t, minimum=0))
    kw = uncertainty_kwargs(v)
    if kw["mp"] is not None and v.text("mp") is not None:
        raise v.fail("param", "give the body mass once: --mp or --param Mp=..., not both", entry="Mp")
    if (kw.pop("mp") or v.text("mp") or "3") != "3":
        raise v.fail("param", "the paper's cases fix the body mass; --param Mp is not for paper")
    path, _, axes, nominal = v.check(None, lambda: uncertainty.parse(**kw))
    plant_params, scenario = v.check(None, uncertainty.fixed_values, axes, Scenario(trajectory=path))
    out = v.one("out", lambda t: (validate.writable_dir(t, create=False), t)[1])
    return PaperJob(SimOptions(T=T, dt=dt, dtype=dtype, plant=plant), seed, scenario, plant_params,
                    nominal, out, tuple(v.items("gains")))


def run(job: PaperJob, *, invocation=None, check_only: bool = False) -> None:
    sim = job.sim
    out = validate.writable_dir(job.out, create=not check_only)
    runs, extra = list(DEFAULT_RUNS), {}
    for f in job.gains:
        ctrl = controller_of_file(f)
        name, g = load_gains(f, ctrl)
        runs.append((ctrl, name))
        extra[(ctrl, name)] = g
    if check_only:  # twsbr run: every argument checked, nothing compiled or written
        return
    with output_lock(out):  # one writer per output directory, from start to end
        _run(out, runs, extra, sim.T, sim.dt, validate.dtype(sim.dtype), sim.plant, guard_writes,
             dict(scenario=job.scenario, plant_params=job.plant_params, model=job.model,
                  seed=job.seed), invocation)


def _run(out, runs, extra, T, dt, dtype, plant, guard_writes, setting, invocation=None) -> None:
    record_every = max(1, int(round(0.05 / dt)))
    print(f"twsbr paper: {len(PAPER_CASES)} cases x {len(runs)} runs, T={T:g} s, dt={dt:g} s, "
          f"{validate.dtype_name(dtype)}, plant={plant}", file=sys.stderr)
    used: dict = {}  # filled by run_cases

    df, trajs = run_cases(runs, sim=SimOptions(T=T, dt=dt, dtype=dtype, plant=plant), record_every=record_every,
                          extra_gains=extra, progress=_progress(), gains_used=used, **setting)
    sc = setting["scenario"]
    rec = _provenance.collect("paper", dict(
        T=T, dt=dt, dtype=validate.dtype_name(dtype), plant=plant, seed=setting["seed"],
        record_every=record_every, cases=[c._asdict() for c in PAPER_CASES],
        runs=[[getattr(c, "name", c), g] for c, g in runs], gains_values=used,
        scenario=sc._replace(trajectory=dict(type=type(sc.trajectory).__name__,
                                             **sc.trajectory._asdict())),
        plant_params=setting["plant_params"], model=setting["model"]), invocation=invocation)
    suffix = "" if plant == "paper" else f"_{plant}"
    csv = out / f"paper_cases{suffix}.csv"
    a = cast(float, Scenario().kinematic.a)  # the default, a float
    with guard_writes(out):
        _provenance.write_csv(df, csv, rec, "%.10g")
        sc = setting["scenario"]
        for i, c in enumerate(PAPER_CASES):
            # a pulse: its window shaded and zoomed on, beside the same mass without it
            window = (sc.disturbance_start, sc.disturbance_start + sc.disturbance_duration)
            base = next((j for j, b in enumerate(PAPER_CASES)
                         if b.Mp == c.Mp and b.disturbance == 0), None)
            fig = case_figure(i, trajs, a, title=f"Case {c.number}: Mp = {c.Mp:g} kg, disturbance "
                                                 f"{c.disturbance:g} N m ({plant} plant)",
                              window=window if c.disturbance else None,
                              baseline=base if c.disturbance else None)
            fig.savefig(out / f"case{c.number}{suffix}.png", dpi=110,
                        metadata=_provenance.png_metadata(csv))
    print(df[["case", "controller", "gains", "fell", "rms_tracking_error_m",
              "max_abs_theta_deg"]].to_string(index=False))
    print(f"wrote {csv} and {len(PAPER_CASES)} figures to {out}/", file=sys.stderr)
