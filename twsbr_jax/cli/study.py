"""Study files: one TOML file describes a sequence of ``twsbr`` jobs (``twsbr run STUDY.toml``).

A study is a sequence of tables ``[KIND.NAME]``, run in file order, ``KIND`` one of the command
line's subcommands (``paper``, ``sweep``, ``map``, ``tune``, ...) and ``NAME`` a label of the
job. Its keys are the subcommand's long flags without ``--`` (``torque-limit`` or
``torque_limit``); a value is a TOML string, number or boolean (``true`` for a flag without a
value such as ``fresh``); a repeatable ``NAME=VALUE`` flag (``param``, ``gain``, ``model``,
``sensor-noise``, ...) is a table (``param = {R = "uniform:0.09:0.11"}`` or a sub-table
``[sweep.lqr.param]``); another repeatable flag (``paper``'s ``gains``) or a positional argument
(under its name as the subcommand's help shows it) an array. ``[defaults]`` holds keys for every
job that accepts them, ``[defaults.KIND]`` keys for every job of one kind (they win over
``[defaults]``; a job's own keys win over both).

The keys are found from the parser itself (:func:`job_keys`), so every flag of every subcommand
has its key, and a key left out has its flag's default. Output paths are taken as written,
relative to the working directory (as on the command line), not to the study file's directory.

No command line is made of a study. A ``sweep`` or ``map`` job is built as the library's objects
from its values (a :class:`~twsbr_jax.SweepPlan` and an :class:`~twsbr_jax.Execution`, by the
converters of ``twsbr_jax.study.text`` that the flags use too) and runs through the subcommand's own
code with them (``cli/sweep.py``: :func:`~twsbr_jax.cli.sweep.sweep_job`,
:func:`~twsbr_jax.cli.sweep.map_job`). The other kinds, which have no typed objects yet, get the
subcommand's ``argparse.Namespace`` made from their values (each action's ``dest`` and
``type``, the parser's defaults) and run its handler.

Every job is built, then checked (its ``check_only`` path: every argument validated, nothing
compiled or written), before the first job runs. An error is one line naming the file, the
line, the job and the key: ``STUDY.toml:12: [sweep.lqr] mp: ...``. Which key is found by
construction, never from a message's words: each value is converted on its own, so its error is
its key's, at the line it was read from (the job's, or the ``[defaults]`` line it came from);
a check that concerns one key is made for that key (a gain's name against the controller, the
drawn values of a random axis against its range, the devices against this machine). What only
several keys together can fail names the job's ``[KIND.NAME]`` line. For the kinds without
typed objects, a failed check is run again with each key alone (beside the required ones): the
key that fails alone is named, else the job's line.
Two jobs that would write the same output are refused the same way, at the second one's ``out``
(:meth:`Study.check_outputs`).
"""

from __future__ import annotations

import argparse
import inspect
import json
import pathlib
import re
import tomllib
from typing import Any, NamedTuple, cast

from twsbr_jax.cli import sweep as cli_sweep
from twsbr_jax.cli.common import pairs
from twsbr_jax.control import resolve_controller
from twsbr_jax.core import validate
from twsbr_jax.model.params import PlantParams
from twsbr_jax.runtime.cluster import parse_scheduler
from twsbr_jax.sim.requirements import parse_requirements
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study import sweep as _sweep
from twsbr_jax.study import uncertainty
from twsbr_jax.study.axes import check_positive
from twsbr_jax.study.plan import Execution, GainSet, SimOptions, SweepPlan
from twsbr_jax.study.sweep import gain_set, plan_sweep
from twsbr_jax.study.text import CONVERTERS, GROUPS, assemble_space, gain_axis, metric_names, model_value

#: Flags that are not study keys: they act on the command line itself.
_NOT_KEYS = {"help", "print-study", "version"}
#: Repeatable NAME=VALUE flags are recognised by their metavar (``NAME=AXIS``, ``CHANNEL=AXIS``).
_PAIR = re.compile(r"^[A-Z]+=[A-Z]+$")


class StudyError(ValueError):
    """A study file's error, its message ``FILE:LINE: [kind.name] key: ...``."""


