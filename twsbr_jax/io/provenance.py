"""Provenance of result files: the complete settings that produced them.

Every result file carries a JSON record (:func:`collect`): the package's, JAX's and jaxlib's
versions, the backend and its devices, the XLA options in force (``XLA_FLAGS``, the package's
options of :mod:`twsbr_jax.runtime.config`), the git commit of the package's source tree when it runs
from a checkout, the invocation (command line or study file, recorded verbatim), the settings
(T, dt, dtype, plant, the gain values used, the scenario, the seed, ...) and, for a sweep, its
plan (``twsbr_jax.study.plan.SweepPlan.to_dict``), from which ``twsbr replay`` recomputes one sample.

Where it goes: a CSV's in a sidecar ``FILE.meta.json`` (the CSV's bytes stay what they were;
the sidecar holds the CSV's SHA-256, so a stale sidecar is told apart), a Parquet's in its schema
metadata under the key ``b"twsbr"``. Figures carry in their PNG metadata only the name of the
data file and sidecar they were drawn from (no time, no commit: their bytes stay reproducible).

:func:`environment` is the part that changes results (versions, backend, XLA options, 64-bit
mode): a resumed sweep checks it against its manifest (``twsbr_jax.io.store.ChunkStore``).
"""

from __future__ import annotations

import datetime
import functools
import hashlib
import json
import logging
import math
import os
import pathlib
import platform
import subprocess

import numpy as np

from twsbr_jax.core import validate
from twsbr_jax.core.version import __version__
from twsbr_jax.io.files import atomic_write
from twsbr_jax.runtime.config import XLA_CPU_BACKEND_OPTIONS, XLA_CPU_FLAGS

log = logging.getLogger(__name__)  # notes; the CLI prints them (cli/messages.py)

#: Version of the record's layout.
FORMAT = 1
#: Parquet schema-metadata key.
PARQUET_KEY = b"twsbr"
#: the provenance file of a sweep dataset (a directory of Parquet part files): Parquet's
#: ``_common_metadata``, the parts' schema with the provenance in its metadata under
#: :data:`PARQUET_KEY` (pyarrow, pandas and dask.dataframe skip names starting with ``_`` or ``.``)
DATASET_METADATA = "_common_metadata"
SIDECAR_SUFFIX = ".meta.json"
_DEVICE_COUNT_FLAG = "xla_force_host_platform_device_count"


def jsonable(x):
    """``x`` as JSON data: NamedTuples as dicts of their fields, arrays as (nested) lists,
    numpy scalars as numbers, non-finite floats as the strings ``"inf"``, ``"-inf"``, ``"nan"``
    (JSON has none). Anything else: ``TypeError``."""
    if isinstance(x, (str, bool)) or x is None:
        return x
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else repr(x)
    if hasattr(x, "_asdict"):
        return {k: jsonable(v) for k, v in x._asdict().items()}
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, pathlib.PurePath):
        return str(x)
    if hasattr(x, "__array__") or isinstance(x, np.ndarray):
        a = np.asarray(x)
        if a.dtype.kind in "biuf":
            return jsonable(a.tolist())
    if isinstance(x, np.dtype) or (isinstance(x, type) and issubclass(x, np.generic)):
        return np.dtype(x).name
    raise TypeError(f"cannot record {type(x).__name__} in the provenance")


def _xla_flags_compared(flags: str) -> str:
    """``XLA_FLAGS`` without the host device count (it shards the samples, it does not change
    what each computes)."""
    return " ".join(f for f in flags.split() if _DEVICE_COUNT_FLAG not in f)


def environment() -> dict:
    """The settings of this process that can change results: versions of twsbr_jax, JAX and
    jaxlib, the backend, 64-bit mode, the XLA options in force. (Starts JAX's backend.)"""
    import jax
    import jaxlib


    return {
        "twsbr_jax": __version__, "jax": jax.__version__, "jaxlib": jaxlib.__version__,
        "backend": jax.default_backend(), "x64": validate.x64_enabled(),
        "xla_flags": _xla_flags_compared(os.environ.get("XLA_FLAGS", "")),
        "twsbr_xla_cpu_tuning": os.environ.get("TWSBR_XLA_CPU_TUNING", "1"),
    }


def _xla_options(flags: str) -> dict:
    """Which of the package's XLA:CPU options (``_config``) ``flags`` holds."""
    return {"backend_options": [o for o in XLA_CPU_BACKEND_OPTIONS if o in flags],
            "flags": [f for f in XLA_CPU_FLAGS if f in flags.split()]}


