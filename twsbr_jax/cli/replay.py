"""``twsbr replay FILE --sample I``: recompute one sample of a sweep from its provenance, check
its metrics against the file's row, write its trajectory and figure (``twsbr_jax.study.replay``)."""

from __future__ import annotations

import sys

from twsbr_jax.study.replay import replay


def register(sub) -> None:
    p = sub.add_parser("replay", help="recompute one sample of a sweep output, check it, record it")
    p.add_argument("file", metavar="FILE", help="a sweep's CSV or Parquet output (or its .meta.json)")
    p.add_argument("--sample", required=True, metavar="I", help="the row's sample index")
    p.add_argument("--out", default=None, metavar="DIR", help="output directory (default: FILE's)")
    p.add_argument("--format", default="csv", help="trajectory file: csv (default) or parquet")
    p.add_argument("--decimate", default=None, metavar="N",
                   help="record every N control periods (default: every 0.05 s)")
    p.set_defaults(func=run)


def run(args) -> int:
    r = replay(args.file, args.sample, out=args.out, fmt=args.format, decimate=args.decimate,
               invocation=getattr(args, "invocation", None))
    fell = f"fell at {r.row['fell_at_s']:.6g} s" if bool(r.row["fell"]) else "did not fall"
    names = ", ".join(str(p) for p in r.files)
    if not r.matches:
        sys.stderr.write(f"twsbr: error: sample {r.sample} of {args.file} does NOT reproduce "
                         f"(rtol {r.rtol:g}): {'; '.join(r.mismatches)}; wrote {names}\n")
        return 1
    print(f"twsbr replay: sample {r.sample} reproduced ({fell}): metrics equal to rtol {r.rtol:g} "
          f"(max relative difference {r.max_rel_diff:.3g}; recording program {r.recording_rel_diff:.3g}) "
          f"-> {names}")
    return 0
