"""Real hardware around the controllers (docs/model.md §12): sensors, delay, actuators.

The paper's robot has perfect sensors, no delay and unlimited motor torque. Here what the
controllers see is a measurement (bias, white Gaussian noise and quantisation per channel, §12.2),
their command reaches the motors ``D`` periods late (§12.3), and each wheel's torque is slew-rate
limited, lagged and saturated (§12.4). Every value is a traced leaf of :class:`Hardware`, so a
sweep over any of them never recompiles; the closed loop runs these functions only when the
static ``SimConfig.hardware`` is on (``rollout.py``).
"""

from __future__ import annotations

import math
from typing import Generic, NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.core.trig import kernels
from twsbr_jax.core.types import ArrayLeaf, LeafT
from twsbr_jax.model.plant import RobotState

#: The measured channels, in the order of the noise vector (docs/model.md §12.2), with the unit
#: that names them in result columns (``noise_theta_rad``, ``quantum_s_m``, ...).
CHANNEL_UNITS = {"theta": "rad", "theta_dot": "rad_s", "v": "m_s", "s": "m", "phi": "rad",
                 "phi_dot": "rad_s", "X": "m", "Y": "m"}
CHANNELS = tuple(CHANNEL_UNITS)

#: Folded into a sweep's seed to make the sensor-noise stream (apart from the axes' draws).
NOISE_STREAM = 24158


class Channels(NamedTuple, Generic[LeafT]):
    """One value per measured channel (a standard deviation, a bias or a quantum), in its SI unit."""

    theta: float | LeafT = 0.0  # [rad]
    theta_dot: float | LeafT = 0.0  # [rad/s]
    v: float | LeafT = 0.0  # [m/s]
    s: float | LeafT = 0.0  # [m]
    phi: float | LeafT = 0.0  # [rad]
    phi_dot: float | LeafT = 0.0  # [rad/s]
    X: float | LeafT = 0.0  # [m]
    Y: float | LeafT = 0.0  # [m]


class Hardware(NamedTuple, Generic[LeafT]):
    """Sensors, delay and actuators of one robot; the defaults are the paper's ideal hardware.
    Each value is a float or a ``LeafT``, as in ``PlantParams``."""

    torque_limit: float | LeafT = math.inf  # per-wheel limit C_max on |C_l|, |C_r| [N m]
    slew_limit: float | LeafT = math.inf  # on the rate of each motor torque [N m/s]
    motor_tau: float | LeafT = 0.0  # time constant of each motor's first-order lag [s] (0: none)
    delay_steps: float | LeafT = 0.0  # command delay D [periods], an integer (traced as a float)
    noise: Channels[LeafT] = Channels()  # standard deviation of the white noise per channel
    bias: Channels[LeafT] = Channels()  # constant offset per channel
    quantum: Channels[LeafT] = Channels()  # rounding step per channel (0: none)
    noise_key: ArrayLeaf = np.zeros(2, np.uint32)  # the sample's key K_i (raw uint32 PRNG key)


def noise_keys(seed: int, samples) -> np.ndarray:
    """``K_i = fold_in(fold_in(PRNGKey(seed), NOISE_STREAM), i)`` for each sample index ``i``:
    ``(n, 2)`` uint32, the same whatever chunk or device computes the sample."""
    with jax.ensure_compile_time_eval():  # concrete even while a caller traces (worst.py's gradient)
        base = jax.random.fold_in(jax.random.PRNGKey(seed), NOISE_STREAM)
        idx = jnp.asarray(np.asarray(samples, np.uint32))
        return np.asarray(jax.vmap(lambda i: jax.random.fold_in(base, i))(idx), np.uint32)


_U = np.uint32