@functools.lru_cache(maxsize=1)
def git_info() -> dict | None:
    """``{"commit", "dirty"}`` of the git checkout holding this package's source, or None when it
    is not one (an installed package), git is missing or fails. ``dirty``: tracked files under the
    package's directory differ from the commit."""
    pkg = pathlib.Path(__file__).resolve().parents[1]  # the package, not this layer

    def git(*a):
        return subprocess.run(["git", "-C", str(pkg), *a], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()

    try:
        git("ls-files", "--error-unmatch", "__init__.py")  # the source is tracked here
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no", "--", "."))
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return {"commit": commit, "dirty": dirty}


def collect(kind: str, settings: dict, *, invocation: dict | None = None) -> dict:
    """The provenance of a ``kind`` output (``sweep``, ``tune``, ``paper``, ``map``, ``replay``):
    the environment, the host, the git commit, ``invocation`` verbatim and the ``settings`` (a
    sweep's hold its plan, ``settings["plan"]``, from which a replay reruns)."""
    import jax
    import pandas as pd

    flags = os.environ.get("XLA_FLAGS", "")
    devices = jax.local_devices()
    rec = {
        "twsbr_provenance": FORMAT, "kind": kind,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "version": __version__,
        "environment": environment(),
        "xla": {"XLA_FLAGS": flags, "package_options": _xla_options(flags)},
        "host": {"python": platform.python_version(), "numpy": np.__version__,
                 "pandas": pd.__version__, "platform": platform.platform(),
                 "devices": [str(d) for d in devices], "device_count": len(devices),
                 "device_kind": devices[0].device_kind if devices else None},
        "invocation": invocation,
        "settings": jsonable(settings),
    }
    g = git_info()
    if g is not None:
        rec["git"] = g
    return rec


@functools.lru_cache(maxsize=1)
def cpu_model() -> str | None:
    """This machine's CPU model (``model name`` of ``/proc/cpuinfo``, else
    ``platform.processor()``), or None."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Model", "cpu model") and value.strip():
                    return " ".join(value.split())
    except OSError:
        pass
    return platform.processor() or None


def devices_record(devices) -> dict:
    """What ``devices`` are, as the process computing on them sees them (a cluster worker records
    its own, in the task that computes a chunk): JAX platform, device kind and count, the
    devices, the CPU model, the host name and the XLA options in force there."""
    import jax
    import jaxlib

    devices = list(devices)
    return {"platform": devices[0].platform if devices else None,
            "device_kind": devices[0].device_kind if devices else None,
            "device_count": len(devices), "devices": [str(d) for d in devices],
            "cpu": cpu_model(), "hostname": platform.node(),
            "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "x64": validate.x64_enabled(), "xla_flags": os.environ.get("XLA_FLAGS", "")}


def workers_section(records) -> list[dict]:
    """The ``workers`` of a sweep's provenance from the records its tasks returned (one per chunk
    computed in this run: ``{"address", "name", **devices_record}``): one entry per worker and
    set of devices, with the number of chunks it computed, sorted by address and name (not by
    completion order)."""
    merged: dict = {}
    for r in records:
        key = json.dumps(r, sort_keys=True, default=str)
        merged.setdefault(key, [r, 0])[1] += 1
    out = [dict(r, chunks=n) for r, n in merged.values()]
    return sorted(out, key=lambda w: (str(w.get("address")), str(w.get("name")),
                                      json.dumps(w, sort_keys=True, default=str)))


def dumps(rec: dict) -> str:
    return json.dumps(rec, indent=1, sort_keys=True, allow_nan=False) + "\n"


def sidecar_path(path) -> pathlib.Path:
    path = pathlib.Path(path)
    return path.with_name(path.name + SIDECAR_SUFFIX)


def sidecar_bytes(rec: dict, data: bytes, data_name: str) -> bytes:
    """The sidecar of a CSV whose bytes are ``data``: ``rec`` with the file's name and hash."""
    rec = dict(rec, data_file=data_name, data_sha256=hashlib.sha256(data).hexdigest())
    return dumps(rec).encode()


def write_csv(df, path, rec: dict | None, float_format: str) -> None:
    """``df`` to ``path`` as ``DataFrame.to_csv`` writes it (same bytes), with ``rec`` in its
    sidecar; both written atomically (sidecar last, so it always describes the file beside it)."""
    path = pathlib.Path(path)
    data = df.to_csv(index=False, float_format=float_format).encode()
    atomic_write(path, data)
    if rec is not None:
        atomic_write(sidecar_path(path), sidecar_bytes(rec, data, path.name))


