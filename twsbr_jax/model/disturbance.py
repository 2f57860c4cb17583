"""The disturbance torque ``u_d`` as a signal (docs/model.md §5.1): K control points over a
window ``[t0, t1]``, piecewise constant or piecewise linear, zero outside.

A :class:`DisturbanceSignal` is a pytree: its control points ``values`` are its one leaf (one
sample's ``(K,)``, a batch's ``(N, K)``), so a sweep over them reuses one compiled program; the
window ``t0, t1`` and the ``kind`` are static (its structure), as is K (the leaf's shape).

The step grid (the rule of ``tests/hardware_reference.py``, which the engine matches): with
``k0 = round(t0/dt)``,

* ``"constant"``: the breakpoints ``b_j = k0 + round(j (t1 - t0) / (K dt))``, ``j = 0 .. K``;
  point ``j`` holds at the steps ``b_j <= k < b_{j+1}``. K = 1 is the paper's pulse of §5 step 3
  (``t0 = start``, ``t1 = start + duration``) exactly.
* ``"linear"`` (K >= 2): the points sit at ``tau_j = t0 + j (t1 - t0) / (K - 1)``; at the steps
  ``k0 <= k <= round(t1/dt)`` the signal is the linear interpolation at ``t_k = k dt``, clamped
  to the end points.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

KINDS = ("constant", "linear")


def _concrete(values) -> bool:
    return not isinstance(values, jax.core.Tracer)


@jax.tree_util.register_pytree_node_class
class DisturbanceSignal:
    """``u_d(t)`` [N m] from K control points ``values`` over ``[t0, t1]`` [s], ``kind``
    ``"constant"`` or ``"linear"``, zero outside (module docstring). It is added to the pulse of
    :class:`~twsbr_jax.sim.rollout.Scenario` (``Scenario.disturbance_signal``) and enters where
    the pulse does; under a torque limit it is clipped with the control (docs/model.md §12.4).

    Refused with a ``ValueError``: an unknown kind, ``t1 <= t0``, non-finite times, K < 1 (K < 2
    for ``"linear"``), non-finite values. The window against the horizon (inside ``[0, T]``, no
    more control points than steps in the window) is checked by :func:`check_window` when a
    program is built."""

    def __init__(self, t0: float, t1: float, values: Any, kind: str = "constant"):
        if kind not in KINDS:
            raise ValueError(f"disturbance signal: kind must be one of {', '.join(KINDS)}, got {kind!r}")
        t0, t1 = float(t0), float(t1)
        if not (math.isfinite(t0) and math.isfinite(t1)) or t1 <= t0:
            raise ValueError(f"disturbance signal: need finite t0 < t1, got t0={t0!r}, t1={t1!r}")
        if _concrete(values):
            values = np.asarray(values, dtype=np.float64) if not isinstance(values, jax.Array) \
                else values
            if not bool(np.all(np.isfinite(np.asarray(values)))):
                raise ValueError("disturbance signal: the control points must be finite")
        shape = jnp.shape(values)
        K = shape[-1] if shape else 0
        if K < (2 if kind == "linear" else 1):
            raise ValueError(f"disturbance signal: a {kind} signal needs K >= "
                             f"{2 if kind == 'linear' else 1} control points, got {K}")
        self.t0, self.t1, self.values, self.kind = t0, t1, values, kind

    @property
    def K(self) -> int:
        """The number of control points (the last axis of ``values``)."""
        return int(jnp.shape(self.values)[-1])

    def tree_flatten(self):
        return (self.values,), (self.t0, self.t1, self.kind)

    @classmethod
    def tree_unflatten(cls, aux, children):
        obj = object.__new__(cls)  # no checks: the leaves may be tracers or in_axes specs
        obj.t0, obj.t1, obj.kind = aux
        (obj.values,) = children
        return obj

    def __repr__(self) -> str:
        return (f"DisturbanceSignal(t0={self.t0!r}, t1={self.t1!r}, values={self.values!r}, "
                f"kind={self.kind!r})")


def breakpoints(signal: DisturbanceSignal, dt: float) -> list[int]:
    """The steps ``b_0 .. b_K`` of a piecewise-constant signal (module docstring)."""
    K, k0 = signal.K, int(round(signal.t0 / dt))
    return [k0 + int(round(j * (signal.t1 - signal.t0) / (K * dt))) for j in range(K + 1)]


def window_steps(signal: DisturbanceSignal, dt: float) -> tuple[int, int]:
    """``(first, last)``: the first and the last step at which the signal may be non-zero."""
    if signal.kind == "constant":
        b = breakpoints(signal, dt)
        return b[0], b[-1] - 1
    return int(round(signal.t0 / dt)), int(round(signal.t1 / dt))


def check_window(signal: DisturbanceSignal, n_steps: int, dt: float) -> None:
    """A ``ValueError`` (one line) unless the window lies inside the horizon ``[0, n_steps dt]``
    and holds at least as many steps as the signal has control points (so each point acts)."""
    T = n_steps * dt
    if signal.t0 < 0 or signal.t1 > T * (1 + 1e-12):
        raise ValueError(f"disturbance signal: its window [{signal.t0:g}, {signal.t1:g}] s lies "
                         f"outside the horizon [0, {T:g}] s")
    first, last = window_steps(signal, dt)
    if signal.K > last - first + 1:
        raise ValueError(f"disturbance signal: {signal.K} control points but only "
                         f"{max(last - first + 1, 0)} time steps of {dt:g} s in its window")


def signal_at(signal: DisturbanceSignal, k, dt: float, dtype) -> jax.Array:
    """The signal at step ``k`` (an integer scalar; ``signal.values`` one sample's ``(K,)``)."""
    v = signal.values
    K = signal.K
    if signal.kind == "constant":
        b = breakpoints(signal, dt)
        inside = (k >= b[0]) & (k < b[K])
        j = sum(((k >= b[i]).astype(jnp.int32) for i in range(1, K)), jnp.zeros((), jnp.int32))
        return jnp.where(inside, v[j] if K > 1 else v[0], 0.0).astype(dtype)
    k0, k1 = int(round(signal.t0 / dt)), int(round(signal.t1 / dt))
    h = (signal.t1 - signal.t0) / (K - 1)
    x = jnp.clip((k.astype(dtype) * dt - signal.t0) / h, 0.0, K - 1.0)
    j = jnp.minimum(jnp.floor(x).astype(jnp.int32), K - 2)
    w = x - j.astype(dtype)
    a, b1 = v[j], v[j + 1]
    inside = (k >= k0) & (k <= k1)
    return jnp.where(inside, a + w * (b1 - a), 0.0).astype(dtype)