class Key(NamedTuple):
    """One study key of a subcommand: how its value becomes command-line arguments."""

    name: str  # the key as written in a study file (the flag's name without --)
    action: argparse.Action
    kind: str  # "flag" (store_true), "pairs" (NAME=VALUE, repeatable), "list", "value", "positional"


class Job(NamedTuple):
    kind: str
    name: str
    line: int  # the line of its [kind.name] header
    values: dict  # key -> its TOML value, the defaults' merged in
    sources: dict  # key -> (table path, key as written): where its value came from
    args: Any = None  # the namespace (kinds without typed objects)
    plan: Any = None  # sweep and map: the SweepPlan ...
    execution: Any = None  # ... its Execution ...
    options: Any = None  # ... and the rest of the job's keys, the keywords of sweep_job / map_job
    invocation: Any = None  # what the outputs' provenance records

    @property
    def label(self) -> str:
        return f"{self.kind}.{self.name}"

    @property
    def typed(self) -> bool:
        return self.kind in TYPED

    def setting(self, dest: str, default=None):
        """A value of the job as its subcommand's handler sees it (``out``, ``controller``, ...)."""
        if self.typed:
            if dest == "controller":
                return self.plan.controller.name
            if dest == "gains":
                return self.plan.gains.name
            return self.options.get(dest, default)
        return getattr(self.args, dest, default)

    def call(self, check_only: bool = False):
        """Run the job (``check_only``: its checks only, nothing compiled or written)."""
        if self.typed:
            fn = cli_sweep.sweep_job if self.kind == "sweep" else cli_sweep.map_job
            return fn(self.plan, self.execution, invocation=self.invocation, check_only=check_only,
                      **self.options)
        if check_only:
            if "check_only" not in inspect.signature(self.args.func).parameters:
                return None  # a subcommand without a check path: the namespace's checks only
            return self.args.func(self.args, check_only=True)
        return self.args.func(self.args)


#: Kinds built as the library's typed objects (the others as a namespace).
TYPED = ("sweep", "map")


def subparsers(parser: argparse.ArgumentParser) -> dict:
    """The parser's subcommands: ``{name: subparser}``."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


def _key_kind(a: argparse.Action) -> str:
    if not a.option_strings:
        return "positional"
    if isinstance(a, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        return "flag"
    if isinstance(a, argparse._AppendAction):
        return "pairs" if isinstance(a.metavar, str) and _PAIR.match(a.metavar) else "list"
    return "value"


def job_keys(sub: argparse.ArgumentParser) -> dict[str, Key]:
    """A subcommand's study keys, from its actions: a new flag gets its key by itself."""
    keys = {}
    for a in sub._actions:
        if a.help == argparse.SUPPRESS or isinstance(a, (argparse._HelpAction,
                                                         argparse._VersionAction)):
            continue
        if a.option_strings:
            longs = [o for o in a.option_strings if o.startswith("--")]
            if not longs:
                continue
            name = longs[0][2:]
        else:
            name = a.dest
        if name in _NOT_KEYS:
            continue
        keys[name] = Key(name, a, _key_kind(a))
    return keys


def _norm(key: str) -> str:
    return key.replace("_", "-")


# ---------------------------------------------------------------------------------------------
# line numbers (tomllib gives none)

_BARE = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|\'[^\']*\')'
_DOTTED = rf"{_BARE}(?:\s*\.\s*{_BARE})*"
_HEADER = re.compile(rf"^\s*\[\s*({_DOTTED})\s*\]\s*(?:#.*)?$")
_ARRAY_HEADER = re.compile(rf"^\s*\[\[\s*({_DOTTED})\s*\]\]")
_KEYLINE = re.compile(rf"^\s*({_DOTTED})\s*=")


def _split_dotted(text: str) -> tuple:
    parts = re.findall(_BARE, text)
    out = []
    for p in parts:
        if p[0] == '"':
            p = json.loads(p)
        elif p[0] == "'":
            p = p[1:-1]
        out.append(p)
    return tuple(out)


