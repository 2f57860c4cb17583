"""The worst L-infinity-bounded disturbance of the linearised loop, in closed form
(docs/worst-cases.md, "The worst disturbance of the linear loop").

On the digital loop of ``linear.py`` (upright rest, references held, the one-period map of
docs/model.md §5: the controller's output from the state at ``t_k``, ``u_d`` sampled at ``t_k``
and held through one RK4 step, the controller's state by forward Euler), one period is
``z_{k+1} = A z_k + B d_k`` with ``u_d = d_k`` entering with ``C_theta`` (eq. 6). A scalar output
``y = z[i]`` (one of :data:`OUTPUTS`) at ``t_n = n dt`` (the state after ``n`` periods, the
trajectory's record at ``t_n``) is ``y_n = sum_{k < n} h[n - k] d_k`` with the impulse response
``h[m] = C A^(m-1) B`` (``h[0] = 0``: a step's ``u_d`` first shows in the next state).

For ``|d_k| <= D`` on the window's steps the largest ``y_n`` is ``D sum_k |h[n - k]|``
(``D ||h||_1`` over the window), attained by ``d_k = D sign(h[n - k])``. Restricted to the
piecewise-constant signals of K control points of :class:`~twsbr_jax.model.disturbance.DisturbanceSignal`
(point ``j`` held on the steps ``b_j <= k < b_{j+1}``), ``y_n = sum_j H_j d_j`` with
``H_j = sum_{b_j <= k < b_{j+1}} h[n - k]``, so the worst is ``D sum_j |H_j|`` at
``d_j = D sign(H_j)``: with one point per control period (the default K) the two are the same.

This is the discrete-time loop the engine runs (1 kHz, its delay conventions), not the continuous
idealisation: the engine simulating :attr:`LinfWorstCase.signal` on a loop that is linear in
``u_d`` (the paper plant, ideal hardware, the LQR, references held) reproduces
:attr:`LinfWorstCase.peak` to round-off (``tests/control/test_worst_linf.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.control.base import Controller
from twsbr_jax.control.linear import loop_map
from twsbr_jax.model.disturbance import DisturbanceSignal, breakpoints
from twsbr_jax.model.params import PlantParams

#: The outputs ``y``: the loop's plant states (``z[:6]`` of ``linear.py``) [SI units].
OUTPUTS = ("s", "v", "theta", "theta_dot", "phi", "phi_dot")


class LinfWorstCase(NamedTuple):
    """The worst ``|u_d| <= D`` on a window for the output ``y`` at ``t_end`` (module docstring)."""

    output: str  # y, one of OUTPUTS
    D: float  # the bound on |u_d| [N m]
    t_end: float  # the time at which y is worst [s] (t_n = n dt, the state after n periods)
    l1_norm: float  # sum over the window's steps of |h[n - k]| [units of y per N m]: ||h||_1
    gain: float  # sum_j |H_j|, the worst over K piecewise-constant points (= l1_norm at one per step)
    peak: float  # D * gain: y(t_end) under `signal` [units of y]
    signal: DisturbanceSignal  # the worst waveform: K points D sign(H_j), "constant" (0 where a
    # point acts only from t_end on)
    t: np.ndarray  # the window's steps k dt [s] (the time grid)
    impulse: np.ndarray  # h[n - k] at those steps (0 at steps from n on) [units of y per N m]
    pieces: np.ndarray  # H_j (K,): each point's gain, the gradient of y(t_end) [units of y per N m]

    def margin(self, bound: float) -> float:
        """The disturbance margin ``D* = bound / gain`` [N m] of the bound ``|y(t_end)| <= bound``
        (with ``t_end`` the worst time: of ``always[t0, end] |y| <= bound``): every ``|u_d| <= D``
        in the K-point family meets it for ``D <= D*``, the worst waveform at ``D > D*`` does not."""
        return float(bound) / self.gain if self.gain > 0 else float("inf")


def loop_matrices(controller: Controller, gains, params: PlantParams, model: PlantParams,
                  dt: float, plant: str = "paper") -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the digital loop's period at upright: ``A`` the Jacobian of the one-period
    map (``linear.digital_loop_matrix``), ``B`` its derivative with respect to ``u_d``, a torque
    added to ``C_theta`` (eq. 6), shape ``(6 + n_c,)``."""
    F, z0 = loop_map(controller, gains, params, model, plant, dt)
    w0 = jnp.zeros(2, z0.dtype)
    A, Bw = jax.jacobian(F, argnums=(0, 1))(z0, w0)
    return np.asarray(A, np.float64), np.asarray(Bw[:, 0], np.float64)


