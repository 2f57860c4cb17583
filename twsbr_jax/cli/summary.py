"""``twsbr summary``: the Monte-Carlo summary of existing sweep tables (CSV or Parquet files,
or partitioned Parquet dataset directories, which are streamed in bounded memory)."""

from __future__ import annotations

import dataclasses
import hashlib
import pathlib
import sys

import pandas as pd

from twsbr_jax.cli import common
from twsbr_jax.core import validate
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.store import guard_writes, output_lock
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.study.maps import SUMMARY_METRICS, mc_summary, read_sweep_tables
from twsbr_jax.study.sources import open_sources
from twsbr_jax.study.stats import plan_samples
from twsbr_jax.study.summaries import summarise


def register(commands) -> None:
    p = commands.add("summary", help="fall probability (Wilson 95 %% interval) and survivor "
                                       "statistics of sweep tables")
    p.add("files", nargs="+", metavar="FILE|DIR", help="sweep tables, .csv or .parquet "
          "files or partitioned Parquet dataset directories (several are concatenated; "
          "with a directory among them all are streamed in bounded memory)")
    p.add("--by", default="controller,gains", metavar="COLUMNS",
          help="columns to group by, comma-separated (default controller,gains)")
    p.add("--metrics", default=None, metavar="NAMES",
          help="metrics to summarise, comma-separated (default rms_tracking_error_m,"
               "max_abs_theta_deg)")
    p.add("--out", default=None, metavar="FILE.csv", help="also write the table here")
    p.add("--target-width", default=None, metavar="W",
          help="add samples_needed: the samples each group needs for its fall "
               "probability's Wilson 95 %% interval to be at most W wide (e.g. 0.02)")
    p.add("--target-rel-width", default=None, metavar="R",
          help="the same with the width R times the group's fall probability "
               "(e.g. 0.5); with --target-width too, the larger count")
    p.job(build, run)


def _names(flag: str, text: str) -> list[str]:
    names = [c.strip() for c in text.split(",")]
    if not all(names):
        raise ValueError(f"{flag} expects comma-separated column names, got {text!r}")
    if len(set(names)) < len(names):
        raise ValueError(f"{flag} names a column twice: {text!r}")
    return names


def default_metrics(files) -> tuple[str, ...]:
    """The default metrics of tables: those of ``SUMMARY_METRICS`` they all hold, else (a sweep
    with ``--columns``) every metric they all hold but ``fell``."""
    try:
        have = set.intersection(*(set(s.columns) for s in open_sources(files)))
    except ValueError:  # a missing or bad table: the reader says so, in its own words
        return SUMMARY_METRICS
    return (tuple(m for m in SUMMARY_METRICS if m in have)
            or tuple(m for m in METRIC_NAMES if m in have and m != "fell"))


@dataclasses.dataclass(frozen=True)
class SummaryJob:
    """``twsbr summary``: the tables, the grouping, the metrics (None: :func:`default_metrics`
    of the tables, read when it runs), the output and the target widths."""

    files: tuple[str, ...]
    by: tuple[str, ...]
    metrics: tuple[str, ...] | None
    out: str | None = None
    width: float | None = None
    rel: float | None = None


def build(v) -> SummaryJob:
    """The summary's objects from its values (the flags' or a study job's)."""
    by = tuple(v.one("by", lambda t: _names("--by", t)))
    metrics = v.one("metrics", lambda t: tuple(_names("--metrics", t)))
    width, rel = (v.one(key, lambda t, flag=f"--{key}": validate.text_number(flag, t))
                  for key in ("target-width", "target-rel-width"))
    return SummaryJob(tuple(v.items("files")), by, metrics, v.text("out"), width, rel)


def run(job: SummaryJob, *, invocation=None, check_only: bool = False) -> None:
    if check_only:  # the tables may be written by an earlier job
        return
    by, width, rel = list(job.by), job.width, job.rel
    metrics = default_metrics(job.files) if job.metrics is None else job.metrics
    out = None
    if job.out is not None:
        out = validate.writable_file(job.out)
        if out.suffix != ".csv":
            raise ValueError(f"output file {str(out)!r} must end in .csv")
    if width is not None or rel is not None:
        plan_samples(pd.DataFrame({"fall_probability": [0.5]}), width, rel)  # checked first
    files = list(job.files)
    if any(pathlib.Path(f).is_dir() for f in files):  # a dataset: streamed
        from tqdm.auto import tqdm

        with tqdm(desc="rows read (about 3 passes)", unit="row", unit_scale=True,
                  disable=not common.progress()) as bar:
            summary = summarise(files, by=by, ci=True, metrics=metrics,
                                progress=lambda n: bar.update(n - bar.n))
    else:
        summary = mc_summary(read_sweep_tables(files, by=by, metrics=metrics), by=by, ci=True,
                             metrics=metrics)
    if width is not None or rel is not None:
        summary = plan_samples(summary, width, rel)
    print(summary.to_string(index=False))
    if "samples_needed" in summary and (summary["fall_probability"] == 0).any():
        print("twsbr summary: samples_needed where no sample fell: "
              + ("the Wilson upper bound z^2/(n+z^2) at the width (the rule of three says 3/W); "
                 if width is not None else "")
              + ("none for a relative width (<NA>)" if rel is not None else ""),
              file=sys.stderr)
    if out is not None:
        inputs = [_input(f) for f in files]  # the tables summarised (each with its own provenance)
        settings = {"inputs": inputs, "by": by, "metrics": list(metrics),
                    "interval": "Wilson score, 95 %"}
        if "samples_needed" in summary:
            settings["target_width"], settings["target_rel_width"] = width, rel
        rec = _provenance.collect("summary", settings, invocation=invocation)
        with output_lock(out), guard_writes(out):
            _provenance.write_csv(summary, out, rec, "%.6g")
        print(f"twsbr summary: {int(summary['samples'].sum())} samples in {len(summary)} groups -> {out}",
              file=sys.stderr)


def _input(f) -> dict:
    """A summarised table for the provenance: a file and its SHA-256, or a dataset directory, its
    part files and the SHA-256 of their bytes in name order (read in 1 MiB blocks)."""
    p = pathlib.Path(f)
    if not p.is_dir():
        return {"file": str(f), "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}
    h = hashlib.sha256()
    parts = sorted(q for q in p.rglob("*.parquet")
                   if not any(s.startswith(("_", ".")) for s in q.relative_to(p).parts))
    for q in parts:
        with q.open("rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
    return {"dataset": str(f), "parts": len(parts), "sha256": h.hexdigest()}
