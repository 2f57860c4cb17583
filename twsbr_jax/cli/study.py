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

The keys are the options each subcommand declares (``twsbr_jax.cli.options``), from which its
command line's parser is made too, so every flag of every subcommand has its key, and a key left
out has its flag's default. Output paths are taken as written, relative to the working
directory (as on the command line), not to the study file's directory.

No command line is made of a study. A job's values (:class:`StudyValues`) go through the same
builder as the subcommand's parsed flags: it makes the library's objects (a
:class:`~twsbr_jax.SweepPlan` and an :class:`~twsbr_jax.Execution`, a
:class:`~twsbr_jax.TunePlan`, a search's options, ...) and the subcommand's runner runs them.

Every job is built, then checked (its runner's ``check_only`` path: nothing compiled or
written), before the first job runs. An error is one line naming the file, the line, the job
and the key: ``STUDY.toml:12: [sweep.lqr] mp: ...``. Which key is found by construction, never
from a message's words: the builder converts each value on its own, so its error is its key's,
at the line it was read from (the job's, or the ``[defaults]`` line it came from). What only
several keys together can fail names the job's ``[KIND.NAME]`` line, unless one key fails alone
(beside the required ones): the job is built again with each key alone to find it
(:meth:`Study._probe`).
Two jobs that would write the same output are refused the same way, at the second one's ``out``
(:meth:`Study.check_outputs`).
"""

from __future__ import annotations

import pathlib
import re
import tomllib
from typing import Any, NamedTuple

from twsbr_jax.cli import tomltext
from twsbr_jax.cli.options import Commands, Declared, Located, Option, Values
from twsbr_jax.cli.tomltext import line_index


class StudyError(Located):
    """A study file's error, its message ``FILE:LINE: [kind.name] key: ...``."""


class JobError(StudyError):
    """An error of a job's keys together (it names the job's line)."""


class Job(NamedTuple):
    kind: str
    name: str
    line: int  # the line of its [kind.name] header
    values: dict  # key -> its TOML value, the defaults' merged in
    sources: dict  # key -> (table path, key as written): where its value came from
    declared: Any = None  # the subcommand: its options, builder and runner
    obj: Any = None  # what its builder made of its values
    invocation: Any = None  # what the outputs' provenance records

    @property
    def label(self) -> str:
        return f"{self.kind}.{self.name}"

    def call(self, check_only: bool = False):
        """Run the job (``check_only``: its checks only, nothing compiled or written)."""
        return self.declared.run(self.obj, invocation=self.invocation, check_only=check_only)


def job_keys(declared: Declared) -> dict[str, Option]:
    """A subcommand's study keys: its declared options but the hidden ones."""
    return declared.keys


def _norm(key: str) -> str:
    return key.replace("_", "-")


class StudyValues(Values):
    """A job's values, each converted on its own: an error is the error of the key it came from
    (and of the entry of a table key), at the line where that key was read. ``only``: these keys
    given, the others at their defaults."""

    def __init__(self, study: Study, job: Job, only: set | None = None):
        self.study, self.job, self.only = study, job, only
        self.options = job_keys(job.declared) if job.declared is not None else {}

    def given(self, key: str) -> bool:
        return key in self.job.values and key in self.options and (self.only is None or key in self.only)

    def fail(self, key: str | None, message: str, entry: str | None = None) -> StudyError:
        """``message`` at ``key`` (its ``entry``), or at the job's header (``key`` None)."""
        if key is None or key not in self.job.sources:
            e = self.study.error((self.job.kind, self.job.name), self.job.label, None, message)
            return JobError(str(e))
        table, written = self.job.sources[key]
        path = table + (written,) + ((entry,) if entry is not None else ())
        return self.study.error(path, self.job.label, written, message)

    def _default(self, key: str):
        o = self.options.get(key)
        return None if o is None else o.default

    def text(self, key: str):
        if not self.given(key):
            return self._default(key)
        return self.convert(key, tomltext.scalar, self.job.values[key])

    def flag(self, key: str) -> bool:
        if not self.given(key):
            return bool(self._default(key))
        return self.convert(key, tomltext.flag, self.job.values[key])

    def entries(self, key: str) -> dict[str, str]:
        if not self.given(key):
            return {}
        return {name: self.convert(key, tomltext.scalar, v, entry=name)
                for name, v in self.convert(key, tomltext.entries, self.job.values[key])}

    def items(self, key: str) -> list[str]:
        if not self.given(key):
            return list(self._default(key) or [])
        return [self.convert(key, tomltext.scalar, x) for x in tomltext.items(self.job.values[key])]


# ---------------------------------------------------------------------------------------------
# the study


class Study:
    """A study file read and its jobs found (:meth:`build` makes them, :meth:`check` checks)."""

    def __init__(self, path, commands: Commands):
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
        self.subs = {k: d for k, d in commands.declared.items() if d.build is not None}  # not run, report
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
        return Job(kind, name, line, values, sources, self.subs[kind])

    # -- building
    def build(self) -> list[Job]:
        """Every job made into its objects by its subcommand's builder, each value checked as
        it is converted (an error names its key)."""
        out = []
        for job in self.jobs:
            keys = job_keys(job.declared)
            v = StudyValues(self, job)
            missing = [k for k, o in keys.items() if o.needed and not v.given(k)]
            if missing:
                raise v.fail(None, "the following arguments are required: "
                             + ", ".join(keys[k].shown for k in missing))
            job = job._replace(invocation={"study_file": str(self.path), "study": self.text,
                                           "job": job.label})
            try:
                job = job._replace(obj=job.declared.build(v))
            except JobError as e:
                raise self._probe(job, e) from None
            except StudyError:
                raise
            except ValueError as e:  # a check of the builder's own (the job's)
                raise self._probe(job, v.fail(None, str(e))) from None
            out.append(job)
        self.jobs = out
        return out

    # -- checking
    def check(self) -> None:
        """No two jobs share an output, and each job's checks (its ``check_only`` path), before
        any job computes."""
        self.check_outputs()
        for job in self.jobs:
            try:
                job.call(check_only=True)
            except StudyError:
                raise
            except ValueError as e:
                raise self._probe(job, StudyValues(self, job).fail(None, str(e))) from None

    def _probe(self, job: Job, error: StudyError) -> StudyError:
        """The error of the key whose value alone fails ``job`` (with the required keys, the
        others at their defaults); ``error`` (the job's) when none does or the required ones do."""
        if not isinstance(error, JobError):
            return error
        keys = job_keys(job.declared)
        required = {k for k, o in keys.items() if o.needed}

        def fails(only) -> StudyError | None:
            v = StudyValues(self, job, only)
            try:
                job._replace(obj=job.declared.build(v)).call(check_only=True)
            except StudyError as e:
                return e
            except ValueError as e:
                return v.fail(None, str(e))
            return None

        if fails(required) is not None:
            named = sorted(required & set(job.values))
            return StudyValues(self, job).fail(named[0], _message(error)) if len(named) == 1 else error
        for key in job.values:
            if key not in required:
                found = fails(required | {key})
                if found is not None:
                    return found if not isinstance(found, JobError) else \
                        StudyValues(self, job).fail(key, _message(found))
        return error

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
            raise StudyValues(self, job).fail(None, str(e)) from None




def _message(error: StudyError) -> str:
    """The message of a job's error, without its ``FILE:LINE: [KIND.NAME]``."""
    return str(error).split("] ", 1)[1]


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
    obj = job.obj
    out = getattr(obj, "out", None)
    if job.kind == "replay" and out is None:  # its default: the directory of FILE
        out = str(pathlib.Path(obj.file).parent)
    if out is None or (job.kind not in _FILE_OUTPUTS and job.kind not in _NAMED):
        return None
    where = pathlib.Path(out).expanduser().resolve()
    if job.kind in _FILE_OUTPUTS:
        return out, ("file", where)
    names = {"map": lambda: (obj.plan.controller.name, obj.plan.gains.name, obj.x, obj.y),
             "paper": lambda: (obj.sim.plant,), "tune": lambda: (),
             "replay": lambda: (pathlib.Path(obj.file).stem, obj.sample)}[job.kind]()
    return out, (job.kind, where, names)
