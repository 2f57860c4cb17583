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
    p.add("--T", default=T_default, help=f"horizon [s] (default {T_default})")
    p.add("--dt", default="0.001", help="control period and RK4 step [s] (default 0.001)")
    p.add("--dtype", default="float64", help="float32 or float64 (default float64)")
    p.add("--plant", default="paper", help="paper (eqs. 4-7) or nonlinear (default paper)")


def add_scheduler_args(p) -> None:
    """``--scheduler``, ``--scheduler-file``: run the chunks (or seeds) on a Dask cluster."""
    g = p.group("Dask cluster (the dask extra; docs/scaling-out.md)")
    g.add("--scheduler", default=None, metavar="local:N|tcp://HOST:PORT",
          help="run each chunk as a task: local:N starts N worker processes here, "
               "tcp://HOST:PORT connects to a running scheduler (default: in-process)")
    g.add("--scheduler-file", default=None, metavar="FILE",
          help="connect to the scheduler written to FILE by dask scheduler --scheduler-file")


def add_uncertainty_args(p) -> None:
    """The uncertainty axes of docs/model.md §12 (every value in SI units, each an AXIS)."""
    g = p.group("uncertainty and hardware (docs/model.md §12)")
    g.add("--param", action="append", default=[], metavar="NAME=AXIS",
          help="a physical parameter per sample: Mp, Mw [kg], R, L, d [m], g [m/s^2] "
               "(repeatable; --param Mp=AXIS is --mp AXIS)")
    g.add("--model", action="append", default=[], metavar="NAME=VALUE",
          help="the controllers' nominal model (default Table 1), e.g. Mp=5 (repeatable); "
               f"NAME: {choices.params()}")
    g.add("--torque-limit", default=None, metavar="AXIS",
          help="per-wheel torque limit [N m], the disturbance included (default: none)")
    g.add("--slew-limit", default=None, metavar="AXIS",
          help="limit on each motor torque's rate [N m/s] (default: none)")
    g.add("--motor-tau", default=None, metavar="AXIS",
          help="time constant of each motor's first-order lag [s] (default 0: none)")
    g.add("--delay-steps", default=None, metavar="AXIS",
          help="command delay [control periods], whole numbers (default 0)")
    g.add("--sensor-noise", action="append", default=[], metavar="CHANNEL=AXIS",
          help="white-noise std of a measured channel (theta, theta_dot, v, s, phi, "
               "phi_dot, X, Y) in its SI unit (repeatable)")
    g.add("--sensor-bias", action="append", default=[], metavar="CHANNEL=AXIS",
          help=f"constant bias of a channel ({choices.channels()}), e.g. theta=0.01 "
               "(repeatable)")
    g.add("--sensor-quantum", action="append", default=[], metavar="CHANNEL=AXIS",
          help=f"quantisation step of a channel ({choices.channels()}), e.g. s=0.0005 "
               "(repeatable)")
    g.add("--reference", default=None, metavar="NAME|FILE.csv",
          help="the path: figure8 (default), circle, line, or a CSV of waypoints t,x,y")
    g.add("--reference-param", action="append", default=[], metavar="NAME=AXIS",
          help="a parameter of the path: figure8 A, B [m], Omega [rad/s]; circle radius "
               "[m], Omega; line speed [m/s], heading [rad] (repeatable)")
    g.add("--theta0", default=None, metavar="AXIS", help="initial tilt [rad]")
    g.add("--heading0", default=None, metavar="AXIS", help="initial heading error [rad]")
    g.add("--offset-x", default=None, metavar="AXIS",
          help="initial offset of the tracked point from the reference, x [m]")
    g.add("--offset-y", default=None, metavar="AXIS", help="the same, y [m]")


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


def uncertainty_kwargs(v) -> dict:
    """The uncertainty keywords of ``twsbr_jax.study.uncertainty.parse`` from a job's values
    (:class:`~twsbr_jax.cli.options.Values`), texts as given; ``mp`` the ``--param Mp`` axis or
    None."""
    params = v.entries("param")
    return dict(
        mp=params.pop("Mp", None), params=params, model=v.entries("model"),
        reference=v.text("reference"), reference_params=v.entries("reference-param"),
        **{k: v.text(k.replace("_", "-")) for k in ("torque_limit", "slew_limit", "motor_tau",
                                                    "delay_steps", "theta0", "heading0",
                                                    "offset_x", "offset_y")},
        **{k: v.entries(k.replace("_", "-")) for k in ("sensor_noise", "sensor_bias",
                                                       "sensor_quantum")})