def line_index(text: str) -> dict[tuple, int]:
    """``(table path + key path) -> line`` for every header and every ``key =`` line."""
    lines: dict[tuple, int] = {}
    table: tuple = ()
    for i, raw in enumerate(text.splitlines(), start=1):
        m = _HEADER.match(raw) or _ARRAY_HEADER.match(raw)
        if m:
            table = _split_dotted(m.group(1))
            lines.setdefault(table, i)
            continue
        m = _KEYLINE.match(raw)
        if m:
            lines.setdefault(table + _split_dotted(m.group(1)), i)
    return lines


# ---------------------------------------------------------------------------------------------
# values


def _scalar(value) -> str:
    """A TOML scalar as its flag's text (what the flag would be given)."""
    if isinstance(value, bool):
        raise TypeError("expects a value (a string or a number), not true/false")
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return value
    what = "a table" if isinstance(value, dict) else "an array" if isinstance(value, list) else \
        type(value).__name__
    raise TypeError(f"expects a string or a number, got {what}")


def _flag(value) -> bool:
    if not isinstance(value, bool):
        raise TypeError(f"expects true or false, got {value!r}")
    return value


def _entries(value) -> list[tuple[str, Any]]:
    """A NAME=VALUE key's entries: a table, or an array of ``"NAME=VALUE"`` strings."""
    if isinstance(value, dict):
        return list(value.items())
    out: list[tuple[str, Any]] = []
    for it in value if isinstance(value, list) else [value]:
        it = _scalar(it)
        if "=" not in it:
            raise TypeError(f"expects a table of NAME = VALUE, got {it!r}")
        k, v = (x.strip() for x in it.split("=", 1))
        if k in dict(out):
            raise TypeError(f"{k} is given twice")
        out.append((k, v))
    return out


def _items(value) -> list:
    return value if isinstance(value, list) else [value]


#: What a value's conversion may raise: the value's error.
_ERRORS = (ValueError, TypeError, OSError)


class _Values:
    """A job's values, each converted on its own: an error is the error of the key it came from
    (and of the entry of a table key), at the line where that key was read."""

    def __init__(self, study: Study, job: Job, keys: dict[str, Key]):
        self.study, self.job, self.keys = study, job, keys

    def given(self, key: str) -> bool:
        return key in self.job.values

    def fail(self, key: str | None, message: str, entry: str | None = None) -> StudyError:
        """``message`` at ``key`` (its ``entry``), or at the job's header (``key`` None)."""
        if key is None or key not in self.job.sources:
            return self.study.error((self.job.kind, self.job.name), self.job.label, None, message)
        table, written = self.job.sources[key]
        path = table + (written,) + ((entry,) if entry is not None else ())
        return self.study.error(path, self.job.label, written, message)

    def convert(self, key: str, fn, value, entry: str | None = None):
        try:
            return fn(value)
        except _ERRORS as e:
            raise self.fail(key, str(e), entry) from None

    def text(self, key: str):
        """The key's text as its flag would get it, or the flag's default (None: not given)."""
        if not self.given(key):
            return self.keys[key].action.default
        return self.convert(key, _scalar, self.job.values[key])

    def one(self, key: str, fn):
        """``fn`` of the key's text (None where neither given nor defaulted)."""
        t = self.text(key)
        if t is None:
            return None
        if not self.given(key):  # the flag's default: an error is no key's
            try:
                return fn(t)
            except _ERRORS as e:
                raise self.fail(None, str(e)) from None
        return self.convert(key, fn, t)

    def flag(self, key: str) -> bool:
        if not self.given(key):
            return bool(self.keys[key].action.default)
        return self.convert(key, _flag, self.job.values[key])

    def entries(self, key: str) -> dict:
        """A NAME=VALUE key's ``{name: text}``."""
        if not self.given(key):
            return {}
        out = {}
        for name, v in self.convert(key, _entries, self.job.values[key]):
            out[name] = self.convert(key, _scalar, v, entry=name)
        return out

    def table(self, key: str, fn) -> dict:
        """A NAME=VALUE key's ``{name: fn(name, text)}``, each entry converted on its own."""
        return {name: self.convert(key, lambda t, n=name: fn(n, t), t, entry=name)
                for name, t in self.entries(key).items()}


# ---------------------------------------------------------------------------------------------
# the study


