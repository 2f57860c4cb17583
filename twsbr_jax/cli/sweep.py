"""``twsbr sweep`` and ``twsbr map``: batch sweeps over body mass, disturbance and gains."""

from __future__ import annotations

import dataclasses
import pathlib
import sys

from twsbr_jax.cli import choices, plans
from twsbr_jax.cli.common import add_scheduler_args, add_simulation_args, add_uncertainty_args
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.core import validate
from twsbr_jax.runtime.cluster import open_executor
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.study.estimate import check_fits, describe
from twsbr_jax.study.maps import pick_axes, robustness_map
from twsbr_jax.study.plan import Execution, SweepPlan
from twsbr_jax.study.sweep import check_output, count_fell, estimate_sweep, output_form, plan_axes, sweep


@dataclasses.dataclass(frozen=True)
class SweepJob:
    """A ``twsbr sweep`` (``metric``, ``x``, ``y``: a ``twsbr map``'s): its plan, execution and
    output, as the flags or a study job's keys give them."""

    plan: SweepPlan
    execution: Execution
    out: str
    fresh: bool = False
    scheduler: str | None = None
    scheduler_file: str | None = None
    dry_run: bool = False
    metric: str | None = None
    x: str | None = None
    y: str | None = None


def register(commands) -> None:
    p = commands.add("sweep", help="batch sweep over body mass, disturbance and gains")
    add_sweep_args(p)
    p.add("--out", required=True,
          help="FILE.csv or FILE.parquet (one file, up to 10^7 samples), or DIR/ (a name ending in /, "
               "e.g. big.parquet/: a partitioned Parquet dataset, one part file per chunk, any size); "
               "resumable")
    _add_output_args(p)
    _add_dry_run(p)
    p.job(build_sweep, run_sweep)
    p = commands.add("map", help="heatmap of a metric with the fall boundary, and a summary")
    add_sweep_args(p)
    p.add("--metric", default="rms_tracking_error_m",
          help=f"metric column to draw (default rms_tracking_error_m): {choices.metrics()}")
    p.add("--x", default=None, metavar="AXISNAME",
          help="column on the map's x axis, e.g. Mp_kg (or mp), disturbance_Nm, c1, "
               "torque_limit_Nm, delay_steps (default: the first swept axis)")
    p.add("--y", default=None, metavar="AXISNAME",
          help="column on its y axis (default: the next swept axis; none: a line plot)")
    p.add("--out", required=True, help="output directory")
    _add_dry_run(p)
    p.job(build_map, run_map)


def _add_output_args(p) -> None:
    p.add("--columns", default=None, metavar="METRICS",
          help="keep only these metric columns, comma-separated (fell is always kept; "
               f"default all): {choices.metrics()}")
    p.add("--no-linear", action="store_true",
          help="skip the linear-stability columns (their eigenvalues are not computed)")


def _add_dry_run(p) -> None:
    p.add("--dry-run", action="store_true",
          help="print the number of samples, the driver's memory, the output's size on disk and the "
               "wall time (calibrated on one chunk here), and exit")


def dry_run(plan, ex, out) -> None:
    """``--dry-run``: the estimate of the sweep (:func:`twsbr_jax.study.sweep.estimate_sweep`) on
    stdout, calibrated on one chunk; a plan that cannot finish here says so, exit status 0."""
    est = estimate_sweep(plan, out=out, execution=ex, calibrate=True)
    print(describe(est))
    try:
        check_output(plan, out, create=False)
        check_fits(est)
    except ValueError as e:
        print(f"would be refused: {e}")


def add_sweep_args(p) -> None:
    p.add("--controller", required=True, help=choices.controllers())
    p.add("--gains", default=None,
          help="gain-set name (paper; search for pid; nominal or scheduled for lqr; nominal, "
               "Bryson's weights, for lqr-design) or FILE.json")
    p.add("--mp", default=None, help="body mass AXIS [kg] (default 3)")
    p.add("--disturbance", default="0", help="pulse amplitude AXIS [N m] (default 0)")
    p.add("--disturbance-start", default="10",
          help="pulse start [s] (default 10), a number or an AXIS (then a column, disturbance_start_s)")
    p.add("--disturbance-duration", default="1",
          help="pulse length [s] (default 1), a number or an AXIS (then a column, disturbance_duration_s)")
    p.add("--signal", action="append", default=[], metavar="CHANNEL=SIGNAL",
          help="u_d as a signal axis, its K control points one column each: "
               "u_d=pwc:T0:T1:K:D (piecewise constant) or u_d=pwl:T0:T1:K:D (linear), |point| <= D "
               "(or D as LO,HI), options :slew=S (|step between points| <= S) and :n=N (each "
               "point a grid of N values; default uniform); docs/model.md §5.1")
    p.add("--gain", action="append", default=[], metavar="NAME=AXIS",
          help="sweep a gain too, e.g. c1=0.5:2:4, eta2=uniform:5:20, k_scale=0.5:1.5:11 "
               f"(repeatable). Names: {choices.gain_axes()}")
    p.add("--require", action="append", default=[], metavar="REQUIREMENT",
          help="a requirement whose robustness joins the rows (repeatable): no-fall, "
               "METRIC<=VALUE, always[T0,T1] SIGNAL<=VALUE, settle[T1] SIGNAL<=VALUE "
               "(docs/model.md §13)")
    p.add("--samples", default="1", help="Monte-Carlo draws (when an axis is random)")
    p.add("--seed", default="0", help="random seed (default 0)")
    p.add("--chunk", default="1024", help="samples per compiled chunk (default 1024)")
    p.add("--devices", default=None, help="local devices to shard over (default all)")
    p.add("--fresh", action="store_true", help="discard an unfinished earlier run")
    add_scheduler_args(p)
    add_simulation_args(p)
    add_uncertainty_args(p)


