"""The gains as the optimiser sees them: unconstrained ``z``, ``gain = sign * exp(z)``.

Each tuned entry keeps the sign it starts with (an entry that starts at 0 stays 0), so a gain
cannot cross zero, where a loop usually changes character (a stabilising feedback becomes a
destabilising one). The SMC's ``c, eta`` (and optionally ``k_v, k_w, eps``) must start
positive (a mass schedule's, ``smc-scheduled`` or ``pid-scheduled``, tunes both of its sets at
once; its anchors and reading are not tuned); ``sigma`` and the PID's ``n_filter`` are not
tuned. ``lqr-design``'s weights ``q, r`` (the diagonals of ``Q`` and ``R``) must start
positive: ``log q``, ``log r`` are the optimiser's variables, so the weights stay positive and
``K`` stays designed. A user's controller may tune any field of its gains.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

SMC_FIELDS = ("c", "eta", "k_v", "k_w", "eps")
PID_FIELDS = ("kp", "ki", "kd")
LQR_FIELDS = ("K",)
LQR_WEIGHT_FIELDS = ("q", "r")
#: Built-in controllers whose tuned gains must start positive (tuned in log space).
POSITIVE = ("smc", "smc-sign", "lqr-design", "smc-scheduled")
#: Fields that may be tuned, per built-in controller (others: every field of the gains).
TUNABLE: dict[str | None, tuple[str, ...]] = {"smc": SMC_FIELDS, "smc-sign": SMC_FIELDS,
                                              "pid": PID_FIELDS, "lqr": LQR_FIELDS,
                                              "lqr-design": LQR_WEIGHT_FIELDS, "smc-scheduled": SMC_FIELDS,
                                              "pid-scheduled": PID_FIELDS}
#: Fields tuned when none are named.
DEFAULT_FIELDS: dict[str | None, tuple[str, ...]] = {"smc": ("c", "eta"), "smc-sign": ("c", "eta"),
                                                     "pid": PID_FIELDS, "lqr": LQR_FIELDS,
                                                     "lqr-design": LQR_WEIGHT_FIELDS,
                                                     "smc-scheduled": ("c", "eta"), "pid-scheduled": PID_FIELDS}


class Parametrisation(NamedTuple):
    """``gains = to_gains(z)``; ``z`` is a dict of unconstrained arrays, one per tuned field."""

    base: Any  # the initial gains (fields not tuned keep these values)
    fields: tuple  # tuned field names
    signs: dict  # field -> array of +1 / -1 / 0 (0: entry fixed at zero)

    def to_gains(self, z):
        upd = {f: self.signs[f] * jnp.exp(z[f]) for f in self.fields}
        return self.base._replace(**upd)

    def initial_z(self):
        return {f: jnp.log(jnp.where(self.signs[f] != 0, jnp.abs(jnp.asarray(getattr(self.base, f))), 1.0))
                for f in self.fields}


def tunable_fields(builtin: str | None, initial) -> tuple:
    """``builtin``: the built-in controller's name, None for a user's (every field)."""
    return TUNABLE.get(builtin, tuple(initial._fields))


def default_fields(builtin: str | None, initial) -> tuple:
    return DEFAULT_FIELDS.get(builtin, tuple(initial._fields))


def make_parametrisation(builtin: str | None, initial, fields, label: str | None = None) -> Parametrisation:
    """``builtin``: the built-in controller's name (``controllers.builtin_name``), or None for
    a user's controller (``label`` names it in messages)."""
    label = builtin if label is None else label
    allowed = tunable_fields(builtin, initial)
    bad = [f for f in fields if f not in allowed]
    if bad or not fields:
        raise ValueError(f"tuned fields for {label} must be some of {', '.join(allowed)}, "
                         f"got {', '.join(fields) or 'none'}")
    signs = {}
    for f in fields:
        v = np.asarray(getattr(initial, f), dtype=float)
        if builtin in POSITIVE and np.any(v <= 0):
            kind = "LQR weight" if builtin == "lqr-design" else "SMC gain"
            raise ValueError(f"initial {kind} {f} must be positive to be tuned in log space, "
                             f"got {v.tolist()}")
        signs[f] = jnp.asarray(np.sign(v))
    return Parametrisation(initial, tuple(fields), signs)