class Study:
    """A study file read and its jobs found (:meth:`build` makes them, :meth:`check` checks)."""

    def __init__(self, path, parser: argparse.ArgumentParser):
        self.path = pathlib.Path(path)
        self.label = str(path)
        try:
            self.text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise StudyError(f"{self.label}: no such study file") from None
        except (OSError, UnicodeDecodeError) as e:
            raise StudyError(f"{self.label}: cannot be read ({e})") from None
        try:
            data = tomllib.loads(self.text)
        except tomllib.TOMLDecodeError as e:
            m = re.search(r"\(at line (\d+), column \d+\)", str(e))
            msg = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(e))
            where = f":{m.group(1)}" if m else ""
            raise StudyError(f"{self.label}{where}: invalid TOML: {msg}") from None
        self.lines = line_index(self.text)
        self.parser = parser
        self.subs = {k: v for k, v in subparsers(parser).items() if k != "run"}
        self.jobs = self._jobs(data)
        if not self.jobs:
            raise StudyError(f"{self.label}: no jobs; a job is a table [KIND.NAME], KIND one of "
                             f"{', '.join(self.subs)}")

    # -- locations and messages
    def line(self, path: tuple) -> int:
        """The line of ``path`` (a table or key), else of the nearest enclosing one found."""
        first = path
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        below = [n for p, n in self.lines.items() if p[:len(first)] == first]
        return min(below, default=1)

    def error(self, path: tuple, job: str | None, key: str | None, message: str) -> StudyError:
        """``FILE:LINE: [job] key: message``, LINE that of ``path``. A message that begins with
        the key's name (``mp: ...``, as the library names a value) does not repeat it."""
        where = f"{self.label}:{self.line(path)}:"
        if key and re.match(rf"{re.escape(key)}\s*:\s*", message):
            message = message.split(":", 1)[1].strip()
        what = " ".join(x for x in (f"[{job}]" if job else None, f"{key}:" if key else None) if x)
        return StudyError(f"{where} {what} {message}" if what else f"{where} {message}")

    # -- the jobs' keys, where each was read
    def _jobs(self, data: dict) -> list[Job]:
        defaults = data.pop("defaults", {})
        if not isinstance(defaults, dict):
            raise self.error(("defaults",), None, None, "[defaults] must be a table")
        kind_defaults = {k: defaults.pop(k) for k in list(defaults)
                         if k in self.subs and isinstance(defaults[k], dict)}
        used: set[tuple[str, str]] = set()
        jobs = []
        for kind, table in data.items():
            if kind not in self.subs:
                raise self.error((kind,), None, None,
                                 f"unknown job kind {kind!r}; a job is [KIND.NAME], KIND one of "
                                 f"{', '.join(self.subs)} (or [defaults])")
            if not isinstance(table, dict):
                raise self.error((kind,), None, None, f"{kind} must be a table of jobs [{kind}.NAME]")
            for name, body in table.items():
                if not isinstance(body, dict):
                    raise self.error((kind, name), None, None,
                                     f"{kind}.{name} is not a job: a job is a table [{kind}.NAME] "
                                     f"of keys")
                jobs.append(self._job(kind, name, body, defaults, kind_defaults.get(kind, {}),
                                      used))
        for key in defaults:
            if ("defaults", key) not in used:
                raise self.error(("defaults", key), None, key, "no job of this study accepts it")
        for kind, table in kind_defaults.items():
            keys = job_keys(self.subs[kind])
            for key in table:
                if _norm(key) not in keys:
                    raise self.error(("defaults", kind, key), f"defaults.{kind}", key,
                                     f"unknown key; {kind} accepts {', '.join(keys)}")
        jobs.sort(key=lambda j: j.line)
        return jobs

    def _job(self, kind, name, body, defaults, kind_defaults, used) -> Job:
        keys = job_keys(self.subs[kind])
        label = f"{kind}.{name}"
        merged: dict[str, tuple] = {}  # key -> (value, table path, key as written)
        for key, value in defaults.items():
            if _norm(key) in keys:
                merged[_norm(key)] = (value, ("defaults",), key)
                used.add(("defaults", key))
        for key, value in kind_defaults.items():
            if _norm(key) in keys:
                merged[_norm(key)] = (value, ("defaults", kind), key)
        for key, value in body.items():
            if _norm(key) not in keys:
                raise self.error((kind, name, key), label, key,
                                 f"unknown key; {kind} accepts {', '.join(keys)}")
            if _norm(key) in merged and merged[_norm(key)][1] == (kind, name):
                raise self.error((kind, name, key), label, key, "given twice")
            merged[_norm(key)] = (value, (kind, name), key)
        order = sorted(merged, key=lambda k: self.line(merged[k][1] + (merged[k][2],)))
        values = {k: merged[k][0] for k in order}  # in the order they were read
        sources = {k: merged[k][1:] for k in order}
        line = self.line((kind, name))
        if (kind, name) not in self.lines:
            line = 10**9  # defined by dotted keys only: after the headed jobs
        return Job(kind, name, line, values, sources)

    # -- building
    def build(self) -> list[Job]:
        """Every job made: its typed objects or its namespace, each value checked as it is
        converted (an error names its key)."""
        out = []
        for job in self.jobs:
            keys = job_keys(self.subs[job.kind])
            v = _Values(self, job, keys)
            missing = [k for k, key in keys.items() if _required(key.action) and not v.given(k)]
            if missing:
                raise v.fail(None, "the following arguments are required: "
                             + ", ".join(_shown(keys[k].action) for k in missing))
            job = job._replace(invocation={"study_file": str(self.path), "study": self.text,
                                           "job": job.label})
            job = self._typed(job, v) if job.typed else self._namespace(job, v)
            out.append(job)
        self.jobs = out
        return out

    def _namespace(self, job: Job, v: _Values, only=None) -> Job:
        """The subcommand's namespace from the job's values (``only``: of these keys, the
        others at their defaults), as its parser would make it of the same flags."""
        sub = self.subs[job.kind]
        ns = argparse.Namespace(command=job.kind, quiet=False)
        for a in sub._actions:
            if a.dest != argparse.SUPPRESS and a.default is not argparse.SUPPRESS:
                setattr(ns, a.dest, a.default)
        for dest, value in sub._defaults.items():
            setattr(ns, dest, value)
        for name in job.values:
            if only is not None and name not in only:
                continue
            key = v.keys[name]
            setattr(ns, key.action.dest, _action_value(v, name, key))
        ns.invocation = job.invocation
        return job._replace(args=ns)

    def _typed(self, job: Job, v: _Values) -> Job:
        plan, ex, options = _sweep_objects(job.kind, v)
        return job._replace(plan=plan, execution=ex, options=options)

    # -- checking
    def check(self) -> None:
        """No two jobs share an output, and each job's checks (its ``check_only`` path), before
        any job computes."""
        self.check_outputs()
        for job in self.jobs:
            try:
                job.call(check_only=True)
            except ValueError as e:
                if job.typed:  # every key was checked as it was built: what is left is the job's
                    raise _Values(self, job, {}).fail(None, str(e)) from None
                raise self._probe(job, e) from None

    def _probe(self, job: Job, error: ValueError) -> StudyError:
        """The key whose value alone fails ``job``'s check (with the required keys, the others
        at their defaults); the job's header when none does or when the required keys fail."""
        keys = job_keys(self.subs[job.kind])
        v = _Values(self, job, keys)
        required = {k for k, key in keys.items() if _required(key.action)}

        def fails(only) -> str | None:
            try:
                self._namespace(job, v, only=only).call(check_only=True)
            except ValueError as e:
                return str(e)
            return None

        if fails(required) is not None:
            named = sorted(required & set(job.values))
            return v.fail(named[0] if len(named) == 1 else None, str(error))
        for key in job.values:
            if key not in required:
                message = fails(required | {key})
                if message is not None:
                    return v.fail(key, message)
        return v.fail(None, str(error))

    def check_outputs(self) -> None:
        """No two jobs write the same output: the second would replace the first's files.

        A sweep's or a summary's output is its file; a directory is shared by jobs that write
        other files there (a paper, a tuning and maps of other controllers), so the output of a
        job that writes a directory is the directory with what names its files (:data:`_NAMED`).
        """
        seen: dict = {}
        for job in self.jobs:
            out = _output(job)
            if out is None:
                continue
            shown, identity = out
            if identity in seen:
                first = seen[identity]
                table, written = job.sources.get("out", ((job.kind, job.name), None))
                raise self.error(table + ((written,) if written else ()), job.label,
                                 written or "out", f"{shown!r} is also the output of "
                                 f"[{first.label}] (line {self._out_line(first)})")
            seen[identity] = job

    def _out_line(self, job: Job) -> int:
        table, written = job.sources.get("out", ((job.kind, job.name), None))
        return self.line(table + ((written,) if written else ()))

    def run_job(self, job: Job) -> None:
        """Run ``job``; an error it meets while running names the job's line."""
        try:
            return job.call()
        except ValueError as e:
            raise _Values(self, job, {}).fail(None, str(e)) from None


