"""``twsbr info FILE``: the provenance of a result file (``twsbr_jax.io.provenance``)."""

from __future__ import annotations

import json

from twsbr_jax.io.provenance import format_text, read, stale


def register(sub) -> None:
    p = sub.add_parser("info", help="print the provenance of a result file (CSV, Parquet, .meta.json)")
    p.add_argument("file", metavar="FILE", help="a CSV (reads FILE.meta.json), a Parquet or a .meta.json")
    p.add_argument("--json", action="store_true", help="the raw JSON record")
    p.set_defaults(func=run)


def run(args) -> None:
    import sys

    rec = read(args.file)  # ValueError (one line, exit 2) when there is none
    if stale(args.file, rec):
        print(f"twsbr info: note: {rec.get('data_file')} changed after this record was written "
              "(its SHA-256 differs)", file=sys.stderr)
    if args.json:
        print(json.dumps(rec, indent=1, sort_keys=True))
        return
    first = ("kind", "created_utc", "version", "git", "invocation", "data_file", "environment",
             "settings")
    print(format_text({**{k: rec[k] for k in first if k in rec}, **rec}))
