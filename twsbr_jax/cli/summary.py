"""``twsbr summary``: the Monte-Carlo summary of existing sweep tables (CSV or Parquet)."""

from __future__ import annotations

import sys

from twsbr_jax.core import validate
from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.store import guard_writes, output_lock
from twsbr_jax.study.maps import SUMMARY_METRICS, mc_summary, read_sweep_tables


def register(sub) -> None:
    p = sub.add_parser("summary", help="fall probability (Wilson 95 %% interval) and survivor "
                                       "statistics of sweep tables")
    p.add_argument("files", nargs="+", metavar="FILE", help="sweep tables, .csv or .parquet "
                   "(several are concatenated)")
    p.add_argument("--by", default="controller,gains", metavar="COLUMNS",
                   help="columns to group by, comma-separated (default controller,gains)")
    p.add_argument("--metrics", default=None, metavar="NAMES",
                   help="metrics to summarise, comma-separated (default rms_tracking_error_m,"
                        "max_abs_theta_deg)")
    p.add_argument("--out", default=None, metavar="FILE.csv", help="also write the table here")
    p.set_defaults(func=run)


def _names(flag: str, text: str) -> list[str]:
    names = [c.strip() for c in text.split(",")]
    if not all(names):
        raise ValueError(f"{flag} expects comma-separated column names, got {text!r}")
    if len(set(names)) < len(names):
        raise ValueError(f"{flag} names a column twice: {text!r}")
    return names


def run(args) -> None:
    by = _names("--by", args.by)
    metrics = SUMMARY_METRICS if args.metrics is None else tuple(_names("--metrics", args.metrics))
    out = None
    if args.out is not None:
        out = validate.writable_file(args.out)
        if out.suffix != ".csv":
            raise ValueError(f"output file {str(out)!r} must end in .csv")
    df = read_sweep_tables(args.files, by=by, metrics=metrics)
    summary = mc_summary(df, by=by, ci=True, metrics=metrics)
    print(summary.to_string(index=False))
    if out is not None:
        import hashlib
        import pathlib

        inputs = [{"file": str(f), "sha256": hashlib.sha256(pathlib.Path(f).read_bytes()).hexdigest()}
                  for f in args.files]  # the tables summarised (each with its own provenance)
        rec = _provenance.collect("summary", {"inputs": inputs, "by": by, "metrics": list(metrics),
                                              "interval": "Wilson score, 95 %"},
                                  invocation=getattr(args, "invocation", None))
        with output_lock(out), guard_writes(out):
            _provenance.write_csv(summary, out, rec, "%.6g")
        print(f"twsbr summary: {len(df)} samples in {len(summary)} groups -> {out}",
              file=sys.stderr)