def _required(a: argparse.Action) -> bool:
    if a.option_strings:
        return bool(a.required)
    return a.nargs not in ("?", "*")


def _shown(a: argparse.Action) -> str:
    if a.option_strings:
        return [o for o in a.option_strings if o.startswith("--")][0]
    return cast(str, a.metavar or a.dest)  # no action of these parsers has a tuple metavar


def _action_value(v: _Values, name: str, key: Key):
    """The value the action of ``key`` would store, from the job's value."""
    a, value = key.action, v.job.values[name]

    def typed(text):
        out = a.type(text) if callable(a.type) else text
        if a.choices is not None and out not in a.choices:
            raise ValueError(f"invalid choice {out!r} (choose from "
                             f"{', '.join(repr(c) for c in a.choices)})")
        return out

    if key.kind == "flag":
        given = v.flag(name)
        return given if isinstance(a, argparse._StoreTrueAction) else not given
    if key.kind == "pairs":
        return [f"{k}={t}" for k, t in v.entries(name).items()]
    if key.kind == "list":
        return [v.convert(name, lambda x: typed(_scalar(x)), x) for x in _items(value)]
    if key.kind == "positional" and a.nargs in ("+", "*") or isinstance(a.nargs, int):
        return [v.convert(name, lambda x: typed(_scalar(x)), x) for x in _items(value)]
    return v.convert(name, lambda x: typed(_scalar(x)), value)


