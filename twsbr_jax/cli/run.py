"""``twsbr run STUDY.toml``: the jobs of a study file (``twsbr_jax.cli.study``), in file order.

Every job is built and checked before the first one runs; an error names the file, the line,
the job and the key (``STUDY.toml:12: [sweep.lqr] mp: ...``), exit status 2.
"""

from __future__ import annotations

import functools
import sys

from twsbr_jax.cli import study as _study


def register(commands, declared) -> None:
    """``declared``: a function giving the whole command line's subcommands, whose kinds a
    study's jobs are."""
    p = commands.add("run", help="run a study file: jobs [KIND.NAME] of paper, sweep, map, "
                                 "tune, ... in file order (docs/study-files.md)")
    p.parser.add_argument("study", metavar="STUDY.toml", help="the study file")
    p.parser.add_argument("--check", action="store_true",
                          help="only check every job (build and validate it), run none")
    p.parser.set_defaults(func=functools.partial(run, declared=declared))


def run(args, declared) -> None:
    study = _study.Study(args.study, declared())
    jobs = study.build()
    study.check()
    if args.check:
        print(f"twsbr run: {args.study}: {len(jobs)} jobs checked", file=sys.stderr)
        return
    for i, job in enumerate(jobs, start=1):
        print(f"twsbr run: job {i}/{len(jobs)} [{job.label}] ({args.study}:{job.line})",
              file=sys.stderr)
        study.run_job(job)  # a failure to write: one line after the job's own (exit 1)
