"""``twsbr replay FILE --sample I``: recompute one sample of a sweep from its provenance, check
its metrics against the file's row, write its trajectory and figure (``twsbr_jax.study.replay``)."""

from __future__ import annotations

import dataclasses
import sys

from twsbr_jax.study.replay import replay


def register(commands) -> None:
    p = commands.add("replay", help="recompute one sample of a sweep output, check it, record it")
    p.add("file", metavar="FILE", help="a sweep's CSV or Parquet output (or its .meta.json)")
    p.add("--sample", required=True, metavar="I", help="the row's sample index")
    p.add("--out", default=None, metavar="DIR", help="output directory (default: FILE's)")
    p.add("--format", default="csv", help="trajectory file: csv (default) or parquet")
    p.add("--decimate", default=None, metavar="N",
          help="record every N control periods (default: every 0.05 s)")
    p.job(build, run)


@dataclasses.dataclass(frozen=True)
class ReplayJob:
    """``twsbr replay``: the sweep output, the sample, where and how its trajectory is written
    (texts, checked by :func:`~twsbr_jax.study.replay.replay`)."""

    file: str
    sample: str
    out: str | None = None
    format: str = "csv"
    decimate: str | None = None


def build(v) -> ReplayJob:
    return ReplayJob(v.text("file"), v.text("sample"), v.text("out"), v.text("format"),
                     v.text("decimate"))


def run(job: ReplayJob, *, invocation=None, check_only: bool = False) -> int | None:
    if check_only:  # the file may be written by an earlier job
        return None
    r = replay(job.file, job.sample, out=job.out, fmt=job.format, decimate=job.decimate,
               invocation=invocation)
    fell = f"fell at {r.row['fell_at_s']:.6g} s" if bool(r.row["fell"]) else "did not fall"
    names = ", ".join(str(p) for p in r.files)
    if not r.matches:
        sys.stderr.write(f"twsbr: error: sample {r.sample} of {job.file} does NOT reproduce "
                         f"(rtol {r.rtol:g}): {'; '.join(r.mismatches)}; wrote {names}\n")
        return 1
    print(f"twsbr replay: sample {r.sample} reproduced ({fell}): metrics equal to rtol {r.rtol:g} "
          f"(max relative difference {r.max_rel_diff:.3g}; recording program {r.recording_rel_diff:.3g}) "
          f"-> {names}")
    return 0