def _local(job_scheduler) -> bool:
    return job_scheduler == (None, None)


def build_sweep(v) -> SweepJob:
    """A sweep's objects from its values (the flags' or a study job's), each key checked."""
    plan = plans.sweep_plan(v)
    sched = plans.scheduler(v)
    ex = plans.execution(v, local=_local(sched))
    if v.flag("dry-run"):  # the estimate says what would be refused
        return SweepJob(plan, ex, v.text("out"), v.flag("fresh"), *sched, dry_run=True)
    out = v.one("out", lambda t: (output_form(t, create=False), t)[1])
    return SweepJob(plan, ex, out, v.flag("fresh"), *sched)


def build_map(v) -> SweepJob:
    """A map's objects from its values: a sweep's, its metric and its axes."""
    metric = v.one("metric", check_metric)
    plan = plans.sweep_plan(v)
    sched = plans.scheduler(v)
    ex = plans.execution(v, local=_local(sched))
    x = v.text("x") if v.given("x") else None
    y = v.text("y") if v.given("y") else None
    if v.flag("dry-run"):  # the estimate only
        return SweepJob(plan, ex, v.text("out"), v.flag("fresh"), *sched, True, metric, x, y)
    v.check("x", map_axes, plan, x, None)
    v.check("y", map_axes, plan, x, y)
    out = v.one("out", lambda t: (validate.writable_dir(t, create=False), t)[1])
    return SweepJob(plan, ex, out, v.flag("fresh"), *sched, False, metric, x, y)


def run_sweep(job: SweepJob, *, invocation=None, check_only: bool = False) -> None:
    plan, ex, out = job.plan, job.execution, job.out
    if job.dry_run and not check_only:
        return dry_run(plan, ex, out)
    check_output(plan, out, create=False)
    if check_only:
        return
    with open_executor(job.scheduler, job.scheduler_file) as executor:
        rows = sweep(plan, out=out, execution=dataclasses.replace(ex, executor=executor),
                     progress=_progress(), fresh=job.fresh, invocation=invocation)
    n, fell = count_fell(rows)
    print(f"twsbr sweep: {n} samples, {fell} fell -> {out}", file=sys.stderr)


def check_metric(metric: str) -> str:
    if metric not in METRIC_NAMES or metric in ("fell",):
        raise ValueError(f"unknown metric {metric!r}; choose from "
                         f"{', '.join(m for m in METRIC_NAMES if m != 'fell')}")
    return metric


def map_axes(plan, x=None, y=None) -> tuple:
    """The map's ``(x, y)`` columns of ``plan`` (:func:`twsbr_jax.study.maps.pick_axes`)."""
    axes = plan_axes(plan)
    return pick_axes(list(axes), [c for c, a in axes.items() if not a.fixed], x, y)


def run_map(job: SweepJob, *, invocation=None, check_only: bool = False) -> None:
    plan, ex = job.plan, job.execution
    if job.dry_run and not check_only:
        return dry_run(plan, ex, pathlib.Path(job.out) / "sweep.csv")
    metric = check_metric(job.metric or "rms_tracking_error_m")
    x, y = map_axes(plan, job.x, job.y)
    out = validate.writable_dir(job.out, create=not check_only)
    if check_only:
        return
    with open_executor(job.scheduler, job.scheduler_file) as executor:  # the map holds the directory's lock
        r = robustness_map(plan, metric, x=x, y=y, out=out, execution=dataclasses.replace(ex, executor=executor),
                           progress=_progress(), fresh=job.fresh, invocation=invocation)
    print(r.summary.to_string(index=False))
    print(f"twsbr map: wrote {', '.join(str(f) for f in r.files)}", file=sys.stderr)
