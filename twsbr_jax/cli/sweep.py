"""``twsbr sweep`` and ``twsbr map``: batch sweeps over body mass, disturbance and gains."""

from __future__ import annotations

import pathlib
import sys

from twsbr_jax.cli import choices
from twsbr_jax.cli.common import (
    add_scheduler_args,
    add_simulation_args,
    add_uncertainty_args,
    pairs,
    uncertainty_kwargs,
)
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.core import validate
from twsbr_jax.runtime.cluster import open_executor, parse_scheduler
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study.estimate import check_fits, describe
from twsbr_jax.study.maps import pick_axes, robustness_map
from twsbr_jax.study.plan import Execution
from twsbr_jax.study.sweep import check_output, count_fell, estimate_sweep, plan_axes, sweep
from twsbr_jax.study.text import plan_from_text


def register(sub) -> None:
    p = sub.add_parser("sweep", help="batch sweep over body mass, disturbance and gains")
    add_sweep_args(p)
    p.add_argument("--out", required=True,
                   help="FILE.csv or FILE.parquet (one file, up to 10^7 samples), or DIR/ (a name ending in /, "
                        "e.g. big.parquet/: a partitioned Parquet dataset, one part file per chunk, any size); "
                        "resumable")
    _add_output_args(p)
    _add_dry_run(p)
    p.set_defaults(func=run_sweep)
    p = sub.add_parser("map", help="heatmap of a metric with the fall boundary, and a summary")
    add_sweep_args(p)
    p.add_argument("--metric", default="rms_tracking_error_m",
                   help=f"metric column to draw (default rms_tracking_error_m): {choices.metrics()}")
    p.add_argument("--x", default=None, metavar="AXISNAME",
                   help="column on the map's x axis, e.g. Mp_kg (or mp), disturbance_Nm, c1, "
                        "torque_limit_Nm, delay_steps (default: the first swept axis)")
    p.add_argument("--y", default=None, metavar="AXISNAME",
                   help="column on its y axis (default: the next swept axis; none: a line plot)")
    p.add_argument("--out", required=True, help="output directory")
    _add_dry_run(p)
    p.set_defaults(func=run_map)


def _add_output_args(p) -> None:
    p.add_argument("--columns", default=None, metavar="METRICS",
                   help="keep only these metric columns, comma-separated (fell is always kept; "
                        f"default all): {choices.metrics()}")
    p.add_argument("--no-linear", action="store_true",
                   help="skip the linear-stability columns (their eigenvalues are not computed)")


