"""Arguments that several subcommands share."""

from __future__ import annotations

import sys

from twsbr_jax.cli import choices
from twsbr_jax.cli.messages import quiet


def progress() -> bool:
    """Progress bars on stderr, only when it is a terminal (not in logs or pipes) and without
    ``--quiet``."""
    return sys.stderr.isatty() and not quiet()


def add_simulation_args(p, *, T_default: str = "150") -> None:
    """``--T``, ``--dt``, ``--dtype``, ``--plant``: passed on as text, checked by the library."""
    p.add_argument("--T", default=T_default, help=f"horizon [s] (default {T_default})")
    p.add_argument("--dt", default="0.001", help="control period and RK4 step [s] (default 0.001)")
    p.add_argument("--dtype", default="float64", help="float32 or float64 (default float64)")
    p.add_argument("--plant", default="paper", help="paper (eqs. 4-7) or nonlinear (default paper)")


def add_scheduler_args(p) -> None:
    """``--scheduler``, ``--scheduler-file``: run the chunks (or seeds) on a Dask cluster."""
    g = p.add_argument_group("Dask cluster (the dask extra; docs/scaling-out.md)")
    g.add_argument("--scheduler", default=None, metavar="local:N|tcp://HOST:PORT",
                   help="run each chunk as a task: local:N starts N worker processes here, "
                        "tcp://HOST:PORT connects to a running scheduler (default: in-process)")
    g.add_argument("--scheduler-file", default=None, metavar="FILE",
                   help="connect to the scheduler written to FILE by dask scheduler --scheduler-file")


def add_uncertainty_args(p) -> None:
    """The uncertainty axes of docs/model.md §12 (every value in SI units, each an AXIS)."""
    g = p.add_argument_group("uncertainty and hardware (docs/model.md §12)")
    g.add_argument("--param", action="append", default=[], metavar="NAME=AXIS",
                   help="a physical parameter per sample: Mp, Mw [kg], R, L, d [m], g [m/s^2] "
                        "(repeatable; --param Mp=AXIS is --mp AXIS)")
    g.add_argument("--model", action="append", default=[], metavar="NAME=VALUE",
                   help="the controllers' nominal model (default Table 1), e.g. Mp=5 (repeatable); "
                        f"NAME: {choices.params()}")
    g.add_argument("--torque-limit", default=None, metavar="AXIS",
                   help="per-wheel torque limit [N m], the disturbance included (default: none)")
    g.add_argument("--slew-limit", default=None, metavar="AXIS",
                   help="limit on each motor torque's rate [N m/s] (default: none)")
    g.add_argument("--motor-tau", default=None, metavar="AXIS",
                   help="time constant of each motor's first-order lag [s] (default 0: none)")
    g.add_argument("--delay-steps", default=None, metavar="AXIS",
                   help="command delay [control periods], whole numbers (default 0)")
    g.add_argument("--sensor-noise", action="append", default=[], metavar="CHANNEL=AXIS",
                   help="white-noise std of a measured channel (theta, theta_dot, v, s, phi, "
                        "phi_dot, X, Y) in its SI unit (repeatable)")
    g.add_argument("--sensor-bias", action="append", default=[], metavar="CHANNEL=AXIS",
                   help=f"constant bias of a channel ({choices.channels()}), e.g. theta=0.01 "
                        "(repeatable)")
    g.add_argument("--sensor-quantum", action="append", default=[], metavar="CHANNEL=AXIS",
                   help=f"quantisation step of a channel ({choices.channels()}), e.g. s=0.0005 "
                        "(repeatable)")
    g.add_argument("--reference", default=None, metavar="NAME|FILE.csv",
                   help="the path: figure8 (default), circle, line, or a CSV of waypoints t,x,y")
    g.add_argument("--reference-param", action="append", default=[], metavar="NAME=AXIS",
                   help="a parameter of the path: figure8 A, B [m], Omega [rad/s]; circle radius "
                        "[m], Omega; line speed [m/s], heading [rad] (repeatable)")
    g.add_argument("--theta0", default=None, metavar="AXIS", help="initial tilt [rad]")
    g.add_argument("--heading0", default=None, metavar="AXIS", help="initial heading error [rad]")
    g.add_argument("--offset-x", default=None, metavar="AXIS",
                   help="initial offset of the tracked point from the reference, x [m]")
    g.add_argument("--offset-y", default=None, metavar="AXIS", help="the same, y [m]")


def pairs(flag: str, items) -> dict:
    """``["a=1", "b=2"]`` -> ``{"a": "1", "b": "2"}``; a repeated name is an error."""
    out = {}
    for it in items:
        if "=" not in it:
            raise ValueError(f"{flag} expects NAME=VALUE, got {it!r}")
        k, v = (x.strip() for x in it.split("=", 1))
        if k in out:
            raise ValueError(f"{flag} {k} is given twice")
        out[k] = v
    return out


def uncertainty_kwargs(args, mp_default: str) -> dict:
    """The uncertainty keywords of ``sweep`` / ``tune`` from the flags, and the ``mp`` axis
    (``--param Mp=AXIS`` stands for ``--mp AXIS``; ``args.mp`` is None when not given)."""
    params = pairs("--param", args.param)
    mp = args.mp
    if "Mp" in params:
        if mp is not None:
            raise ValueError("give the body mass once: --mp or --param Mp=..., not both")
        mp = params.pop("Mp")
    return dict(
        mp=mp_default if mp is None else mp, params=params, model=pairs("--model", args.model),
        reference=args.reference, reference_params=pairs("--reference-param", args.reference_param),
        torque_limit=args.torque_limit, slew_limit=args.slew_limit, motor_tau=args.motor_tau,
        delay_steps=args.delay_steps, sensor_noise=pairs("--sensor-noise", args.sensor_noise),
        sensor_bias=pairs("--sensor-bias", args.sensor_bias),
        sensor_quantum=pairs("--sensor-quantum", args.sensor_quantum), theta0=args.theta0,
        heading0=args.heading0, offset_x=args.offset_x, offset_y=args.offset_y,
    )

