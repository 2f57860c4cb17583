"""Arguments that several subcommands share."""

from __future__ import annotations

import sys


def progress() -> bool:
    """Progress bars on stderr, only when it is a terminal (not in logs or pipes)."""
    return sys.stderr.isatty()


def add_simulation_args(p, *, T_default: str = "150") -> None:
    """``--T``, ``--dt``, ``--dtype``, ``--plant``: passed on as text, checked by the library."""
    p.add_argument("--T", default=T_default, help=f"horizon [s] (default {T_default})")
    p.add_argument("--dt", default="0.001", help="control period and RK4 step [s] (default 0.001)")
    p.add_argument("--dtype", default="float64", help="float32 or float64 (default float64)")
    p.add_argument("--plant", default="paper", help="paper (eqs. 4-7) or nonlinear (default paper)")
