"""A finished tuning on disk as data, read back as data: ``result.npz`` of a multi-start tuning's
``seed-NNN/`` (:mod:`twsbr_jax.tuning.multistart`), which lets a rerun skip it.

The file is a NumPy ``.npz`` read with ``allow_pickle=False``: a JSON header (the digest of the
tuning's plan, the controller's name, the initial set's name, best step, seconds and ``meta``),
the leaves of the tuned and initial gains as arrays (their tree is the plan's initial gains'),
and the history, evaluation and summary tables, their numeric and boolean columns as arrays and
their object columns (strings, and the paper cases' numbers beside ``""``) as JSON lists in the
header. Nothing in it is code: a crafted file can be refused, never executed.
"""

from __future__ import annotations

import io
import json
import pathlib
from typing import Any

import jax
import numpy as np
import pandas as pd

from twsbr_jax.io.files import atomic_write
from twsbr_jax.tuning.loop import TuneResult

#: The file name of a finished tuning in its ``seed-NNN/`` directory.
RESULT_FILE = "result.npz"
#: The format of ``result.npz`` (its header's ``format``).
FORMAT = "twsbr tune result 1"
_TABLES = ("history", "evaluation", "summary")


class DamagedResult(ValueError):
    """A result file that cannot be read back as a tuning (truncated, foreign, of another tree)."""


class NoExactForm(ValueError):
    """A value that the file's data would not carry exactly (a table of other dtypes, ...)."""


def _plain(v):
    """A value of an object column as JSON carries it: str, int, float, bool or None."""
    v = v.item() if isinstance(v, np.generic) else v
    if v is None or isinstance(v, (str, bool, int, float)):
        return v
    raise NoExactForm(f"a {type(v).__name__} in a table")


def _encode_table(name: str, df: pd.DataFrame, arrays: dict) -> dict:
    """The header entry of a table (its columns; string and object columns' dtype and values as
    JSON lists), its
    numeric and boolean columns put in ``arrays``. :class:`NoExactForm` for another index than
    ``0..n-1``, a column name that is not a string, or a column of another dtype."""
    if not (isinstance(df.index, pd.RangeIndex) and df.index.start == 0 and df.index.step == 1):
        raise NoExactForm(f"table {name} has an index of its own")
    columns, objects = [], {}
    for i, (c, col) in enumerate(df.items()):
        if not isinstance(c, str):
            raise NoExactForm(f"table {name} has a column named {c!r}")
        columns.append(c)
        if col.dtype == object or str(col.dtype) == "str":  # (pandas' default for strings)
            objects[str(i)] = [str(col.dtype), [_plain(v) for v in col.tolist()]]
        elif isinstance(col.dtype, np.dtype) and col.dtype.kind in "biuf":
            arrays[f"{name}_{i}"] = col.to_numpy()
        else:
            raise NoExactForm(f"column {c!r} of table {name} is {col.dtype}")
    return {"rows": len(df), "columns": columns, "objects": objects}


def _decode_table(name: str, entry: dict, z) -> pd.DataFrame:
    data = {}
    for i, c in enumerate(entry["columns"]):
        if str(i) in entry["objects"]:
            dtype, values = entry["objects"][str(i)]
            data[c] = pd.Series(values, dtype=dtype if dtype == "str" else object)
        else:
            data[c] = pd.Series(z[f"{name}_{i}"])
    df = pd.DataFrame(data, columns=list(entry["columns"]))
    if len(df) != entry["rows"]:
        raise ValueError(f"table {name} has {len(df)} rows, not {entry['rows']}")
    return df


def result_bytes(result: TuneResult, digest: str, template: Any) -> bytes | None:
    """The ``.npz`` bytes of ``result`` (its provenance left out: it describes written files),
    or None where it would not read back equal: gains of another tree than ``template``, a
    ``meta`` that JSON does not carry (NumPy scalars, ...; its tuples come back as lists, the
    same in the gains file) or a table of other dtypes than numbers, booleans and strings."""
    tree: Any = jax.tree_util.tree_structure(template)
    if (jax.tree_util.tree_structure(result.gains) != tree
            or jax.tree_util.tree_structure(result.initial) != tree):
        return None
    arrays: dict[str, Any] = {}
    try:
        tables = {t: _encode_table(t, getattr(result, t), arrays)
                  for t in _TABLES if getattr(result, t) is not None}
        header = {"format": FORMAT, "digest": digest, "controller": result.controller,
                  "initial_name": result.initial_name, "best_step": result.best_step,
                  "seconds": result.seconds, "meta": result.meta, "tables": tables}
        text = json.dumps(header)
    except (NoExactForm, TypeError, ValueError):
        return None
    if json.dumps(json.loads(text)) != text:
        return None
    arrays["header"] = np.array(text)
    for part in ("gains", "initial"):
        for i, leaf in enumerate(jax.tree_util.tree_leaves(getattr(result, part))):
            arrays[f"{part}_{i}"] = np.asarray(leaf)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def save_result(path: pathlib.Path, result: TuneResult, digest: str, template: Any) -> bool:
    """Write :func:`result_bytes` to ``path`` atomically; False (nothing written) where the
    result has no exact form on disk."""
    data = result_bytes(result, digest, template)
    if data is None:
        return False
    atomic_write(path, data)
    return True


def load_result(path: pathlib.Path, template: Any) -> tuple[str, TuneResult]:
    """``(digest, result)`` of a ``result.npz``, its gains in the tree of ``template``, read as
    data only (no pickle). :class:`DamagedResult` (one line) for a file that is not one."""
    tree: Any = jax.tree_util.tree_structure(template)
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(str(z["header"][()]))
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                raise DamagedResult(f"{str(path)!r} is not a tuning result of this version")
            gains, initial = ([z[f"{part}_{i}"] for i in range(tree.num_leaves)]
                              for part in ("gains", "initial"))
            tables = {t: _decode_table(t, header["tables"][t], z) if t in header["tables"] else None
                      for t in _TABLES}
            result = TuneResult(
                str(header["controller"]), jax.tree_util.tree_unflatten(tree, gains),
                jax.tree_util.tree_unflatten(tree, initial), str(header["initial_name"]),
                int(header["best_step"]), tables["history"], tables["evaluation"],
                tables["summary"], dict(header["meta"]), float(header["seconds"]))
            return str(header["digest"]), result
    except DamagedResult:
        raise
    except Exception as e:  # a truncated zip, a pickle, a missing key, bad Parquet: one line
        raise DamagedResult(f"cannot read {str(path)!r} as a tuning result: "
                            f"{str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__}"
                            ) from None