def impulse_response(A: np.ndarray, B: np.ndarray, index: int, n: int) -> np.ndarray:
    """``h[0 .. n]``: ``h[0] = 0``, ``h[m] = A^(m-1) B`` at ``index`` (module docstring)."""
    h = np.zeros(n + 1)
    x = np.array(B, np.float64)
    for m in range(1, n + 1):
        h[m] = x[index]
        x = A @ x
    return h


def _partial_sums(h: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``sum_{m = lo}^{hi} h[m]`` elementwise (0 where ``hi < lo``); ``h[0] = 0`` pads below."""
    P = np.concatenate([[0.0], np.cumsum(h)])  # P[m + 1] = sum_{i <= m} h[i]
    lo, hi = np.clip(lo, 0, len(h)), np.clip(hi, -1, len(h) - 1)
    return np.where(hi >= lo, P[hi + 1] - P[np.minimum(lo, hi + 1)], 0.0)


def piece_sums(h: np.ndarray, b: list[int], n: np.ndarray) -> np.ndarray:
    """``H_j(n) = sum_{b_j <= k < min(b_{j+1}, n)} h[n - k]``, shape ``(len(n), K)``."""
    n = np.asarray(n)[:, None]
    a, e = np.asarray(b[:-1])[None, :], np.asarray(b[1:])[None, :]
    # k from a to min(e, n) - 1  <=>  m = n - k from n - min(e, n) + 1 to n - a
    return _partial_sums(h, n - np.minimum(e, n) + 1, n - a)


def worst_linf_disturbance(controller: Controller, gains, params: PlantParams, model: PlantParams,
                           window: tuple[float, float], D: float, *, K: int | None = None,
                           output: str = "theta", t_end: float | None = None,
                           horizon: float | None = None, dt: float = 1e-3,
                           plant: str = "paper") -> LinfWorstCase:
    """The worst disturbance ``|u_d| <= D`` on ``window = (t0, t1)`` [s] for ``output`` on the
    linearised digital loop (module docstring), as K piecewise-constant points (default: one per
    control period, the true L-infinity worst case).

    ``t_end`` [s]: the time at which ``y`` is maximised; None: the worst time in
    ``(t0, horizon]`` (default ``horizon = t1 + 5 s``), i.e. the largest peak of ``y`` any such
    disturbance can cause. Refused with a ``ValueError``: an unknown output, ``D < 0``, a window
    the signal refuses, more points than steps in it, ``t_end`` not after ``t0``."""
    if output not in OUTPUTS:
        raise ValueError(f"worst disturbance: output must be one of {', '.join(OUTPUTS)}, got {output!r}")
    if not D >= 0:
        raise ValueError(f"worst disturbance: need a bound D >= 0, got {D!r}")
    t0, t1 = window
    steps = DisturbanceSignal(t0, t1, np.zeros(1))
    n_window = breakpoints(steps, dt)[-1] - breakpoints(steps, dt)[0]
    K = n_window if K is None else int(K)
    if not 1 <= K <= n_window:
        raise ValueError(f"worst disturbance: need 1 <= K <= {n_window} (the window's steps), got {K}")
    b = breakpoints(DisturbanceSignal(t0, t1, np.zeros(K)), dt)
    last = t1 + 5.0 if horizon is None else horizon
    n_last = int(round((last if t_end is None else t_end) / dt))
    if n_last <= b[0]:
        raise ValueError(f"worst disturbance: the output's time must lie after t0 = {t0:g} s")
    A, B = loop_matrices(controller, gains, params, model, dt, plant)
    h = impulse_response(A, B, OUTPUTS.index(output), n_last)
    ends = np.arange(b[0] + 1, n_last + 1) if t_end is None else np.asarray([n_last])
    H = piece_sums(h, b, ends)
    n = int(ends[np.argmax(np.sum(np.abs(H), axis=1))])
    Hn = piece_sums(h, b, np.asarray([n]))[0]
    ks = np.arange(b[0], b[-1])
    hk = np.where(ks < n, h[np.clip(n - ks, 0, n_last)], 0.0)
    gain = float(np.sum(np.abs(Hn)))
    return LinfWorstCase(output, float(D), n * dt, float(np.sum(np.abs(hk))), gain, D * gain,
                         DisturbanceSignal(t0, t1, D * np.sign(Hn)), ks * dt, hk, Hn)
