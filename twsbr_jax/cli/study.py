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
has its key. Output paths are taken as written, relative to the working directory (as on the
command line), not to the study file's directory.

Every job is translated and parsed, then checked by the library (its ``check_only`` path:
every argument validated, nothing compiled or written), before the first job runs. An error
is one line naming the file, the line, the job and the key:
``STUDY.toml:12: [sweep.lqr] mp: ...``.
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
from typing import Any, NamedTuple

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
    argv: list  # the subcommand's arguments, the kind first
    sources: dict  # key -> (table path, key as written): where its value came from
    args: Any = None  # the parsed namespace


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
# translation


def _scalar(value) -> str:
    """A TOML scalar as its command-line text."""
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


def _argv_of(key: Key, value) -> list[str]:
    flag = "--" + key.name
    if key.kind == "flag":
        if not isinstance(value, bool):
            raise TypeError(f"expects true or false, got {value!r}")
        store_false = isinstance(key.action, argparse._StoreFalseAction)
        return [flag] if value != store_false else []
    if key.kind == "pairs":
        if isinstance(value, dict):
            out = []
            for k, v in value.items():
                out += [flag, f"{k}={_scalar(v)}"]
            return out
        items = value if isinstance(value, list) else [value]
        out = []
        for it in items:
            it = _scalar(it)
            if "=" not in it:
                raise TypeError(f"expects a table of NAME = VALUE, got {it!r}")
            out += [flag, it]
        return out
    if key.kind == "list":
        items = value if isinstance(value, list) else [value]
        out = []
        for it in items:
            out += [flag, _scalar(it)]
        return out
    if key.kind == "positional":
        items = value if isinstance(value, list) else [value]
        return [_scalar(it) for it in items]
    return [flag, _scalar(value)]


class _ParseError(Exception):
    pass


def _raise(message):
    raise _ParseError(message)


def _quiet(parser) -> None:
    """Usage errors of ``parser`` and its subcommands raise :class:`_ParseError`."""
    parser.error = _raise
    for sub in subparsers(parser).values():
        sub.error = _raise


