"""The choices of the command line's enumerated options, for ``--help``, read from the library's
own tables so that the help cannot drift from what the library accepts.

The choices are listed in help texts rather than as argparse ``choices=``: the library checks
the values (``twsbr_jax.core.validate`` and the modules it calls) and its error messages are the
command line's (one line ``twsbr: error: ...``, exit status 2).
"""

from __future__ import annotations

from twsbr_jax.control import CONTROLLERS
from twsbr_jax.control.design import LQR_OPTIONS
from twsbr_jax.control.gainsets import BUILTIN, DEFAULT_SETS
from twsbr_jax.core.validate import DTYPES
from twsbr_jax.model.hardware import CHANNELS
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.plant import PLANTS
from twsbr_jax.model.reference import PATHS
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.study.sweep import gain_axis_names
from twsbr_jax.tuning.parametrisation import DEFAULT_FIELDS, TUNABLE


def _join(names, last: str = "or") -> str:
    names = list(names)
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} {last} {names[-1]}"


def controllers(names=None) -> str:
    """``lqr, smc, smc-sign or pid`` (the built-in controllers, or those of ``names``)."""
    return _join(CONTROLLERS if names is None else names)


def dtypes() -> str:
    return _join(DTYPES)


def plants() -> str:
    return _join(PLANTS)


def gain_sets(lqr_designs: bool = True) -> str:
    """The named gain sets by controller: ``paper`` for every one, the built-in files, and the
    LQR designs (``nominal``, ``scheduled``: sweeps and maps, not ``tune --init``)."""
    by = {c: sorted(sets) for c, sets in BUILTIN.items()}
    by.update({c: list(sets) for c, sets in DEFAULT_SETS.items()})
    if lqr_designs:
        by.setdefault("lqr", []).extend(o for o in LQR_OPTIONS if o != "paper")
    per = "; ".join(f"{_join(sets)} for {c}" for c, sets in sorted(by.items()))
    return f"paper (Table 2, every controller); {per}"


def gain_axes() -> str:
    """The sweepable gain names per controller, vector fields as ``c1..c3``."""
    parts = []
    for name in CONTROLLERS:
        if name == "smc-sign":  # the same gains as smc
            continue
        fields: dict[str, int] = {}
        for field, index in gain_axis_names(CONTROLLERS[name]).values():
            fields[field] = 0 if index is None else max(fields.get(field, 0), index + 1)
        items = [f if n == 0 else f"{f}1..{f}{n}" for f, n in fields.items()]
        if name == "lqr":
            items = ["k_scale (a factor on K)"]
        parts.append(f"{'smc, smc-sign' if name == 'smc' else name}: {', '.join(items)}")
    return "; ".join(parts)


def metrics() -> str:
    return ", ".join(m for m in METRIC_NAMES if m != "fell")


def references() -> str:
    return _join(PATHS)


def reference_params() -> str:
    """``figure8: A, B, Omega; circle: radius, Omega; line: speed, heading``."""
    return "; ".join(f"{name} {', '.join(cls._fields)}" for name, cls in PATHS.items())


def channels() -> str:
    return ", ".join(CHANNELS)


def params() -> str:
    return ", ".join(PlantParams._fields)


def tunable_fields() -> str:
    """Fields ``twsbr tune --fields`` takes per controller, the defaults first."""
    out = []
    for c, fields in TUNABLE.items():
        if c == "smc-sign":
            continue
        d = DEFAULT_FIELDS[c]
        rest = [f for f in fields if f not in d]
        out.append(f"{c} {','.join(d)} (default)" + (f", may add {','.join(rest)}" if rest else ""))
    return "; ".join(out)
