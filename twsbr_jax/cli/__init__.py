"""The ``twsbr`` command line: ``paper``, ``sweep``, ``map``, ``summary``, ``tune``, ``bench``,
``info``, ``replay``, ``worst-case``, ``margin``, ``first-fall``, ``verify``, ``fall-probability``,
``certify``, ``run`` and ``report``.

Each subcommand is a module of this package with ``register(commands)``: it declares its
options once (``twsbr_jax.cli.options``), from which its parser and a study job's keys are made,
and one builder that turns their values (the parsed flags, or a study job's) into the library's
objects, by the converters of ``twsbr_jax.study.text`` and the library's one validation layer
(``twsbr_jax.core.validate``), before anything is compiled.
Study files (``twsbr run``, :mod:`twsbr_jax.cli.study`) live here too: the library imports
nothing of this package.
Errors on bad input are one line ``twsbr: error: ...`` and exit status 2, before anything is
compiled; a failure to write an output is one line and exit status 1.

This is an entry point: :func:`main` configures the process (a JAX host device per core, the
XLA:CPU options, float64) before JAX starts.
"""

from __future__ import annotations

import argparse
import logging
import sys

from twsbr_jax.cli import (
    bench,
    certify,
    first_fall,
    info,
    paper,
    rare,
    replay,
    report,
    sensitivity,
    summary,
    sweep,
    tune,
    verify,
    worst,
)
from twsbr_jax.cli import run as run_study
from twsbr_jax.cli.messages import cli_logging
from twsbr_jax.cli.options import Commands, Parser
from twsbr_jax.cli.tomltext import print_study
from twsbr_jax.core.version import __version__
from twsbr_jax.io.store import WriteError
from twsbr_jax.runtime.config import configure_cpu
from twsbr_jax.study.chunks import ClusterError

QUIET_HELP = ("no progress bars and no notes (warnings, errors and the results stay); "
              "before or after the subcommand")


class TwsbrParser(Parser):
    """The ``twsbr`` parser; ``commands``: its subcommands as declared."""

    commands: Commands


def build_parser() -> TwsbrParser:
    parser = TwsbrParser(prog="twsbr", description="Two-wheeled self-balancing robot: batched "
                         "simulation, robustness maps and tuning of PID / LQR / SMC.")
    parser.add_argument("--version", action="version", version=f"twsbr {__version__}")
    parser.add_argument("-q", "--quiet", action="store_true", help=QUIET_HELP)
    commands = Commands(parser.add_subparsers(dest="command", required=True, parser_class=Parser))
    for module in (paper, sweep, summary, tune, bench, info, replay, worst, first_fall, verify, rare,
                   certify, sensitivity):
        module.register(commands)
    jobs = dict(commands.declared)  # every subcommand but run: its command line as a study
    run_study.register(commands, lambda: build_parser().commands)
    report.register(commands)  # a study of its own, not a job kind of `twsbr run`
    for d in jobs.values():
        d.parser.add_argument("--print-study", action="store_true",
                              help="print this command line as a study file (twsbr run) and exit")
    for d in commands.declared.values():  # `twsbr SUBCOMMAND --quiet` too; unset it keeps the top level's
        d.parser.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                              help=QUIET_HELP)
    parser.commands = commands
    return parser


def _configure_process() -> None:
    import jax

    try:
        configure_cpu()
    except RuntimeError:  # main() called where JAX already runs: its settings stay
        logging.getLogger(__name__).info("note: JAX had started already; running with its settings")
    jax.config.update("jax_enable_x64", True)


def main(argv=None) -> int:
    """Run the command line; returns the exit status."""
    # before the parser: its help texts read the library's tables, which may start JAX
    _configure_process()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # a usage error (exit 2, one line), --help or --version (exit 0)
        return e.code if isinstance(e.code, int) else 2
    if getattr(args, "print_study", False):
        sys.stdout.write(print_study(parser.commands, args))
        return 0
    # what the outputs' provenance records (a study file sets its own before this)
    if getattr(args, "invocation", None) is None:
        args.invocation = {"argv": ["twsbr", *(sys.argv[1:] if argv is None else list(argv))]}
    with cli_logging(quiet=args.quiet):  # library records as `twsbr: ...` lines (cli/messages.py)
        return _main(args)


def _main(args) -> int:
    try:
        status = args.func(args)
    except ValueError as e:  # bad input, or an output another twsbr process is writing
        sys.stderr.write(f"twsbr: error: {e}\n")
        return 2
    except (WriteError, ClusterError) as e:  # an output could not be written, a cluster failed
        sys.stderr.write(f"twsbr: error: {e}\n")
        return 1
    except OSError as e:  # any other failure of the file system: one line, not a traceback
        sys.stderr.write(f"twsbr: error: {e}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("twsbr: interrupted\n")
        return 130
    return status if isinstance(status, int) else 0  # replay: 1 when the sample does not reproduce
