"""A synthetic partitioned Parquet sweep dataset, for timing ``twsbr summary DIR/`` and its peak
memory (benchmarks/README.md, "Streaming summaries").

    python benchmarks/stream_dataset.py --rows 1000000 --out /tmp/ds_1e6

writes ``OUT/part-000000.parquet``, ... of ``--part-rows`` rows each with the columns of a sweep
table (sample, seed, controller, gains, Mp_kg, disturbance_Nm, every metric of
``sim.metrics.METRIC_NAMES`` with a boolean ``fell``, stable_linear) and ``OUT/_common_metadata``
with the schema: three controllers, random metrics, a fall share of about 3 %, mass and pulse random (or on a
grid, ``--grid N``). Not simulated.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from twsbr_jax.sim.metrics import METRIC_NAMES


def part(rng, start: int, n: int, grid: int = 0) -> pa.Table:
    ctrl = np.array(["lqr", "smc", "pid"])[rng.integers(0, 3, n)]
    cols = {"sample": np.arange(start, start + n), "seed": np.zeros(n, np.int64),
            "controller": ctrl, "gains": np.where(ctrl == "pid", "search", "paper"),
            "Mp_kg": 10.0 ** rng.uniform(np.log10(0.5), 2, n), "disturbance_Nm": rng.uniform(0, 5, n)}
    if grid:  # a mass x pulse grid instead, sample i in cell i mod grid^2
        cell = cols["sample"] % (grid * grid)
        cols["Mp_kg"] = np.geomspace(0.5, 100, grid)[cell // grid]
        cols["disturbance_Nm"] = np.linspace(0, 5, grid)[cell % grid]
    for m in METRIC_NAMES:
        cols[m] = rng.uniform(size=n) < 0.03 if m == "fell" else rng.lognormal(size=n)
    cols["stable_linear"] = cols["Mp_kg"] < 69.5
    return pa.table(cols)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--part-rows", type=int, default=262_144)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--grid", type=int, default=0, help="mass and pulse on a GRID x GRID grid")
    a = ap.parse_args()
    out = pathlib.Path(a.out)
    out.mkdir(parents=True)
    rng = np.random.default_rng(a.seed)
    schema = None
    for i, start in enumerate(range(0, a.rows, a.part_rows)):
        t = part(rng, start, min(a.part_rows, a.rows - start), a.grid)
        pq.write_table(t, out / f"part-{i:06d}.parquet")
        schema = t.schema
    assert schema is not None
    meta = {"kind": "sweep", "synthetic": True, "rows": a.rows}
    pq.write_metadata(schema.with_metadata({b"twsbr": json.dumps(meta).encode()}),
                      out / "_common_metadata")


if __name__ == "__main__":
    main()