class Study:
    """A study file read, translated and parsed (not yet checked or run)."""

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
        where = f"{self.label}:{self.line(path)}:"
        if key and re.match(rf"{re.escape(key)}\s*:\s*", message):  # "mp: ..." named once
            message = message.split(":", 1)[1].strip()
        what = " ".join(x for x in (f"[{job}]" if job else None, f"{key}:" if key else None) if x)
        return StudyError(f"{where} {what} {message}" if what else f"{where} {message}")

    # -- translation
    def _jobs(self, data: dict) -> list[Job]:
        defaults = data.pop("defaults", {})
        if not isinstance(defaults, dict):
            raise self.error(("defaults",), None, None, "[defaults] must be a table")
        kind_defaults = {k: defaults.pop(k) for k in list(defaults)
                         if k in self.subs and isinstance(defaults[k], dict)}
        used = set()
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
        options, positional = [], []
        for key, (value, table, written) in merged.items():
            try:
                part = _argv_of(keys[key], value)
            except TypeError as e:
                raise self.error(table + (written,), label, written, str(e)) from None
            (positional if keys[key].kind == "positional" else options).extend(part)
        argv = [kind] + options + (["--"] + positional if positional else [])
        sources = {k: (table, written) for k, (_, table, written) in merged.items()}
        line = self.line((kind, name))
        if (kind, name) not in self.lines:
            line = 10**9  # defined by dotted keys only: after the headed jobs
        return Job(kind, name, line, argv, sources)

    # -- parsing and checking
    def parse(self) -> list[Job]:
        """Every job's namespace from the command line's parser (usage errors named)."""
        _quiet(self.parser)
        out = []
        for job in self.jobs:
            try:
                ns = self.parser.parse_args(job.argv)
            except _ParseError as e:
                raise self._mapped(job, str(e)) from None
            ns.invocation = {"study_file": str(self.path), "study": self.text,
                             "job": f"{job.kind}.{job.name}", "argv": list(job.argv)}
            out.append(job._replace(args=ns))
        self.jobs = out
        return out

    def _mapped(self, job: Job, message: str) -> StudyError:
        """``message`` of ``job`` located at the key it names, else at the job's header."""
        label = f"{job.kind}.{job.name}"
        key = _key_of_message(message, job)
        if key is None:
            return self.error((job.kind, job.name), label, None, message)
        table, written = job.sources[key[0]]
        path = table + (written,) + ((key[1],) if key[1] else ())
        return self.error(path, label, written, message)

    def check(self) -> None:
        """Each job's library checks (its ``check_only`` path), before any job computes."""
        self.check_outputs()
        for job in self.jobs:
            fn = job.args.func
            if "check_only" not in inspect.signature(fn).parameters:
                continue  # a subcommand without a check path: its parser's checks only
            try:
                fn(job.args, check_only=True)
            except ValueError as e:
                raise self._mapped(job, str(e)) from None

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
                raise self.error(table + ((written,) if written else ()), f"{job.kind}.{job.name}",
                                 written or "out", f"{shown!r} is also the output of "
                                 f"[{first.kind}.{first.name}] (line {self._out_line(first)})")
            seen[identity] = job

    def _out_line(self, job: Job) -> int:
        table, written = job.sources.get("out", ((job.kind, job.name), None))
        return self.line(table + ((written,) if written else ()))

    def run_job(self, job: Job) -> None:
        try:
            job.args.func(job.args)
        except ValueError as e:
            raise self._mapped(job, str(e)) from None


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
    ns = job.args
    out = getattr(ns, "out", None)
    if job.kind == "replay" and out is None:  # its default: the directory of FILE
        out = str(pathlib.Path(ns.file).parent)
    if out is None or (job.kind not in _FILE_OUTPUTS and job.kind not in _NAMED):
        return None
    where = pathlib.Path(out).expanduser().resolve()
    if job.kind in _FILE_OUTPUTS:
        return out, ("file", where)
    names = tuple(str(pathlib.Path(ns.file).stem) if k == "file" else getattr(ns, k, None)
                  for k in _NAMED[job.kind])
    return out, (job.kind, where, names)


def _words(message: str) -> list[str]:
    return re.findall(r"[A-Za-z_][\w-]*", message)


def _key_of_message(message: str, job: Job):
    """``(key, sub-key or None)`` that an error message is about, among the keys the job set."""
    given = job.sources
    words = _words(message)
    flags = [_norm(f[2:]) for f in re.findall(r"--[\w-]+", message)]
    for f in flags:  # argparse names the flag: "argument --T: ..."
        if f in given:
            return f, None
    if not words:
        return None
    first = _norm(words[0])
    second = words[1] if len(words) > 1 else None
    if first in ("output",) and "out" in given:
        return "out", None
    if len(words) > 1 and _norm(f"{words[0]}-{words[1]}") in given:  # "disturbance start"
        return _norm(f"{words[0]}-{words[1]}"), None
    if first in given:
        return first, (second if second else None)
    if first == "unknown" and second and _norm(second) in given:  # "unknown controller 'x'"
        return _norm(second), None
    if first == "reference" and "reference-param" in given:
        return "reference-param", second
    if first == "model" and "model" in given:
        return "model", second
    # a sub-key of a table key ("R: ...", "unknown parameter X; ...")
    tables = list(given)  # only NAME=VALUE flags have sub-keys (_has_sub)
    for w in words[:8]:
        for k in tables:
            if _has_sub(job, k, w):
                return k, w
    return None


def _has_sub(job: Job, key: str, sub: str) -> bool:
    return any(a == f"--{key}" and "=" in b and b.split("=", 1)[0].strip() == sub
               for a, b in zip(job.argv, job.argv[1:]))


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
    from ._common import pairs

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