def parquet_bytes(df, rec: dict | None) -> bytes:
    """``df`` as Parquet (what ``df.to_parquet(index=False)`` writes), ``rec`` in its schema
    metadata under :data:`PARQUET_KEY`."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    if rec is not None:
        meta = dict(table.schema.metadata or {})
        meta[PARQUET_KEY] = dumps(rec).encode()
        table = table.replace_schema_metadata(meta)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


def png_metadata(data_file) -> dict:
    """PNG text chunks naming the data file a figure is drawn from and its provenance."""
    name = pathlib.Path(data_file).name
    prov = name if name.endswith(".parquet") else sidecar_path(name).name
    return {"twsbr data": name, "twsbr provenance": prov}


def read(path) -> dict:
    """The provenance of ``path``: a CSV's sidecar, a Parquet's schema metadata (a dataset
    directory's: its :data:`DATASET_METADATA`'s), or a ``.meta.json`` itself. ``ValueError``
    when there is none (or the file is missing)."""
    path = pathlib.Path(path)
    if not path.exists():
        raise ValueError(f"{str(path)!r} does not exist")
    if path.is_dir():  # a dataset: its metadata file
        if not (path / DATASET_METADATA).is_file():
            raise ValueError(f"{str(path)!r} has no twsbr provenance (no {DATASET_METADATA}: not a "
                             "finished sweep dataset)")
        path = path / DATASET_METADATA
    if path.name.endswith(SIDECAR_SUFFIX):
        src = path
    elif path.suffix == ".parquet" or path.name == DATASET_METADATA:
        import pyarrow.parquet as pq

        try:
            meta = pq.read_schema(path).metadata or {}
        except Exception as e:  # pyarrow raises its own error types for a damaged file
            raise ValueError(f"{str(path)!r} is not a readable Parquet file: {e}") from None
        if PARQUET_KEY not in meta:
            raise ValueError(f"{str(path)!r} has no twsbr provenance (no {PARQUET_KEY.decode()!r} "
                             "schema metadata)")
        return _loads(meta[PARQUET_KEY], path)
    else:
        src = sidecar_path(path)
        if not src.exists():
            raise ValueError(f"{str(path)!r} has no twsbr provenance (no {src.name})")
    return _loads(src.read_bytes(), src)


def stale(path, rec: dict) -> bool:
    """True when ``rec`` (a CSV's sidecar) records another SHA-256 than the file's bytes: the
    file changed after it was written."""
    path = pathlib.Path(path)
    if path.name.endswith(SIDECAR_SUFFIX):
        path = path.with_name(path.name[: -len(SIDECAR_SUFFIX)])
    want = rec.get("data_sha256")
    if want is None or not path.is_file():
        return False
    return hashlib.sha256(path.read_bytes()).hexdigest() != want


def _loads(data: bytes, src) -> dict:
    try:
        rec = json.loads(data)
    except (json.JSONDecodeError, UnicodeDecodeError):
        rec = None
    if not isinstance(rec, dict) or "twsbr_provenance" not in rec:
        raise ValueError(f"{str(src)!r} is not a twsbr provenance record")
    return rec


def format_text(rec, indent: int = 0) -> str:
    """``key: value`` lines, nested dicts indented, short lists of scalars on one line."""
    lines = []
    pad = "  " * indent
    for k, v in rec.items():
        if isinstance(v, dict) and v:
            lines.append(f"{pad}{k}:")
            lines.append(format_text(v, indent + 1))
        elif isinstance(v, list) and any(isinstance(x, (dict, list)) for x in v) and len(v) > 0 \
                and all(isinstance(x, dict) for x in v):
            lines.append(f"{pad}{k}:")
            for i, x in enumerate(v):
                lines.append(f"{pad}  [{i}]:")
                lines.append(format_text(x, indent + 2))
        else:
            lines.append(f"{pad}{k}: {_scalar(v)}")
    return "\n".join(lines)


def _scalar(v) -> str:
    if isinstance(v, str):
        return v
    if v is None:
        return "-"
    return json.dumps(v)


def environment_diff(old: dict, new: dict) -> list[str]:
    """``["jax '0.0.1' -> '0.10.2'", ...]``: the settings that differ between two environments."""
    return [f"{k} {old.get(k)!r} -> {new.get(k)!r}" for k in sorted(set(old) | set(new))
            if old.get(k) != new.get(k)]


def check_environment(old: dict | None, new: dict, where) -> None:
    """A resumed sweep's environment (from its manifest) against this process's: a setting
    that changes results differing is a ``ValueError`` naming each."""
    if old is None:
        log.info("note: %s was started by an older twsbr that recorded no environment; "
                 "resuming without checking it", where)
        return
    diff = environment_diff(old, new)
    if diff:
        raise ValueError(f"{str(where)!r} holds an unfinished sweep started in another environment "
                         f"({'; '.join(diff)}); rerun it in the original environment, or pass "
                         "--fresh to discard it")
