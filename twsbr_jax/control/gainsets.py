"""Named gain sets and the ``--gains FILE.json`` format.

A gains file is ``{"controller": "smc", "name": "tuned", "gains": {"c": [..], "eta": [..]}}``;
keys left out keep Table 2's values, unknown keys, wrong shapes and non-finite values are
errors (``ValueError`` naming the key). ``paper`` is Table 2 for every controller (a
controller's defaults); ``search`` is the PID set of ``experiments/pid_gain_search.py``;
``nominal`` for ``lqr-design`` is its default, Bryson's weights (the weights of the plain LQR's
``nominal`` design).
"""

from __future__ import annotations

import json
import pathlib

import jax.numpy as jnp
import numpy as np

from twsbr_jax.control import Controller, resolve_controller
from twsbr_jax.control.schedule import check as check_schedule
from twsbr_jax.control.schedule import is_schedule

DATA = pathlib.Path(__file__).resolve().parents[1] / "data"  # the package's data folder
BUILTIN = {"pid": {"search": DATA / "pid_search.json"}}
#: Gain-set names that stand for a controller's default gains, besides ``paper``.
DEFAULT_SETS = {"lqr-design": ("nominal",)}
#: The controllers a gains file may name.
FILE_CONTROLLERS = ("lqr", "smc", "pid", "lqr-design", "smc-scheduled", "pid-scheduled")


def _base_name(controller: str | Controller) -> str:
    """The name gains files use: ``smc`` for both SMC switchings (they share their gains)."""
    name = controller.name if isinstance(controller, Controller) else str(controller)
    return "smc" if name in ("smc", "smc-sign") else name


def gains_from_dict(controller: str | Controller, values: dict, source: str = "gains"):
    """The default (Table 2) gains of ``controller`` (or its built-in name) with ``values``
    replacing some fields."""
    return gains_with(resolve_controller(controller), values, source)


def gains_with(ctrl: Controller, values: dict, source: str = "gains"):
    """:func:`gains_from_dict` of a :class:`Controller` (the library's layers pass the object)."""
    controller_name = ctrl.name
    base = ctrl.default_gains()
    fields = base._fields
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {', '.join(unknown)} for {controller_name}; "
                         f"expected some of {', '.join(fields)}")
    out = {}
    for f in fields:
        default = np.asarray(getattr(base, f))
        if f not in values:
            out[f] = jnp.asarray(default)
            continue
        try:
            arr = np.asarray(values[f], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{source}: {f} must be numbers, got {values[f]!r}") from None
        if arr.shape != default.shape:
            raise ValueError(f"{source}: {f} must have shape {list(default.shape)}, got {list(arr.shape)}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{source}: {f} has non-finite values {arr.tolist()}")
        out[f] = jnp.asarray(arr)
    gains = type(base)(**out)
    if is_schedule(gains):
        check_schedule(gains, source)
    return gains


def _read_doc(p: pathlib.Path):
    if not p.is_file():
        raise ValueError(f"gains file {str(p)!r} does not exist")
    try:
        return json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"gains file {str(p)!r} is not valid JSON ({e})") from None


def controller_of_file(path) -> str:
    """The controller a gains file names (``lqr``, ``smc`` or ``pid``)."""
    doc = _read_doc(pathlib.Path(path))
    ctrl = doc.get("controller") if isinstance(doc, dict) else None
    if ctrl not in FILE_CONTROLLERS:
        raise ValueError(f"gains file {str(path)!r} must name its controller "
                         f"({', '.join(FILE_CONTROLLERS[:-1])} or {FILE_CONTROLLERS[-1]})")
    return ctrl


def load_gains(path, controller: str | Controller):
    """``(name, gains)`` from a gains file written by ``twsbr tune`` or by hand."""
    return read_gains(path, resolve_controller(controller))


def read_gains(path, ctrl: Controller):
    """:func:`load_gains` for a :class:`Controller` (the library's layers pass the object)."""
    controller_name = _base_name(ctrl)
    p = pathlib.Path(path)
    doc = _read_doc(p)
    if not isinstance(doc, dict) or not isinstance(doc.get("gains"), dict):
        raise ValueError(f"gains file {str(p)!r} must be an object with a 'gains' object")
    named = doc.get("controller", controller_name)
    if _base_name(str(named)) != _base_name(controller_name):
        raise ValueError(f"gains file {str(p)!r} is for controller {named!r}, not {controller_name!r}")
    name = str(doc.get("name", p.stem))
    return name, gains_with(ctrl, doc["gains"], source=f"gains file {str(p)!r}")


def named_gains(controller: str | Controller, set_name: str = "paper"):
    """A built-in gain set: ``paper`` (Table 2, a user controller's defaults), ``search`` (PID)
    or ``nominal`` (``lqr-design``: its defaults, Bryson's weights)."""
    return builtin_gains(resolve_controller(controller), set_name)


def builtin_gains(ctrl: Controller, set_name: str = "paper"):
    """:func:`named_gains` of a :class:`Controller` (the library's layers pass the object)."""
    if set_name == "paper" or set_name in DEFAULT_SETS.get(_base_name(ctrl), ()):
        return ctrl.default_gains()
    path = BUILTIN.get(_base_name(ctrl), {}).get(set_name)
    if path is None:
        raise ValueError(f"no gain set {set_name!r} for {ctrl.name}")
    return read_gains(path, ctrl)[1]


def gains_to_dict(gains) -> dict:
    return {k: np.asarray(v).tolist() for k, v in gains._asdict().items()}


def save_gains(path, controller: str | Controller, name: str, gains, **meta) -> None:
    doc = {"controller": _base_name(controller), "name": name, **meta,
           "gains": gains_to_dict(gains)}
    text = json.dumps(doc, indent=2, allow_nan=False, default=float)
    pathlib.Path(path).write_text(text + "\n")
