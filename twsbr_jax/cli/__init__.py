"""The ``twsbr`` command line: ``paper``, ``sweep``, ``map``, ``summary``, ``tune``, ``bench``,
``info``, ``replay``, ``worst-case``, ``margin``, ``first-fall``, ``fall-probability`` and ``run``.

Each subcommand is a module of this package with ``register(subparsers)``; its arguments are
passed on as text to the library (a sweep's made into its typed objects by ``twsbr_jax.study.text``),
whose one validation layer (``twsbr_jax.core.validate``) checks them before anything is compiled.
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
import re
import sys

from twsbr_jax.cli import bench, first_fall, info, paper, rare, replay, sensitivity, summary, sweep, tune, worst
from twsbr_jax.cli import run as run_study
from twsbr_jax.cli.messages import cli_logging
from twsbr_jax.cli.study import print_study
from twsbr_jax.core.version import __version__
from twsbr_jax.io.store import WriteError
from twsbr_jax.runtime.config import configure_cpu
from twsbr_jax.study.chunks import ClusterError

QUIET_HELP = ("no progress bars and no notes (warnings, errors and the results stay); "
              "before or after the subcommand")


#: A value that argparse would take for an option: ``-0.5:0.5:3``, ``-.5:1:3``, ``-1e-3`` (it
#: knows only plain negative numbers such as ``-3``, ``-0.5``).
_NEGATIVE = re.compile(r"^-[0-9.]")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage block
        sys.stderr.write(f"twsbr: error: {message}\n")
        raise SystemExit(2)

    def parse_known_args(self, args=None, namespace=None):
        # each parser joins its own options' values: the top level's and, when argparse hands
        # it the rest of the command line, the subcommand's (a study file's jobs too)
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(self.join_negative_values(args), namespace)

    def join_negative_values(self, argv: list) -> list:
        """``--flag -0.5:0.5:3`` as ``--flag=-0.5:0.5:3`` where ``--flag`` takes one value.

        argparse takes a negative grid or range for an option, as it takes neither for a
        negative number (``-3``, ``-0.5`` pass). Which flags take a value is the parser's own
        knowledge (an option whose ``nargs`` is None), so a new flag is covered by itself;
        ``--`` ends the options.
        """
        takes = {o for a in self._actions if a.option_strings and a.nargs is None
                 for o in a.option_strings}
        options = set(self._option_string_actions)
        out: list[str] = []
        i = 0
        while i < len(argv):
            tok = argv[i]
            if tok == "--":
                return out + argv[i:]
            takes_value = tok in takes
            if not takes_value and tok.startswith("--") and tok not in options \
                    and self.allow_abbrev:  # a unique prefix (--dist): argparse resolves it
                matches = [o for o in options if o.startswith(tok)]
                takes_value = bool(matches) and all(o in takes for o in matches)
            if takes_value and i + 1 < len(argv):
                value = argv[i + 1]
                out += [f"{tok}={value}"] if _NEGATIVE.match(value) else [tok, value]
                i += 2
                continue
            out.append(tok)
            i += 1
        return out


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="twsbr", description="Two-wheeled self-balancing robot: batched "
                     "simulation, robustness maps and tuning of PID / LQR / SMC.")
    parser.add_argument("--version", action="version", version=f"twsbr {__version__}")
    parser.add_argument("-q", "--quiet", action="store_true", help=QUIET_HELP)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in (paper, sweep, summary, tune, bench, info, replay, worst, first_fall, rare, sensitivity):
        module.register(sub)
    run_study.register(sub, build_parser)
    for name, p in sub.choices.items():  # every subcommand but run: its command line as a study
        if name != "run":
            p.add_argument("--print-study", action="store_true",
                           help="print this command line as a study file (twsbr run) and exit")
    for p in sub.choices.values():  # `twsbr SUBCOMMAND --quiet` too; unset it keeps the top level's
        p.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                       help=QUIET_HELP)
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
        sys.stdout.write(print_study(parser, args))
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