def _mix(x):
    """A 32-bit integer hash with good avalanche (Wellons' ``lowbias32``): 7 operations."""
    x = x ^ (x >> 16)
    x = x * _U(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * _U(0x846CA68B)
    return x ^ (x >> 16)


def _c(x: int):
    return _U(x & 0xFFFFFFFF)


# Cephes logf on [sqrt(1/2) - 1, sqrt(2) - 1] (float32)
_LOG32 = (7.0376836292e-2, -1.1514610310e-1, 1.1676998740e-1, -1.2420140846e-1, 1.4249322787e-1,
          -1.6668057665e-1, 2.0000714765e-1, -2.4999993993e-1, 3.3333331174e-1)


def _log32(u):
    """``log(u)`` for float32 ``u > 0`` (normal), in plain arithmetic (Cephes ``logf``, within
    a few ulp): the same bits whatever XLA's vector width, unlike ``jnp.log``, whose scalar and
    vector lowerings differ in the last bits (a batch of one sample would draw other noise)."""
    bits = jax.lax.bitcast_convert_type(u, jnp.int32)
    e = ((bits >> 23) - 126).astype(jnp.float32)
    m = jax.lax.bitcast_convert_type((bits & 0x007FFFFF) | 0x3F000000, jnp.float32)  # [0.5, 1)
    small = m < np.float32(0.70710677)
    e = jnp.where(small, e - 1.0, e)
    x = jnp.where(small, m + m, m) - 1.0
    z = x * x
    p: np.float32 | jax.Array = np.float32(_LOG32[0])  # an array after the first step
    for c in _LOG32[1:]:
        p = p * x + np.float32(c)
    y = x * z * p + np.float32(-2.12194440e-4) * e - 0.5 * z
    return (x + y) + np.float32(0.693359375) * e


def _sincos_turn(m):
    """``(sin, cos)`` of ``2 pi m 2^-24`` for uint32 ``m`` in ``[1, 2^24]``, float32: the
    quadrant comes from the integer itself (``m = 2^22 q + f``, ``|f| <= 2^21``), so the
    reduction is exact and the kernels see ``x = 2 pi f 2^-24`` in ``[-pi/4, pi/4]``, computed
    with one rounding (error below 1e-7 absolute); the fdlibm/Cephes float32 kernels of
    ``_fast.trig`` then add at most ~1 ulp. No float rounding to a quadrant, no conversion."""
    q = (m + _U(1 << 21)) >> 22
    f = (m - (q << 22)).astype(jnp.int32)  # wraps to [-2^21, 2^21)
    x = f.astype(jnp.float32) * np.float32(2.0 * math.pi * 2.0 ** -24)
    sn, cs = kernels(x)
    swap = (q & _U(1)) == _U(1)
    sn, cs = jnp.where(swap, cs, sn), jnp.where(swap, sn, cs)
    return jnp.where((q & _U(2)) == _U(2), -sn, sn), jnp.where(((q + _U(1)) & _U(2)) == _U(2), -cs, cs)


def standard_normals(key, k, channels=CHANNELS) -> dict:
    """Independent N(0, 1) draws for period ``k`` of the sample with key ``key`` (uint32 (2,)),
    float32, one per channel of ``channels`` (docs/model.md §12.2): a counter-based integer hash
    of (key, k, j) gives uniforms in (0, 1] with 24 bits, Box-Muller turns the pair
    (U_2i, U_2i+1) into the normals of channels 2i and 2i+1 (tails end at 5.8 sigma). A
    channel's draw does not depend on which other channels are drawn; the numbers are the same
    in float32 and float64 runs. As statistically sound as a simulation needs and much cheaper
    inside the step than ``jax.random.normal`` (benchmarks/README.md)."""
    if not channels:
        return {}
    base = _mix(key[0] ^ _mix(key[1] + _c(0x9E3779B9) * jnp.asarray(k).astype(_U)))
    pairs = sorted({CHANNELS.index(ch) // 2 for ch in channels})
    # the pairs stacked along a leading axis of per-sample values (the batch axis stays minor
    # under vmap): each stage below is one fused loop over all pairs instead of one per pair
    def bits(js):  # the 24-bit integers M_j = mix(...) >> 8 of U_j = (M_j + 1) 2^-24
        return _mix(jnp.stack([base + _c(0x632BE5AB * (j + 1)) for j in js])) >> 8

    u = (bits([2 * i for i in pairs]).astype(jnp.float32) + 1.0) * np.float32(2.0 ** -24)
    r = jnp.sqrt(np.float32(-2.0) * _log32(u))
    s, c = _sincos_turn(bits([2 * i + 1 for i in pairs]) + _U(1))
    even, odd = r * c, r * s
    out = {}
    for idx, i in enumerate(pairs):
        out[CHANNELS[2 * i]], out[CHANNELS[2 * i + 1]] = even[idx], odd[idx]
    return {ch: out[ch] for ch in channels}


def measure(state: RobotState, hw: Hardware, k, noisy=CHANNELS, quantised=CHANNELS,
            biased=CHANNELS) -> RobotState:
    """The measurement at period ``k`` (docs/model.md §12.2): ``Q(x + b + sigma n_k)`` per
    channel, ``n_k`` from :func:`standard_normals` of the sample's key and ``k``. ``noisy``,
    ``quantised``, ``biased``: the channels that may have noise, a quantum or a bias (static;
    the others' are zero), so a program draws, rounds and adds only what its sweep varies (a
    channel with none of them is the true value itself, which XLA then shares with the truth)."""
    dtype = jnp.result_type(state.theta)
    n = standard_normals(hw.noise_key, k, noisy)
    out = {}
    for ch in CHANNELS:
        y = getattr(state, ch)
        if ch in biased:
            y = y + getattr(hw.bias, ch)
        if ch in n:
            y = y + getattr(hw.noise, ch) * n[ch].astype(dtype)
        if ch in quantised:
            q = getattr(hw.quantum, ch)
            safe_q = jnp.where(q > 0, q, 1.0)
            y = jnp.where(q > 0, safe_q * jnp.round(y / safe_q), y)
        out[ch] = y
    return RobotState(**out)


class MotorState(NamedTuple):
    """What the actuators remember between periods."""

    tau_l: jax.Array  # left motor torque of the last period [N m]
    tau_r: jax.Array  # right motor torque [N m]
    # the commands (C_theta, C_phi) of the last max_delay periods, newest first: one scalar per
    # period and axis (a (max_delay, 2) array would be a strided (n, max_delay, 2) block under
    # vmap, read and shifted with gathers; separate leaves are contiguous vectors)
    past: tuple


def motor_state(max_delay: int, dtype) -> MotorState:
    z = jnp.zeros((), dtype)
    return MotorState(z, z, tuple((z, z) for _ in range(max_delay)))


def delayed(hw: Hardware, m: MotorState, c_theta, c_phi):
    """The command applied this period: the one of ``D`` periods ago (zero before the first)."""
    cap = len(m.past)
    if cap == 0:
        return c_theta, c_phi
    d = cast(jax.Array, hw.delay_steps).astype(jnp.int32)  # a traced leaf in the program
    if cap <= 8:  # a chain of selects vectorises under vmap; a per-sample gather does not
        old_t, old_p = c_theta, c_phi
        for j, (pt, pp) in enumerate(m.past):
            old_t = jnp.where(d == j + 1, pt, old_t)
            old_p = jnp.where(d == j + 1, pp, old_p)
        return old_t, old_p
    past = jnp.stack([jnp.stack(pair) for pair in m.past])
    old = jnp.take(past, jnp.clip(d - 1, 0, cap - 1), axis=0)
    return jnp.where(d > 0, old[0], c_theta), jnp.where(d > 0, old[1], c_phi)


def remember(m: MotorState, c_theta, c_phi) -> tuple:
    """The delay line after this period: this period's command in front."""
    if not m.past:
        return m.past
    return ((c_theta, c_phi),) + m.past[:-1]


def actuate(hw: Hardware, m: MotorState, c_theta, c_phi, u_d, dt, dynamics: bool = True):
    """docs/model.md §12.4: the motors' torques after slew limit and lag, and the wheel torques
    ``(C_l, C_r)`` after the per-wheel limit, the disturbance included. Returns
    ``(tau_l, tau_r, C_l, C_r, saturated)``. ``dynamics`` (static): False when no sample has a
    finite slew limit or a lag, so each motor's torque is its command (the same values)."""

    def motor(cmd, prev):
        if not dynamics:
            return cmd
        step = hw.slew_limit * dt
        cmd = jnp.where(jnp.isinf(hw.slew_limit), cmd, prev + jnp.clip(cmd - prev, -step, step))
        alpha = -jnp.expm1(-dt / jnp.where(hw.motor_tau > 0, hw.motor_tau, 1.0))
        return jnp.where(hw.motor_tau > 0, prev + alpha * (cmd - prev), cmd)

    tau_l = motor(0.5 * c_theta + 0.5 * c_phi, m.tau_l)
    tau_r = motor(0.5 * c_theta - 0.5 * c_phi, m.tau_r)
    pre_l, pre_r = tau_l + 0.5 * u_d, tau_r + 0.5 * u_d
    lim = hw.torque_limit
    saturated = (jnp.abs(pre_l) >= lim) | (jnp.abs(pre_r) >= lim)
    return tau_l, tau_r, jnp.clip(pre_l, -lim, lim), jnp.clip(pre_r, -lim, lim), saturated


def delay_capacity(max_steps: int) -> int:
    """The static delay-line length of a program that must hold ``max_steps``: 0 for none, else
    a power of two of at least 4, so sweeps over different delays (up to 4 periods, 5 to 8, ...)
    share one compiled program."""
    return 0 if max_steps <= 0 else max(4, 1 << (int(max_steps) - 1).bit_length())


def program_settings(hw: Hardware[ArrayLeaf]) -> dict:
    """The ``SimConfig`` fields (``hardware, max_delay, noisy, quantised, motor_dynamics,
    biased``) for concrete (possibly batched) values ``hw``: the hardware model is needed as
    soon as any value differs from the ideal default; only channels with some noise, quantum or
    bias draw, round or add it, and the motors' slew and lag run only when some sample has one."""
    ideal = Hardware()
    leaves = jax.tree_util.tree_leaves(hw._replace(noise_key=ideal.noise_key))
    defaults = jax.tree_util.tree_leaves(ideal)
    needed = any(np.any(np.asarray(x) != np.asarray(d)) for x, d in zip(leaves, defaults))
    if not needed:
        return dict(hardware=False, max_delay=0, noisy=(), quantised=(), motor_dynamics=False,
                    biased=())
    return dict(hardware=True, max_delay=delay_capacity(int(np.max(np.asarray(hw.delay_steps)))),
                noisy=tuple(ch for ch in CHANNELS if np.any(np.asarray(getattr(hw.noise, ch)) != 0)),
                quantised=tuple(ch for ch in CHANNELS
                                if np.any(np.asarray(getattr(hw.quantum, ch)) != 0)),
                motor_dynamics=bool(np.any(np.isfinite(np.asarray(hw.slew_limit)))
                                    or np.any(np.asarray(hw.motor_tau) != 0)),
                biased=tuple(ch for ch in CHANNELS if np.any(np.asarray(getattr(hw.bias, ch)) != 0)))
