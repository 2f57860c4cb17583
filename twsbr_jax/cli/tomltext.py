"""A study file's text: where each table and key was read (``tomllib`` gives no lines), and
its TOML values as the texts of the flags they stand for; and a parsed command line printed as
a study file (``--print-study``)."""

from __future__ import annotations

import json
import pathlib
import re
from typing import Any

from twsbr_jax.cli.common import pairs
from twsbr_jax.cli.options import Commands

_BARE = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|\'[^\']*\')'
_DOTTED = rf"{_BARE}(?:\s*\.\s*{_BARE})*"
_HEADER = re.compile(rf"^\s*\[\s*({_DOTTED})\s*\]\s*(?:#.*)?$")
_ARRAY_HEADER = re.compile(rf"^\s*\[\[\s*({_DOTTED})\s*\]\]")
_KEYLINE = re.compile(rf"^\s*({_DOTTED})\s*=")


def _split_dotted(text: str) -> tuple:
    parts = re.findall(_BARE, text)
    out = []
    for p in parts:
        if p[0] == '"':
            p = json.loads(p)
        elif p[0] == "'":
            p = p[1:-1]
        out.append(p)
    return tuple(out)


def line_index(text: str) -> dict[tuple, int]:
    """``(table path + key path) -> line`` for every header and every ``key =`` line."""
    lines: dict[tuple, int] = {}
    table: tuple = ()
    for i, raw in enumerate(text.splitlines(), start=1):
        m = _HEADER.match(raw) or _ARRAY_HEADER.match(raw)
        if m:
            table = _split_dotted(m.group(1))
            lines.setdefault(table, i)
            continue
        m = _KEYLINE.match(raw)
        if m:
            lines.setdefault(table + _split_dotted(m.group(1)), i)
    return lines




def scalar(value) -> str:
    """A TOML scalar as its flag's text (what the flag would be given)."""
    if isinstance(value, bool):
        raise TypeError("expects a value (a string or a number), not true/false")
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return value
    what = "a table" if isinstance(value, dict) else "an array" if isinstance(value, list) else \
        type(value).__name__
    raise TypeError(f"expects a string or a number, got {what}")


def flag(value) -> bool:
    if not isinstance(value, bool):
        raise TypeError(f"expects true or false, got {value!r}")
    return value


def entries(value) -> list[tuple[str, Any]]:
    """A NAME=VALUE key's entries: a table, or an array of ``"NAME=VALUE"`` strings."""
    if isinstance(value, dict):
        return list(value.items())
    out: list[tuple[str, Any]] = []
    for it in value if isinstance(value, list) else [value]:
        it = scalar(it)
        if "=" not in it:
            raise TypeError(f"expects a table of NAME = VALUE, got {it!r}")
        k, v = (x.strip() for x in it.split("=", 1))
        if k in dict(out):
            raise TypeError(f"{k} is given twice")
        out.append((k, v))
    return out


def items(value) -> list:
    return value if isinstance(value, list) else [value]


# ---------------------------------------------------------------------------------------------
# --print-study


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k, ensure_ascii=False)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v), ensure_ascii=False)


def print_study(commands: Commands, args) -> str:
    """The study file equivalent to a parsed command line ``args``: only the keys given or
    differing from their defaults."""
    kind = args.command
    body = []
    for name, o in commands.declared[kind].keys.items():
        value = getattr(args, o.dest, None)
        if value == o.default or value is None or (o.kind in ("pairs", "list") and not value):
            continue
        if o.kind == "pairs":
            d = pairs("--" + name, value)
            body.append(f"{_toml_key(name)} = {{"
                        + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in d.items())
                        + "}")
        else:
            body.append(f"{_toml_key(name)} = {_toml_value(value)}")
    job = getattr(args, "controller", None)
    if not job and getattr(args, "out", None):
        job = pathlib.PurePath(str(args.out)).stem
    job = re.sub(r"[^A-Za-z0-9_-]", "_", str(job or kind))
    return f"[{kind}.{job}]\n" + "".join(line + "\n" for line in body)