# ---------------------------------------------------------------------------------------------
# sweep and map: the library's objects


def _sweep_objects(kind: str, v: _Values):
    """``(plan, execution, options)`` of a ``sweep`` or ``map`` job from its values: each key
    converted on its own by the converters the flags use (``twsbr_jax.study.text``)."""
    ctrl = v.one("controller", resolve_controller)
    path = v.one("reference", CONVERTERS["reference"])
    columns: dict = {}  # result column of a random axis -> (key, entry, spec or None)

    def axis(key, fn, entry=None, column=None):
        """``fn`` of a key's text (of its entry's) -> ``(spec, axis)``; the axis's result column
        (its spec's, else ``column``) noted as the key's."""
        if entry is None:
            out = v.one(key, fn)
        else:
            out = v.convert(key, fn, v.entries(key)[entry], entry=entry)
        if out is None:
            return None
        spec, ax = out
        columns[spec.column if spec is not None else column] = (key, entry, spec)
        return ax

    def spec_axis(keyword, name=None):
        def fn(t):
            value = t if name is None else {name: t}
            (spec, ax), = uncertainty.parse_axes({keyword: value}, reference=path)
            return spec, ax
        return fn

    def plain(conv):
        return lambda t: (None, conv(t))

    params = v.entries("param")
    if "Mp" in params and v.given("mp"):
        raise v.fail("param", "give the body mass once: mp or param Mp, not both", entry="Mp")
    mp = axis("param", plain(CONVERTERS["mp"]), entry="Mp", column="Mp_kg") if "Mp" in params \
        else axis("mp", plain(CONVERTERS["mp"]), column="Mp_kg")
    if mp is None:
        mp = CONVERTERS["mp"]("3")
    space_args = dict(
        mp=mp, disturbance=axis("disturbance", plain(CONVERTERS["disturbance"]),
                                column="disturbance_Nm"),
        disturbance_start=v.one("disturbance-start", CONVERTERS["disturbance_start"]),
        disturbance_duration=v.one("disturbance-duration", CONVERTERS["disturbance_duration"]),
        gain_axes={n: axis("gain", plain(lambda t, n=n: gain_axis(ctrl, n, t)), entry=n, column=n)
                   for n in v.entries("gain")},
        params={f: axis("param", spec_axis("params", f), entry=f) for f in params if f != "Mp"},
        reference=path,
        reference_params={f: axis("reference-param", spec_axis("reference_params", f), entry=f)
                          for f in v.entries("reference-param")},
        **{group: {ch: axis(group.replace("_", "-"), spec_axis(group, ch), entry=ch)
                   for ch in v.entries(group.replace("_", "-"))} for group, _ in GROUPS},
        **{k: axis(k.replace("_", "-"), spec_axis(k))
           for k in ("torque_limit", "slew_limit", "motor_tau", "delay_steps", "theta0",
                     "heading0", "offset_x", "offset_y")})
    gains = v.one("gains", lambda t: gain_set(ctrl, t))
    model = PlantParams()._replace(**v.table("model", model_value))
    samples, seed = v.one("samples", CONVERTERS["samples"]), v.one("seed", CONVERTERS["seed"])
    T, dt = v.one("T", CONVERTERS["T"]), v.one("dt", CONVERTERS["dt"])
    try:
        validate.horizon(T, dt)
    except ValueError as e:  # T and dt together: at T where given, else at dt
        raise v.fail("T" if v.given("T") else "dt" if v.given("dt") else None, str(e)) from None
    sim = SimOptions(T=T, dt=dt, dtype=v.one("dtype", CONVERTERS["dtype"]),
                     plant=v.one("plant", CONVERTERS["plant"]))
    scheduler = v.one("scheduler", lambda t: parse_scheduler(t, None) and t)
    scheduler_file = v.one("scheduler-file", lambda t: parse_scheduler(None, t) and t)
    if scheduler is not None and scheduler_file is not None:
        raise v.fail("scheduler-file", "give scheduler or scheduler-file, not both")
    chunk = v.one("chunk", lambda t: validate.count("chunk", t))
    devices = v.one("devices", lambda t: validate.count("devices", t))
    if scheduler is None and scheduler_file is None:  # the sweep runs here: this machine's
        v.one("devices", lambda t: local_devices(validate.count("devices", t)))
    try:
        space = assemble_space(**space_args)
        ex = Execution(chunk=chunk, devices=devices)
    except ValueError as e:
        raise v.fail(None, str(e)) from None
    output: dict[str, Any] = dict(requirements=_requirements(v, sim.T))
    if "columns" in v.keys:  # a sweep's (a map draws every metric and the stability boundaries)
        output.update(metrics=v.one("columns", lambda t: _sweep.kept_metrics(metric_names("columns", t))),
                      linear=not v.flag("no-linear"))
    plan = _plan(v, ctrl, space, gains, model, samples, seed, sim, columns, output)
    options = dict(out=v.one("out", _out_check(kind)), fresh=v.flag("fresh"), scheduler=scheduler,
                   scheduler_file=scheduler_file)
    if kind == "map":
        options["metric"] = v.one("metric", cli_sweep.check_metric)
        x = v.text("x") if v.given("x") else None
        try:
            cli_sweep.map_axes(plan, x, None)
        except ValueError as e:
            raise v.fail("x", str(e)) from None
        y = v.text("y") if v.given("y") else None
        try:
            cli_sweep.map_axes(plan, x, y)
        except ValueError as e:
            raise v.fail("y", str(e)) from None
        options.update(x=x, y=y)
    return plan, ex, options


