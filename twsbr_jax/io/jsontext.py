"""The package's indented JSON text, fast for long arrays.

``json.dumps(obj, indent=1, sort_keys=True)`` is the layout of every sidecar and manifest the
package writes; with an ``indent`` the standard library encodes in Python, item by item, at a few
microseconds a number. A sweep's plan holds its reference path, and a waypoint path of 2x10^5
knots is 1.8x10^6 numbers (its spline coefficients): 8 s for each file that records it.
:func:`dumps` writes the same bytes as ``json.dumps(obj, indent=1, sort_keys=True,
allow_nan=...)``, each list of numbers joined at once (``float.__repr__``, as ``json`` writes a
float); tests/io/test_jsontext.py compares the two on every record under ``results/`` and on
generated ones.
"""

from __future__ import annotations

import itertools
import json
import math
from json.encoder import encode_basestring_ascii as _string

_INDENT = " "


def dumps(obj, *, allow_nan: bool = True) -> str:
    """``json.dumps(obj, indent=1, sort_keys=True, allow_nan=allow_nan)``, byte for byte (a
    value it cannot write, a dict with other keys than strings: the standard encoder's own
    answer, from calling it)."""
    try:
        return _encode(obj, 0, allow_nan)
    except _Unusual:
        return json.dumps(obj, indent=1, sort_keys=True, allow_nan=allow_nan)


class _Unusual(Exception):
    """A value the standard encoder treats specially (left to it)."""


def _float(x: float, allow_nan: bool) -> str:
    if math.isfinite(x):
        return float.__repr__(x)
    if not allow_nan:
        raise _Unusual
    return "NaN" if x != x else ("Infinity" if x > 0 else "-Infinity")


def _number_list(items) -> list[str] | None:
    """The texts of a list of plain floats (finite) or of plain ints (not bools), or None if it
    holds others (``set(map(type, ...))``: one pass in C, not a test an item)."""
    kinds = set(map(type, items))
    if kinds == {float} and all(map(math.isfinite, items)):
        return list(map(float.__repr__, items))
    if kinds == {int}:
        return list(map(int.__repr__, items))
    return None


def _rows_of_numbers(items, level: int) -> list[str] | None:
    """The texts of a list of non-empty lists of plain numbers (a matrix: a path's spline
    coefficients, one row a segment) at ``level``, checked in one pass, or None."""
    if set(map(type, items)) != {list} or not all(items):
        return None
    texts = _number_list(list(itertools.chain.from_iterable(items)))
    if texts is None:
        return None
    inner = "\n" + _INDENT * (level + 1)
    outer = "\n" + _INDENT * level
    sep = "," + inner
    each = iter(texts)
    return ["[" + inner + sep.join(itertools.islice(each, len(row))) + outer + "]" for row in items]


def _encode(o, level: int, allow_nan: bool) -> str:
    if isinstance(o, str):
        return _string(o)
    if o is None:
        return "null"
    if o is True:
        return "true"
    if o is False:
        return "false"
    if type(o) is int:
        return int.__repr__(o)
    if type(o) is float:
        return _float(o, allow_nan)
    inner = "\n" + _INDENT * (level + 1)
    outer = "\n" + _INDENT * level
    if isinstance(o, (list, tuple)) and type(o) in (list, tuple):
        if not o:
            return "[]"
        texts = _number_list(o)
        if texts is None:
            texts = _rows_of_numbers(o, level + 1)
        if texts is None:
            texts = [_encode(v, level + 1, allow_nan) for v in o]
        return "[" + inner + ("," + inner).join(texts) + outer + "]"
    if type(o) is dict:
        if not o:
            return "{}"
        if not all(type(k) is str for k in o):
            raise _Unusual
        return "{" + inner + ("," + inner).join(
            _string(k) + ": " + _encode(v, level + 1, allow_nan) for k, v in sorted(o.items())) + outer + "}"
    raise _Unusual  # subclasses, numpy scalars, objects: as the standard encoder answers
