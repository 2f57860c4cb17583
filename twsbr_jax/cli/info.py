"""``twsbr info FILE``: the provenance of a result file (``twsbr_jax.io.provenance``)."""

from __future__ import annotations

import dataclasses
import json
import sys

from twsbr_jax.io.provenance import format_text, read, stale


def register(commands) -> None:
    p = commands.add("info", help="print the provenance of a result file (CSV, Parquet, .meta.json)")
    p.add("file", metavar="FILE", help="a CSV (reads FILE.meta.json), a Parquet or a .meta.json")
    p.add("--json", action="store_true", help="the raw JSON record")
    p.job(build, run)


@dataclasses.dataclass(frozen=True)
class InfoJob:
    """``twsbr info``: the result file, and whether its raw JSON record is printed."""

    file: str
    json: bool = False


def build(v) -> InfoJob:
    return InfoJob(v.text("file"), v.flag("json"))


def run(job: InfoJob, *, invocation=None, check_only: bool = False) -> None:
    if check_only:  # the file may be written by an earlier job
        return
    rec = read(job.file)  # ValueError (one line, exit 2) when there is none
    if stale(job.file, rec):
        print(f"twsbr info: note: {rec.get('data_file')} changed after this record was written "
              "(its SHA-256 differs)", file=sys.stderr)
    if job.json:
        print(json.dumps(rec, indent=1, sort_keys=True))
        return
    first = ("kind", "created_utc", "version", "git", "invocation", "data_file", "environment",
             "settings")
    print(format_text({**{k: rec[k] for k in first if k in rec}, **rec}))
