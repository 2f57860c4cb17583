"""The gains as the optimiser sees them: unconstrained ``z``, ``gain = sign * exp(z)``.

Each tuned entry keeps the sign it starts with (an entry that starts at 0 stays 0), so a gain
cannot cross zero, where a loop usually changes character (a stabilising feedback becomes a
destabilising one). The SMC's ``c, eta`` (and optionally ``k_v, k_w, eps``) must start
positive; ``sigma`` and the PID's ``n_filter`` are not tuned. A user's controller may tune any
field of its gains.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

SMC_FIELDS = ("c", "eta", "k_v", "k_w", "eps")
PID_FIELDS = ("kp", "ki", "kd")
LQR_FIELDS = ("K",)
#: Fields that may be tuned, per built-in controller (others: every field of the gains).
TUNABLE = {"smc": SMC_FIELDS, "smc-sign": SMC_FIELDS, "pid": PID_FIELDS, "lqr": LQR_FIELDS}
#: Fields tuned when none are named.
DEFAULT_FIELDS = {"smc": ("c", "eta"), "smc-sign": ("c", "eta"), "pid": PID_FIELDS,
                  "lqr": LQR_FIELDS}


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


def tunable_fields(controller_name: str, initial) -> tuple:
    return TUNABLE.get(controller_name, tuple(initial._fields))


def default_fields(controller_name: str, initial) -> tuple:
    return DEFAULT_FIELDS.get(controller_name, tuple(initial._fields))


def make_parametrisation(controller_name: str, initial, fields) -> Parametrisation:
    allowed = tunable_fields(controller_name, initial)
    bad = [f for f in fields if f not in allowed]
    if bad or not fields:
        raise ValueError(f"tuned fields for {controller_name} must be some of {', '.join(allowed)}, "
                         f"got {', '.join(fields) or 'none'}")
    signs = {}
    for f in fields:
        v = np.asarray(getattr(initial, f), dtype=float)
        if controller_name.startswith("smc") and np.any(v <= 0):
            raise ValueError(f"initial SMC gain {f} must be positive to be tuned in log space, got {v.tolist()}")
        signs[f] = jnp.asarray(np.sign(v))
    return Parametrisation(initial, tuple(fields), signs)