def _add_dry_run(p) -> None:
    p.add_argument("--dry-run", action="store_true",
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
    p.add_argument("--controller", required=True, help="lqr, smc, smc-sign or pid")
    p.add_argument("--gains", default=None,
                   help="gain-set name (paper; search for pid; nominal or scheduled for lqr) "
                        "or FILE.json")
    p.add_argument("--mp", default=None, help="body mass AXIS [kg] (default 3)")
    p.add_argument("--disturbance", default="0", help="pulse amplitude AXIS [N m] (default 0)")
    p.add_argument("--disturbance-start", default="10", help="pulse start [s] (default 10)")
    p.add_argument("--disturbance-duration", default="1", help="pulse length [s] (default 1)")
    p.add_argument("--gain", action="append", default=[], metavar="NAME=AXIS",
                   help="sweep a gain too, e.g. c1=0.5:2:4, eta2=uniform:5:20, k_scale=0.5:1.5:11 "
                        f"(repeatable). Names: {choices.gain_axes()}")
    p.add_argument("--require", action="append", default=[], metavar="REQUIREMENT",
                   help="a requirement whose robustness joins the rows (repeatable): no-fall, "
                        "METRIC<=VALUE, always[T0,T1] SIGNAL<=VALUE, settle[T1] SIGNAL<=VALUE "
                        "(docs/model.md §13)")
    p.add_argument("--samples", default="1", help="Monte-Carlo draws (when an axis is random)")
    p.add_argument("--seed", default="0", help="random seed (default 0)")
    p.add_argument("--chunk", default="1024", help="samples per compiled chunk (default 1024)")
    p.add_argument("--devices", default=None, help="local devices to shard over (default all)")
    p.add_argument("--fresh", action="store_true", help="discard an unfinished earlier run")
    add_scheduler_args(p)
    add_simulation_args(p)
    add_uncertainty_args(p)


def sweep_plan(args):
    """The sweep's :class:`~twsbr_jax.SweepPlan` from its flags (every value checked)."""
    return plan_from_text(
        args.controller, disturbance=args.disturbance, gains=args.gains,
        gain_axes=pairs("--gain", args.gain), samples=args.samples, seed=args.seed, T=args.T,
        dt=args.dt, dtype=args.dtype, plant=args.plant, disturbance_start=args.disturbance_start,
        disturbance_duration=args.disturbance_duration, requirements=getattr(args, "require", ()),
        rows=dict(metrics=getattr(args, "columns", None), linear=not getattr(args, "no_linear", False)),
        **uncertainty_kwargs(args, "3"))


def execution(args):
    """The sweep's :class:`~twsbr_jax.Execution` (its executor set once the cluster is open);
    the local devices are checked here when the sweep runs in this process."""
    ex = Execution(chunk=args.chunk, devices=args.devices)
    if parse_scheduler(args.scheduler, args.scheduler_file) is None:
        local_devices(ex.devices)
    return ex


def run_sweep(args, check_only: bool = False) -> None:
    plan, ex = sweep_plan(args), execution(args)
    if getattr(args, "dry_run", False) and not check_only:
        return dry_run(plan, ex, args.out)
    sweep_job(plan, ex, out=args.out, fresh=args.fresh, scheduler=args.scheduler,
              scheduler_file=args.scheduler_file, invocation=getattr(args, "invocation", None),
              check_only=check_only)


def sweep_job(plan, ex, *, out, fresh=False, scheduler=None, scheduler_file=None, invocation=None,
              check_only: bool = False) -> None:
    """``twsbr sweep`` once its plan and execution are built: the flags' path and a study's
    ``[sweep.NAME]`` both run it with the objects."""
    import dataclasses

    check_output(plan, out, create=False)
    if check_only:
        return
    with open_executor(scheduler, scheduler_file) as executor:
        rows = sweep(plan, out=out, execution=dataclasses.replace(ex, executor=executor),
                     progress=_progress(), fresh=fresh, invocation=invocation)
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


def run_map(args, check_only: bool = False) -> None:
    check_metric(args.metric)
    plan, ex = sweep_plan(args), execution(args)  # before the output directory is made
    if getattr(args, "dry_run", False) and not check_only:
        return dry_run(plan, ex, pathlib.Path(args.out) / "sweep.csv")
    map_job(plan, ex, out=args.out, metric=args.metric, x=args.x, y=args.y, fresh=args.fresh,
            scheduler=args.scheduler, scheduler_file=args.scheduler_file,
            invocation=getattr(args, "invocation", None), check_only=check_only)


def map_job(plan, ex, *, out, metric="rms_tracking_error_m", x=None, y=None, fresh=False,
            scheduler=None, scheduler_file=None, invocation=None, check_only: bool = False) -> None:
    """``twsbr map`` once its plan and execution are built (the flags' path and a study's)."""
    import dataclasses

    check_metric(metric)
    x, y = map_axes(plan, x, y)
    out = validate.writable_dir(out, create=not check_only)
    if check_only:
        return
    with open_executor(scheduler, scheduler_file) as executor:  # the map holds the directory's lock
        r = robustness_map(plan, metric, x=x, y=y, out=out, execution=dataclasses.replace(ex, executor=executor),
                           progress=_progress(), fresh=fresh, invocation=invocation)
    print(r.summary.to_string(index=False))
    print(f"twsbr map: wrote {', '.join(str(f) for f in r.files)}", file=sys.stderr)