def _out_check(kind: str):
    if kind == "sweep":  # a file, or a dataset's directory
        return lambda t: (_sweep.output_form(t, create=False), t)[1]
    return lambda t: (validate.writable_dir(t, create=False), t)[1]


def _requirements(v: _Values, T: float) -> tuple[str, ...]:
    """A sweep job's ``require`` (a text or an array of texts), each checked on its own."""
    if not v.given("require"):
        return ()
    values = v.job.values["require"]
    texts = [v.convert("require", _scalar, t) for t in (values if isinstance(values, list) else [values])]
    for t in texts:
        v.convert("require", lambda x: parse_requirements([x], T), t)
    return tuple(texts)


def _plan(v: _Values, ctrl, space, gains, model, samples, seed, sim, columns: dict, output: dict):
    """The checked plan. A drawn value out of its axis's range is that axis's key's: the draws
    are made again here, column by column; any other error of the plan is the job's. ``output``:
    the plan's ``requirements``, ``metrics`` and ``linear`` (a sweep's and a map's)."""
    try:
        return plan_sweep(ctrl, space, gains=gains, model=model, samples=samples, seed=seed, sim=sim, **output)
    except ValueError as e:
        error = e
    plan = SweepPlan(controller=ctrl, space=space, gains=gains or GainSet("paper"), model=model,
                     samples=samples, seed=seed, sim=sim)
    try:
        p = _sweep.parse_plan(plan)
        table = _sweep.sample_table(p.columns, samples, seed,
                                    replicate=uncertainty.needs_noise_replicates(p.axes))
    except ValueError:
        raise v.fail(None, str(error)) from None
    for column, (key, entry, spec) in columns.items():
        ax = p.columns.get(column)
        if ax is None or not ax.random:
            continue
        drawn = table[column].to_numpy()
        try:
            if spec is not None:
                uncertainty.check_lower(spec, drawn, ax.text())
            elif column == "Mp_kg":
                check_positive("mp", drawn, ax.text())
        except ValueError as e:
            raise v.fail(key, str(e), entry) from None
    raise v.fail(None, str(error))


