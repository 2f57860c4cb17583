"""What a sweep will cost before it runs: its number of samples, the driver's memory, the output's
size on disk and, calibrated on this machine, its wall time (``twsbr sweep --dry-run``), and the
refusal of a plan that cannot finish here.

The counts are exact (the product of the grid axes' sizes, times ``samples`` where an axis is
random or sensor noise replicates the points), computed from the plan without building its table.
The sizes are a model of the driver, which generates each chunk's rows from their indices:

* to a partitioned Parquet dataset (``--out DIR/``) the driver holds only the chunks in flight
  (:data:`LOCAL_IN_FLIGHT` in this process, ``max_in_flight`` on an executor), so its memory is
  ``DRIVER_BASE_BYTES`` plus ``DRIVER_BYTES_PER_CELL`` bytes per cell of those chunks, whatever
  the number of samples;
* in memory and to one file (``.csv``, ``.parquet``: assembled at the end) it holds every row:
  ``DRIVER_BYTES_PER_CELL`` bytes per cell of the result (one row per sample, one column per
  axis, metric and linear-stability value), plus ``DRIVER_BASE_BYTES`` for the process (JAX,
  XLA and the compiled programs);
* output: a CSV cell is its ``%.17g`` text (``CSV_BYTES_PER_CELL`` on average), a Parquet cell 8
  bytes before compression; a calibration chunk measures the plan's own, compressed.

The wall time comes from a calibration run: one chunk of the plan's own program (its controller,
hardware settings and horizon) on ``calibration_samples`` samples, compiled first and then timed,
scaled linearly in the number of samples. The model's constants were measured on a 2-core
AMD EPYC (benchmarks/README.md, "Sweep size").
"""

from __future__ import annotations

import os
import shutil
import time
from typing import NamedTuple

import pandas as pd

#: bytes of driver memory per result cell (the table, the chunks' rows and the assembled output,
#: with pandas' overhead): peak RSS of an LQR sweep of 25 columns grew by 952 bytes a sample from
#: 10^5 to 5*10^5 samples (765 to 1,146 MB; benchmarks/README.md, "Sweep size")
DRIVER_BYTES_PER_CELL = 38.0
#: the driver process without any sample (Python, JAX, XLA, the compiled programs): the same fit
DRIVER_BASE_BYTES = 670 * 10**6
#: an average ``%.17g`` float and its separator; the calibration measures the plan's own
CSV_BYTES_PER_CELL = 19.0
PARQUET_BYTES_PER_CELL = 8.0
#: the chunks a dataset's driver holds at once in this process (one computed, one being written)
LOCAL_IN_FLIGHT = 2
#: the share of the available memory and of the free disk a sweep may plan to use
HEADROOM = 0.8


class Estimate(NamedTuple):
    """What a sweep needs (:func:`estimate`); sizes in bytes, times in seconds (``wall_s`` None
    when not calibrated)."""

    samples: int
    columns: int  # result columns per sample
    steps: int  # simulation steps per sample
    driver_bytes: float
    output_bytes: float
    memory_available: int  # this machine's available memory
    disk_free: int | None  # free space where the output goes (None without an output)
    wall_s: float | None
    calibration: dict | None  # {"samples", "wall_s", "csv_bytes_per_cell"} of the timed chunk


def memory_available() -> int:
    """Available memory of this machine (``MemAvailable`` of /proc/meminfo; else the physical
    memory)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _size(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.3g} s"
    if s < 7200:
        return f"{s / 60:.3g} min"
    if s < 2 * 86400:
        return f"{s / 3600:.3g} h"
    return f"{s / 86400:.3g} days"


def describe(est: Estimate) -> str:
    """The estimate as the lines ``--dry-run`` prints."""
    lines = [f"samples: {est.samples:,} ({est.steps:,} steps each, {est.columns} columns)",
             f"driver memory: {_size(est.driver_bytes)} (available: {_size(est.memory_available)})"]
    if est.disk_free is not None:
        lines.append(f"output on disk: {_size(est.output_bytes)} (free: {_size(est.disk_free)})")
    if est.wall_s is not None:
        c = est.calibration or {}
        lines.append(f"wall time: {_duration(est.wall_s)} (calibrated on {c.get('samples')} samples: "
                     f"{c.get('wall_s', 0.0):.3g} s after compiling)")
    return "\n".join(lines)


def check_fits(est: Estimate) -> None:
    """A ``ValueError`` (one line, with the estimate) when the driver would not fit in memory or
    the output not on the disk."""
    if est.driver_bytes > HEADROOM * est.memory_available:
        raise ValueError(
            f"the sweep has {est.samples:,} samples: its driver would need about "
            f"{_size(est.driver_bytes)} of memory, and {_size(est.memory_available)} is available; "
            "sweep fewer samples (split the plan), or see the estimate with --dry-run")
    if est.disk_free is not None and est.output_bytes > HEADROOM * est.disk_free:
        raise ValueError(
            f"the sweep has {est.samples:,} samples: its output would take about "
            f"{_size(est.output_bytes)} on disk, and {_size(est.disk_free)} is free there; "
            "sweep fewer samples or columns (--columns, --no-linear), write Parquet, or see the estimate "
            "with --dry-run")


def size_estimate(samples: int, columns: int, steps: int, out=None, *, form: str | None = None,
                  chunk: int = 1024, in_flight: int | None = None,
                  csv_bytes_per_cell: float = CSV_BYTES_PER_CELL,
                  parquet_bytes_per_cell: float = PARQUET_BYTES_PER_CELL) -> Estimate:
    """The sizes of a sweep of ``samples`` rows of ``columns`` cells to ``out`` (None, ``.csv``,
    ``.parquet`` or a dataset directory, ``form`` ``"dataset"``), uncalibrated. A dataset's
    driver holds the chunks in flight (``in_flight``, default :data:`LOCAL_IN_FLIGHT`, of
    ``chunk`` samples), every other form's every row."""
    cells = float(samples) * columns
    form = form or ("memory" if out is None else "file")
    parquet = form == "dataset" or (out is not None and str(out).endswith(".parquet"))
    per_cell = parquet_bytes_per_cell if parquet else csv_bytes_per_cell
    disk = None
    if out is not None:
        parent = os.path.abspath(out) if form == "dataset" else os.path.dirname(os.path.abspath(out)) or "."
        while not os.path.isdir(parent):
            parent = os.path.dirname(parent)
        disk = shutil.disk_usage(parent).free
    held = (min(samples, chunk * (in_flight or LOCAL_IN_FLIGHT)) * columns if form == "dataset"
            else cells)
    return Estimate(samples, columns, steps, DRIVER_BASE_BYTES + DRIVER_BYTES_PER_CELL * held,
                    cells * per_cell if out is not None else 0.0, memory_available(), disk, None, None)


def calibrate(run_rows, rows: pd.DataFrame, to_csv, to_parquet) -> dict:
    """Time ``run_rows(rows)`` (a chunk of the plan's program) after a first call that compiles
    it; ``to_csv``, ``to_parquet``: the store's formats, to measure the bytes per cell."""
    run_rows(rows)  # compile
    t0 = time.perf_counter()
    done = run_rows(rows)
    wall = time.perf_counter() - t0
    csv = to_csv(done, header=False)
    cells = max(done.size, 1)
    return {"samples": len(rows), "wall_s": wall, "csv_bytes_per_cell": len(csv) / cells,
            "parquet_bytes_per_cell": len(to_parquet(done)) / cells}
