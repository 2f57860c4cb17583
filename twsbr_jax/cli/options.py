"""A subcommand's options, declared once, and a job's values read through them.

Each subcommand declares its flags and positional arguments (:meth:`Commands.add` gives the
:class:`Declared` it adds them to): every declaration is an :class:`Option` (its flags, kind,
default, help) from which the argparse argument is made, and which a study file's job takes as a
key of the same name (``twsbr_jax.cli.study``). A subcommand names one builder and one runner
(:meth:`Declared.job`): the builder turns :class:`Values` (a parsed command line's,
:class:`ArgValues`, or a study job's) into the library's objects, the runner runs them. Both
the command line and a study file go through the same builder.

No private name of argparse is read here: the parser (:class:`Parser`) notes the flags of the
arguments added to it, and the subcommands are those this registry declared.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from typing import Any, Callable

from twsbr_jax.cli.common import pairs

#: A value that argparse would take for an option: ``-0.5:0.5:3``, ``-.5:1:3``, ``-1e-3`` (it
#: knows only plain negative numbers such as ``-3``, ``-0.5``).
_NEGATIVE = re.compile(r"^-[0-9.]")
#: Repeatable NAME=VALUE flags are recognised by their metavar (``NAME=AXIS``, ``CHANNEL=AXIS``).
_PAIR = re.compile(r"^[A-Z]+=[A-Z]+$")


class Parser(argparse.ArgumentParser):
    """The command line's parser: errors in one line, negative grids joined to their flags."""

    def __init__(self, *args, **kwargs):
        self.flags: set[str] = set()  # every option string of this parser
        self.value_flags: set[str] = set()  # those of options that take one value
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):
        action = super().add_argument(*args, **kwargs)
        self.note(action)
        return action

    def note(self, action: argparse.Action) -> None:
        """Note the flags of ``action`` (added to this parser or one of its groups)."""
        self.flags.update(action.option_strings)
        if action.option_strings and action.nargs is None:
            self.value_flags.update(action.option_strings)

    def error(self, message):  # one line, no usage block
        sys.stderr.write(f"twsbr: error: {message}\n")
        raise SystemExit(2)

    def parse_known_args(self, args=None, namespace=None):
        # each parser joins its own options' values: the top level's and, when argparse hands
        # it the rest of the command line, the subcommand's
        args = sys.argv[1:] if args is None else list(args)
        return super().parse_known_args(self.join_negative_values(args), namespace)

    def join_negative_values(self, argv: list) -> list:
        """``--flag -0.5:0.5:3`` as ``--flag=-0.5:0.5:3`` where ``--flag`` takes one value.

        argparse takes a negative grid or range for an option, as it takes neither for a
        negative number (``-3``, ``-0.5`` pass). Which flags take a value is noted as each
        argument is added (an option whose ``nargs`` is None), so a new flag is covered by
        itself; ``--`` ends the options.
        """
        out: list[str] = []
        i = 0
        while i < len(argv):
            tok = argv[i]
            if tok == "--":
                return out + argv[i:]
            takes_value = tok in self.value_flags
            if not takes_value and tok.startswith("--") and tok not in self.flags \
                    and self.allow_abbrev:  # a unique prefix (--dist): argparse resolves it
                matches = [o for o in self.flags if o.startswith(tok)]
                takes_value = bool(matches) and all(o in self.value_flags for o in matches)
            if takes_value and i + 1 < len(argv):
                value = argv[i + 1]
                out += [f"{tok}={value}"] if _NEGATIVE.match(value) else [tok, value]
                i += 2
                continue
            out.append(tok)
            i += 1
        return out


@dataclasses.dataclass(frozen=True)
class Option:
    """One argument of a subcommand: ``kind`` ``"value"`` (one text), ``"flag"`` (true or
    false), ``"pairs"`` (repeatable ``NAME=VALUE``), ``"list"`` (repeatable) or
    ``"positional"``; ``hidden``: not shown in ``--help`` and not a study key."""

    flags: tuple[str, ...]
    kind: str
    default: Any = None
    help: str | None = None
    metavar: str | None = None
    required: bool = False
    nargs: str | None = None
    hidden: bool = False

    @property
    def key(self) -> str:
        """Its name in a study file: the long flag without ``--``, or the positional's name."""
        longs = [f for f in self.flags if f.startswith("--")]
        return longs[0][2:] if longs else self.flags[0]

    @property
    def dest(self) -> str:
        return self.key.replace("-", "_")

    @property
    def shown(self) -> str:
        """As a message names it: ``--out``, or a positional's metavar."""
        return f"--{self.key}" if self.kind != "positional" else (self.metavar or self.key)

    @property
    def needed(self) -> bool:
        return self.required or (self.kind == "positional" and self.nargs not in ("?", "*"))


def _kind(flags, action, metavar) -> str:
    if not flags[0].startswith("-"):
        return "positional"
    if action == "store_true":
        return "flag"
    if action == "append":
        return "pairs" if isinstance(metavar, str) and _PAIR.match(metavar) else "list"
    return "value"