#: Jobs whose ``--out`` is a file: the same file is the same output whatever the kind.
_FILE_OUTPUTS = ("sweep", "summary")
#: Jobs whose ``--out`` is a directory: the arguments that name the files written there (a map's
#: ``map_CONTROLLER_GAINS_X_Y``, the paper's ``paper_cases[_PLANT]``, a replay's
#: ``STEM_sampleI``; a tuning's names are fixed). Two jobs of a kind with the same values in the
#: same directory replace each other's files.
_NAMED = {"map": ("controller", "gains", "x", "y"), "paper": ("plant",), "tune": (),
          "replay": ("file", "sample")}


def _output(job: Job):
    """``(out as given, identity)`` of what ``job`` writes, or None where it writes nothing."""
    out = job.setting("out")
    if job.kind == "replay" and out is None:  # its default: the directory of FILE
        out = str(pathlib.Path(job.setting("file")).parent)
    if out is None or (job.kind not in _FILE_OUTPUTS and job.kind not in _NAMED):
        return None
    where = pathlib.Path(out).expanduser().resolve()
    if job.kind in _FILE_OUTPUTS:
        return out, ("file", where)
    names = tuple(str(pathlib.Path(job.setting("file")).stem) if k == "file" else job.setting(k)
                  for k in _NAMED[job.kind])
    return out, (job.kind, where, names)


# ---------------------------------------------------------------------------------------------
# --print-study


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k, ensure_ascii=False)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v), ensure_ascii=False)


def print_study(parser: argparse.ArgumentParser, args) -> str:
    """The study file equivalent to a parsed command line ``args``: only the keys given or
    differing from their defaults."""
    kind = args.command
    keys = job_keys(subparsers(parser)[kind])
    body = []
    for name, key in keys.items():
        a = key.action
        value = getattr(args, a.dest, None)
        if value == a.default or value is None or (key.kind in ("pairs", "list") and not value):
            continue
        if key.kind == "pairs":
            d = pairs("--" + name, value)
            body.append(f"{_toml_key(name)} = {{"
                        + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in d.items())
                        + "}")
        else:
            body.append(f"{_toml_key(name)} = {_toml_value(value)}")
    job = getattr(args, "controller", None)
    if not job and getattr(args, "out", None):
        job = pathlib.PurePath(str(args.out)).stem
    job = re.sub(r"[^A-Za-z0-9_-]", "_", str(job or kind))
    return f"[{kind}.{job}]\n" + "".join(line + "\n" for line in body)