class Declared:
    """A subcommand's parser and its declared options (:meth:`add` declares one and adds it)."""

    def __init__(self, parser: Parser, name: str, helps: dict | None = None, target=None,
                 options: dict | None = None):
        self.parser, self.name, self.helps = parser, name, dict(helps or {})
        self.target = parser if target is None else target
        self.options: dict[str, Option] = {} if options is None else options
        self.build: Callable | None = None
        self.run: Callable | None = None

    def add(self, *flags, action=None, default=None, help=None, metavar=None, required=False,
            nargs=None) -> None:
        """Declare an argument (the keywords of ``add_argument`` that these commands use)."""
        hidden = help == argparse.SUPPRESS
        kind = _kind(flags, action, metavar)
        option = Option(tuple(flags), kind, False if kind == "flag" else default, help, metavar,
                        required, nargs, hidden)
        help = self.helps.get(option.dest, help)
        kw: dict[str, Any] = dict(help=help)
        if option.kind != "flag":
            kw.update(default=default, metavar=metavar)
        if option.kind == "positional":
            kw.update(nargs=nargs)
        elif option.kind != "flag":
            kw.update(required=required)
        if action is not None:
            kw["action"] = action
        self.parser.note(self.target.add_argument(*flags, **{k: v for k, v in kw.items()
                                                             if v is not None or k == "default"}))
        self.options[option.key] = dataclasses.replace(option, help=help)

    @property
    def keys(self) -> dict[str, Option]:
        """The study keys of the subcommand: its options but the hidden ones."""
        return {k: o for k, o in self.options.items() if not o.hidden}

    def group(self, title: str) -> Declared:
        """The same subcommand's options, shown under ``title``."""
        return Declared(self.parser, self.name, self.helps, self.parser.add_argument_group(title),
                        self.options)

    def defaults(self, **values) -> None:
        """Other defaults of declared options (``samples="1024"``)."""
        for dest, value in values.items():
            key = next(k for k, o in self.options.items() if o.dest == dest)
            self.options[key] = dataclasses.replace(self.options[key], default=value)
        self.parser.set_defaults(**values)

    def job(self, build: Callable, run: Callable) -> None:
        """``build(values) -> objects`` and ``run(objects, invocation=, check_only=)``."""
        self.build, self.run = build, run
        self.parser.set_defaults(func=lambda args: self.call(args))

    def call(self, args):
        """Run the parsed command line ``args``."""
        assert self.build is not None and self.run is not None
        job = self.build(ArgValues(args, self.options))
        return self.run(job, invocation=getattr(args, "invocation", None), check_only=False)


class Commands:
    """The subcommands declared (``twsbr sweep``, ``twsbr tune``, ...), by name."""

    def __init__(self, subparsers):
        self.subparsers = subparsers
        self.declared: dict[str, Declared] = {}

    def add(self, name: str, *, help: str, helps: dict | None = None) -> Declared:
        """A new subcommand; ``helps``: other help texts of options it declares (by dest)."""
        d = Declared(self.subparsers.add_parser(name, help=help), name, helps)
        self.declared[name] = d
        return d


#: What a value's conversion may raise: the value's error.
ERRORS = (ValueError, TypeError, OSError)


class Located(ValueError):
    """An error that names already where it is (a study file's key): passed on as it is."""


class Values:
    """A job's values by key (an :class:`Option`'s ``key``), each read and converted on its
    own: :meth:`fail` makes the error of a key (of its table's ``entry``), or of the job."""

    options: dict[str, Option]
    cli = False

    def given(self, key: str) -> bool:
        raise NotImplementedError

    def text(self, key: str) -> str | None:
        """The key's text, its default where not given (None: neither)."""
        raise NotImplementedError

    def flag(self, key: str) -> bool:
        raise NotImplementedError

    def entries(self, key: str) -> dict[str, str]:
        """A NAME=VALUE key's ``{name: text}``."""
        raise NotImplementedError

    def items(self, key: str) -> list[str]:
        """A repeatable or positional key's texts."""
        raise NotImplementedError

    def fail(self, key: str | None, message: str, entry: str | None = None) -> Exception:
        raise NotImplementedError

    def convert(self, key: str | None, fn, value, entry: str | None = None):
        try:
            return fn(value)
        except Located:
            raise
        except ERRORS as e:
            raise self.fail(key, str(e), entry) from None

    def one(self, key: str, fn):
        """``fn`` of the key's text (None where neither given nor defaulted); an error of a
        default is the job's."""
        t = self.text(key)
        if t is None:
            return None
        return self.convert(key if self.given(key) else None, fn, t)

    def table(self, key: str, fn) -> dict:
        """A NAME=VALUE key's ``{name: fn(name, text)}``, each entry converted on its own."""
        return {name: self.convert(key, lambda t, n=name: fn(n, t), t, entry=name)
                for name, t in self.entries(key).items()}

    def check(self, key: str | None, fn, *args):
        """``fn(*args)``, its error the key's (None: the job's)."""
        return self.convert(key, lambda a: fn(*a), args)


class ArgValues(Values):
    """The values of a parsed command line: an error is the library's message as it is."""

    cli = True

    def __init__(self, args: argparse.Namespace, options: dict[str, Option]):
        self.args, self.options = args, options

    def _get(self, key: str):
        o = self.options.get(key)
        return None if o is None else getattr(self.args, o.dest, o.default)

    def given(self, key: str) -> bool:
        return key in self.options and self._get(key) != self.options[key].default

    def text(self, key: str):
        return self._get(key)

    def flag(self, key: str) -> bool:
        return bool(self._get(key))

    def entries(self, key: str) -> dict[str, str]:
        return pairs(f"--{key}", self._get(key) or [])

    def items(self, key: str) -> list[str]:
        return list(self._get(key) or [])

    def fail(self, key, message, entry=None) -> Exception:
        return ValueError(message)

    def convert(self, key, fn, value, entry=None):
        return fn(value)
