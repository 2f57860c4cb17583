"""An independent NumPy float64 reference of the closed loop with the hardware and uncertainty
model (docs/model.md §5, §8, §12), used by ``tests/model/test_hardware.py`` and
``tests/model/test_reference_gains.py`` to check the engine.

Written from ``docs/model.md`` alone, without importing ``twsbr_jax``. The one thing taken from
JAX is the sample's noise key, because §12.2 defines it by ``jax.random``:
``K_i = fold_in(fold_in(PRNGKey(seed), 24158), i)``; the draws ``n_k`` are §12.2's
counter-based hash and float32 Box-Muller, written here in NumPy. The PID's ``search`` set is
read from its JSON file (``twsbr_jax/data/pid_search.json``, data, not code; §6.3 names it but
prints no numbers).

What it simulates (a Python loop over the periods, NumPy arrays over a small batch of samples):

* controllers, each with any gains, per sample if wanted (``gains=``, :func:`gains_of`):
  the LQR ``[C_theta, C_phi] = -K e`` with any ``2 x 6`` ``K`` (§6.1; Table 2's by default), or
  ``K`` designed from the weights ``q, r`` of an ``lqr-design`` gains file (:func:`lqr_from_weights`:
  this module's own CARE, SciPy's ``solve_continuous_are``, on eq. 5 at Table 1); the
  SMC with any ``c, eta`` (3 each), ``k_v, k_w, eps, sigma`` (§6.2; ``tanh(s / eps)``), whose
  internal model is eq. 7 at the ``model`` parameters (Table 1, ``Mp = 3 kg``, unless told
  otherwise); the PID of §6.3 with any ``kp, ki, kd`` (3 each) and filter ``n_filter`` (Table
  2's, or :func:`pid_search_gains`), its tilt and heading integrals and three filter states
  advanced by forward Euler (§5 step 5) and part of the fall/divergence check (§5);
* plant: eq. 5 with eq. 7's coefficients from each sample's own ``R, L, d, g, Mp, Mw``, one
  classical RK4 step per period computed stage by stage (not the engine's closed form), inputs
  held;
* reference: the figure-eight of §3 with analytic velocity and acceleration; kinematic law
  eq. 9 and its exact time derivative by the chain rule written out by hand (§4), both on the
  *measured* ``X, Y, phi, v, phi'`` (§12.2);
* §12: per-sample parameters; initial tilt, heading error and tracked-point offset (§12.1);
  sensor bias, white noise and quantisation on the 8 channels (§12.2); a delay of ``D`` periods
  through a buffer, zero before the first command (§12.3); per-wheel slew limit, first-order lag,
  and torque limit with the disturbance included (§12.4);
* the disturbance ``u_d``: the paper's pulse (§5 step 3: amplitude, start, duration), or any
  signal ``ud=`` (the engine's ``tj.DisturbanceSignal``, docs/model.md §5.1): a callable ``u(t)`` sampled at
  ``t_k = k dt``, or control points, :class:`PiecewiseConstant` / :class:`PiecewiseLinear` over
  ``[t0, t1]`` with K points (per sample if wanted), zero outside. Their timing is on step
  indices like the pulse's (see the classes), so the K = 1 piecewise-constant signal over
  ``[start, start + duration]`` *is* the pulse, bit for bit;
* a batch of many points over a few realisations (a box's corners, each on samples ``0 .. R-1``)
  computes each distinct noise key's draws once (:func:`noise_rows`), and the delay keeps only the
  last ``max(D) + 1`` commands, so a batch of thousands of samples over 10 s fits in memory;
* metrics of §8 plus ``saturated_fraction`` (§12.4); the fall at ``|theta| > theta_fall`` or on a
  non-finite / out-of-bound step (§5), after which the sample is frozen and nothing accumulates.

``hardware=False`` runs the plain loop of §5 (``C_theta + u_d`` straight into the plant), the
path of the engine without any §12.2-12.4 option.

Where ``docs/model.md`` was silent and the engine's code was read (doc gaps):

* the PID filter's start ``x_f(0) = e(0)`` (§6.3) is the error of the first *measurement*
  (with §12.2's bias, noise of period 0 and quantisation), not of the true state: read from
  ``sim/rollout.py`` (``initial_carry`` measures ``state0`` at ``k = 0``);
* the gains' field names and shapes (``K``; ``c, eta, k_v, k_w, eps, sigma``; ``kp, ki, kd,
  n_filter``) are the engine's ``LQRGains``/``SMCGains``/``PIDGains`` (``control/*.py``); §6
  gives the symbols, not the names, and not that ``N`` is a gain;
* the timing of a signal's control points on the step grid is this module's choice: issue 34
  has not fixed it and the engine has no signal axes yet.
"""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import scipy.linalg

# --- docs/model.md §1 (Table 1) --------------------------------------------------------------
NOMINAL = {"R": 0.1, "L": 0.3, "d": 0.45, "g": 9.8, "Mp": 3.0, "Mw": 0.5}
# --- §3 reference, §4 kinematic controller (Table 2) -----------------------------------------
REF_A, REF_B, REF_W = 2.0, 1.0, 2.0 * math.pi / 75.0
KIN = {"kx": 4.0, "ky": 4.0, "lx": 0.025, "ly": 0.025, "a": 0.45}
# --- §6 controllers (Table 2 and the project's choices) --------------------------------------
LQR_K = np.array([[-27.0, -51.0, -334.0, -23.0, 0.0, 0.0],
                  [0.0, 0.0, 0.0, 0.0, 10.0, 1.0]])
SMC_GAINS = {"c": (1.0, 10.0, 5.0), "eta": (3.5, 11.0, 1.0), "k_v": 50.0, "k_w": 1.0,
             "eps": 1.0, "sigma": 1.0}
#: §6.3: Table 2's PID, every loop Kp = -2, Ki = -4, Kd = -4, and the filter N = 100 1/s
PID_GAINS = {"kp": (-2.0, -2.0, -2.0), "ki": (-4.0, -4.0, -4.0), "kd": (-4.0, -4.0, -4.0),
             "n_filter": 100.0}
#: the PID ``search`` set's file (§6.3: "stored in twsbr_jax/data/pid_search.json")
PID_SEARCH_FILE = pathlib.Path(__file__).resolve().parents[1] / "twsbr_jax" / "data" / "pid_search.json"
#: each controller's gain fields and the shape of one sample's value
GAIN_SHAPES = {
    "lqr": {"K": (2, 6)},
    "smc": {"c": (3,), "eta": (3,), "k_v": (), "k_w": (), "eps": (), "sigma": ()},
    "pid": {"kp": (3,), "ki": (3,), "kd": (3,), "n_filter": ()},
}
DEFAULT_GAINS = {"lqr": {"K": LQR_K}, "smc": SMC_GAINS, "pid": PID_GAINS}
#: §6.4: a schedule of the SMC or the PID holds two sets of its fields (rows), their anchor masses
#: and the mass reading's factor; its default is the controller's own at both anchors (10, 20 kg)
for _inner in ("smc", "pid"):
    GAIN_SHAPES[f"{_inner}-scheduled"] = {"anchors": (2,), **{k: (2, *v) for k, v in GAIN_SHAPES[_inner].items()},
                                         "reading": ()}
    DEFAULT_GAINS[f"{_inner}-scheduled"] = dict(
        {k: np.stack([np.asarray(v, float)] * 2) for k, v in DEFAULT_GAINS[_inner].items()},
        anchors=(10.0, 20.0), reading=1.0)
# --- §12.2 sensor channels, in the order of the noise vector, and their column units ---------
CHANNELS = ("theta", "theta_dot", "v", "s", "phi", "phi_dot", "X", "Y")
UNITS = {"theta": "rad", "theta_dot": "rad_s", "v": "m_s", "s": "m", "phi": "rad",
         "phi_dot": "rad_s", "X": "m", "Y": "m"}
NOISE_SALT = 24158

#: the metric columns this reference computes (§8 and §12.4)
METRICS = ("rms_tracking_error_m", "max_abs_theta_deg", "fell", "fell_at_s", "iae_m_s",
           "ise_m2_s", "rms_torque_Nm", "peak_torque_Nm", "rms_c_theta_Nm", "peak_c_theta_Nm",
           "chattering_Nm_per_s", "final_tracking_error_m", "alive_s", "saturated_fraction")

#: sweep column of each per-sample parameter (the API of ``tj.sweep``)
PARAM_COLUMNS = {"R": "R_m", "L": "L_m", "d": "d_m", "g": "g_m_s2", "Mp": "Mp_kg", "Mw": "Mw_kg"}


def channel_column(kind: str, ch: str) -> str:
    """``noise_theta_dot_rad_s`` etc. (``kind`` in noise, bias, quantum)."""
    return f"{kind}_{ch}_{UNITS[ch]}"


def coefficients(R, L, d, g, Mp, Mw):
    """Eq. 7 with its auxiliary Q and P (docs/model.md §2): (A23, A43, B2, B4, B6)."""
    Q = Mp * (Mp + 6.0 * Mw) * d / (3.0 * (Mp + 1.5 * Mw) * R)
    P = 1.0 / d + Mp / (Mp + 1.5 * Mw)
    A23 = g * (1.0 - 4.0 * d * Mp / (3.0 * Q))
    A43 = g * Mp / Q
    B2 = 4.0 * d * P / (3.0 * Q) - 1.0 / (Mp * d)
    B4 = -P / Q
    B6 = 6.0 / ((9.0 * Mw + Mp) * R * L)
    return A23, A43, B2, B4, B6


def reference_point(t):
    """Figure-eight at ``t``: position, velocity, acceleration (analytic)."""
    w, w2 = REF_W, 2.0 * REF_W
    s1, c1, s2, c2 = math.sin(w * t), math.cos(w * t), math.sin(w2 * t), math.cos(w2 * t)
    return (REF_A * s1, REF_B * s2, REF_A * w * c1, REF_B * w2 * c2,
            -REF_A * w * w * s1, -REF_B * w2 * w2 * s2)


def noise_key(seed, i):
    """``K_i = (K0, K1)``: ``fold_in(fold_in(PRNGKey(seed), 24158), i)`` as two uint32 words
    (§12.2). The one thing taken from JAX."""
    import jax

    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(int(seed)), NOISE_SALT), int(i))
    return np.asarray(jax.random.key_data(key), dtype=np.uint32).reshape(2)


def _mix(x):
    """§12.2's 32-bit hash on uint32 arrays (wrapping arithmetic)."""
    x = x ^ (x >> np.uint32(16))
    x = x * np.uint32(0x7FEB352D)
    x = x ^ (x >> np.uint32(15))
    x = x * np.uint32(0x846CA68B)
    return x ^ (x >> np.uint32(16))


def _f32(x):
    return np.asarray(x, dtype=np.float64).astype(np.float32)


def hash_normals(key, n_steps):
    """``(n_steps, 8)`` float32 standard normals of §12.2 for one sample's key ``(K0, K1)``:
    ``base = mix(K0 ^ mix(K1 + 0x9E3779B9 k))``, ``U_j = ((mix(base + 0x632BE5AB (j + 1)) >> 8)
    + 1) 2^-24``, Box-Muller on the pairs ``(U_2i, U_2i+1)`` in float32. Each float32 operation
    is rounded correctly here (evaluated in float64, which holds the products of two float32
    exactly, and rounded once) and the angle ``2 pi U`` is not rounded to float32 at all (the
    engine reduces it exactly from the integer), so this differs from any float32 libm only by
    that libm's error in ``log``, ``sin`` and ``cos`` (a few float32 ulps)."""
    K0, K1 = np.uint32(key[0]), np.uint32(key[1])
    k = np.arange(n_steps, dtype=np.uint32)
    with np.errstate(over="ignore"):
        base = _mix(K0 ^ _mix(K1 + np.uint32(0x9E3779B9) * k))
        U = [((_mix(base + np.uint32(0x632BE5AB) * np.uint32(j + 1)) >> np.uint32(8))
              .astype(np.float64) + 1.0) * 2.0 ** -24 for j in range(8)]  # exact in float32
    out = np.empty((n_steps, 8), dtype=np.float32)
    for i in range(4):
        r = _f32(np.sqrt(np.float64(_f32(-2.0 * np.float64(_f32(np.log(U[2 * i])))))))
        ang = 2.0 * math.pi * U[2 * i + 1]  # the angle itself, unrounded (§12.2)
        out[:, 2 * i] = _f32(np.float64(r) * np.float64(_f32(np.cos(ang))))
        out[:, 2 * i + 1] = _f32(np.float64(r) * np.float64(_f32(np.sin(ang))))
    return out


def noise_table(seed, samples, n_steps):
    """``(N, n_steps, 8)`` standard normal draws ``n_k`` of §12.2 (float32 values, returned as
    float64) for the sweep samples ``samples`` with seed(s) ``seed``."""
    seeds = np.broadcast_to(np.asarray(seed, dtype=np.int64), np.shape(samples))
    out = np.zeros((np.size(samples), n_steps, 8))
    for j, (sd, i) in enumerate(zip(seeds, np.asarray(samples, dtype=np.int64))):
        out[j] = hash_normals(noise_key(sd, i), n_steps)
    return out


def noise_rows(seed, sample, n_steps):
    """``(table, of)``: the draws of :func:`noise_table` for each *distinct* ``(seed, sample)``
    key, as ``(n_steps, 8, U)`` (period, channel, key), and each sample's key index ``(N,)``:
    sample ``i``'s draws at period ``k`` are ``table[k][:, of[i]]``. A batch of many points over
    the same few realisations (a box's corners, each on samples ``0 .. R-1``) computes each
    realisation's hash once and holds ``U``, not ``N``, tables."""
    keys = np.stack([np.asarray(seed, dtype=np.int64), np.asarray(sample, dtype=np.int64)], axis=1)
    uniq, of = np.unique(keys, axis=0, return_inverse=True)
    table = np.ascontiguousarray(noise_table(uniq[:, 0], uniq[:, 1], n_steps).transpose(1, 2, 0))
    return table, np.asarray(of, dtype=np.int64).reshape(-1)


def _per_sample(x, N, dtype=np.float64):
    return np.array(np.broadcast_to(np.asarray(x, dtype=dtype), (N,)))


def _channels(x, N):
    """A per-channel option as ``(N, 8)``: None (zeros), a dict channel -> value or (N,) array,
    or an array broadcastable to ``(N, 8)``."""
    if x is None:
        return np.zeros((N, 8))
    if isinstance(x, dict):
        unknown = set(x) - set(CHANNELS)
        if unknown:
            raise ValueError(f"unknown channels {sorted(unknown)}")
        out = np.zeros((N, 8))
        for j, ch in enumerate(CHANNELS):
            if ch in x:
                out[:, j] = _per_sample(x[ch], N)
        return out
    return np.array(np.broadcast_to(np.asarray(x, dtype=np.float64), (N, 8)))


def linearised(params=None):
    """``(A, B)`` of eq. 5 at upright rest for the error ``e = [s, v, theta, theta', phi,
    phi']`` (§6.1's order) and inputs ``[C_theta, C_phi]``, eq. 7's coefficients at ``params``
    (Table 1 unless told otherwise; a dict overriding it). Eq. 5 is linear in these states, so
    this is the plant itself: ``s' = v``, ``v' = A23 theta + B2 C_theta``, ``theta'' = A43 theta
    + B4 C_theta``, ``phi'' = B6 C_phi``."""
    p = dict(NOMINAL, **(params or {}))
    A23, A43, B2, B4, B6 = coefficients(*(float(p[k]) for k in ("R", "L", "d", "g", "Mp", "Mw")))
    A = np.zeros((6, 6))
    A[0, 1], A[1, 2], A[2, 3], A[3, 2], A[4, 5] = 1.0, A23, 1.0, A43, 1.0
    B = np.zeros((6, 2))
    B[1, 0], B[3, 0], B[5, 1] = B2, B4, B6
    return A, B


def lqr_from_weights(q, r, params=None):
    """``K`` (2, 6) of the LQR designed from the weights ``Q = diag(q)``, ``R = diag(r)`` (§6.1:
    the CARE ``A^T P + P A - P B R^-1 B^T P + Q = 0``, ``K = R^-1 B^T P``) on :func:`linearised`
    at ``params`` (Table 1, ``Mp = 3 kg``, by default: the controllers' nominal model, on which
    ``lqr-design`` designs). Solved by SciPy's ``solve_continuous_are``, this reference's own
    design, not the engine's solver."""
    A, B = linearised(params)
    Q, R = np.diag(np.asarray(q, dtype=np.float64)), np.diag(np.asarray(r, dtype=np.float64))
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def load_gains_file(path, model=None):
    """``(controller, gains)`` of a gains file (``{"controller": ..., "gains": {...}}``, the format
    of ``--gains`` and of ``twsbr tune``'s output), ``controller`` as this module names it
    (``smc-sign`` is not simulated here). Keys other than the gain fields are refused.
    ``lqr-design``'s file holds the LQR's design weights ``q, r`` (§6.1), not ``K``: it is
    returned as ``("lqr", {"K": K})``, ``K`` of :func:`lqr_from_weights` on the nominal model
    (``model``: a dict overriding Table 1, the sweep's ``--model``)."""
    doc = json.loads(pathlib.Path(path).read_text())
    controller = doc["controller"]
    gains = {k: np.asarray(v, dtype=np.float64) for k, v in doc["gains"].items()}
    if controller == "lqr-design":
        if set(gains) != {"q", "r"}:
            raise ValueError(f"lqr-design gains: expected q, r, got {sorted(gains)}")
        controller, gains = "lqr", {"K": lqr_from_weights(gains["q"], gains["r"], model)}
    gains_of(controller, gains, 1)  # checks the names and shapes
    return controller, gains


def scheduled_gains(inner, G, Mp):
    """§6.4: the ``inner`` controller's gains ``{field: (N,) + shape}`` a schedule ``G``
    (``gains_of`` of ``INNER-scheduled``) gives at each sample's true body mass ``Mp`` (N,): the
    light set (row 0) up to the first anchor, the heavy one (row 1) from the second, a smoothstep
    in the log of the read mass ``reading * Mp`` between them."""
    la, lb = np.log(G["anchors"][:, 0]), np.log(G["anchors"][:, 1])
    t = np.clip((np.log(G["reading"] * np.asarray(Mp, float)) - la) / np.maximum(lb - la, 1e-12), 0.0, 1.0)
    w = t * t * (3.0 - 2.0 * t)
    out = {}
    for k in GAIN_SHAPES[inner]:
        lo, hi = G[k][:, 0], G[k][:, 1]
        ww = w.reshape((-1,) + (1,) * (lo.ndim - 1))
        out[k] = (1.0 - ww) * lo + ww * hi
    return out


def pid_search_gains():
    """The PID's ``search`` set (§6.3) as a gains dict, read from its JSON file."""
    return load_gains_file(PID_SEARCH_FILE)[1]


def gains_batch(controller, gains):
    """The batch size a gains dict implies (1 when every field is one sample's)."""
    sizes = [1]
    for name, shape in GAIN_SHAPES[controller].items():
        if gains is not None and name in gains:
            x = np.asarray(gains[name], dtype=np.float64)
            if x.ndim == len(shape) + 1:
                sizes.append(x.shape[0])
    return max(sizes)


def gains_of(controller, gains, N):
    """``controller``'s gains as ``{field: (N,) + shape}`` arrays: ``gains`` (a dict, fields left
    out keep Table 2's; each value one sample's or a batch of ``N``) over the defaults."""
    shapes = GAIN_SHAPES[controller]
    unknown = set(gains or {}) - set(shapes)
    if unknown:
        raise ValueError(f"unknown {controller} gains {sorted(unknown)}")
    out = {}
    for name, shape in shapes.items():
        x = np.asarray((gains or {}).get(name, DEFAULT_GAINS[controller][name]), dtype=np.float64)
        if x.shape == shape:
            x = np.broadcast_to(x, (N,) + shape)
        elif x.shape != (N,) + shape:
            raise ValueError(f"{controller} gain {name}: shape {x.shape}, want {shape} or "
                             f"{(N,) + shape}")
        out[name] = np.array(x)
    return out


def _points(values):
    """Control points as ``(N or 1, K)`` float64."""
    v = np.asarray(values, dtype=np.float64)
    return v[None, :] if v.ndim == 1 else v


class PiecewiseConstant:
    """``u_d`` piecewise constant over ``[t0, t1]`` with K control points ``values`` (``(K,)``, or
    ``(N, K)`` per sample), zero outside. On the step grid: with ``k0 = round(t0/dt)`` and
    ``b_j = k0 + round(j (t1 - t0) / (K dt))``, point ``j`` holds for ``b_j <= k < b_{j+1}``
    (``j = 0 .. K-1``), so K = 1 is the pulse of §5 step 3 (``t0 = start``, ``t1 = start +
    duration``) exactly."""

    def __init__(self, t0, t1, values):
        self.t0, self.t1, self.values = float(t0), float(t1), _points(values)
        if self.t1 <= self.t0 or self.values.shape[1] < 1:
            raise ValueError("need t1 > t0 and K >= 1")

    def batch(self):
        return self.values.shape[0]

    def sampler(self, dt):
        """``u(k) -> (N or 1,)``, the signal at step ``k``."""
        K = self.values.shape[1]
        k0 = int(round(self.t0 / dt))
        b = np.array([k0 + int(round(j * (self.t1 - self.t0) / (K * dt))) for j in range(K + 1)])
        zero = np.zeros(self.values.shape[0])

        def u(k):
            if k < b[0] or k >= b[-1]:
                return zero
            return self.values[:, int(np.searchsorted(b, k, side="right")) - 1]

        return u


class PiecewiseLinear(PiecewiseConstant):
    """``u_d`` piecewise linear over ``[t0, t1]`` through K >= 2 control points ``values`` at
    ``tau_j = t0 + j (t1 - t0) / (K - 1)``, zero outside: at the steps ``round(t0/dt) <= k <=
    round(t1/dt)`` it is the linear interpolation at ``t_k = k dt`` (clamped to the end points)."""

    def __init__(self, t0, t1, values):
        super().__init__(t0, t1, values)
        if self.values.shape[1] < 2:
            raise ValueError("a piecewise-linear signal needs K >= 2 points")

    def sampler(self, dt):
        K = self.values.shape[1]
        k0, k1 = int(round(self.t0 / dt)), int(round(self.t1 / dt))
        h = (self.t1 - self.t0) / (K - 1)
        zero = np.zeros(self.values.shape[0])

        def u(k):
            if k < k0 or k > k1:
                return zero
            x = min(max((k * dt - self.t0) / h, 0.0), K - 1.0)
            j = min(int(math.floor(x)), K - 2)
            w = x - j
            a, b = self.values[:, j], self.values[:, j + 1]
            return a + w * (b - a)  # exact where a segment is flat

        return u


def disturbance_sampler(ud, amp, k_start, k_stop, dt):
    """``u(k)``, the disturbance at step ``k``: the pulse (``ud`` None), a control-point signal, or
    a callable of ``t_k = k dt``."""
    if ud is None:
        return lambda k: np.where(k_start <= k < k_stop, amp, 0.0)
    if isinstance(ud, PiecewiseConstant):
        return ud.sampler(dt)
    return lambda k: np.asarray(ud(k * dt), dtype=np.float64)


def simulate(controller="lqr", *, Mp=3.0, disturbance=0.0, R=None, L=None, d=None, g=None,
             Mw=None, model=None, T=5.0, dt=1e-3, disturbance_start=10.0,
             disturbance_duration=1.0, theta_fall=math.pi / 2, divergence_bound=1e6,
             hardware=True, torque_limit=math.inf, slew_limit=math.inf, motor_tau=0.0,
             noise=None, bias=None, quantum=None, seed=0, sample=None, delay=0, theta0=0.0,
             heading0=0.0, offset_x=0.0, offset_y=0.0, gains=None, ud=None):
    """Simulate a batch of samples; returns a dict of ``(N,)`` arrays, one per :data:`METRICS`.

    ``controller`` is ``lqr``, ``smc``, ``pid``, ``smc-scheduled`` or ``pid-scheduled`` (§6.4);
    ``gains`` a dict of its fields
    (:data:`GAIN_SHAPES`; left out: Table 2's), each one sample's value or a batch of ``N``.
    ``ud``: the disturbance as a signal (a :class:`PiecewiseConstant` / :class:`PiecewiseLinear`
    or a callable ``u(t) -> scalar or (N,)``) instead of the pulse (``disturbance`` must then be 0).

    Every per-sample argument is a scalar or an ``(N,)`` array (``N`` from the largest).
    ``noise``, ``bias``, ``quantum``: dict channel -> value(s) or an ``(N, 8)`` array in the order
    of :data:`CHANNELS`; ``seed`` and ``sample`` (default ``0 .. N-1``) name each sample's noise
    key. ``model``: dict overriding Table 1 for the SMC's internal model. ``hardware=False``: the
    §5 loop (the §12.2-12.4 arguments must then be neutral).
    """
    if controller not in GAIN_SHAPES:
        raise ValueError(controller)
    if ud is not None and np.any(np.asarray(disturbance) != 0):
        raise ValueError("give the pulse's amplitude or a signal ud, not both")
    per = dict(Mp=Mp, disturbance=disturbance, R=R, L=L, d=d, g=g, Mw=Mw,
               torque_limit=torque_limit, slew_limit=slew_limit, motor_tau=motor_tau,
               delay=delay, theta0=theta0, heading0=heading0, offset_x=offset_x,
               offset_y=offset_y, seed=seed, sample=sample)
    N = max([np.size(v) for v in per.values() if v is not None]
            + [np.shape(np.asarray(x))[0] for x in (noise, bias, quantum)
               if x is not None and not isinstance(x, dict) and np.ndim(x) == 2]
            + [np.size(v) for x in (noise, bias, quantum) if isinstance(x, dict)
               for v in x.values()]
            + [gains_batch(controller, gains)]
            + [ud.batch() if isinstance(ud, PiecewiseConstant)
               else 1 if ud is None else np.size(ud(0.0))])
    G = gains_of(controller, gains, N)
    P = {k: _per_sample(NOMINAL[k] if v is None else v, N)
         for k, v in dict(R=R, L=L, d=d, g=g, Mp=Mp, Mw=Mw).items()}
    if controller.endswith("-scheduled"):  # §6.4: the inner controller with each sample's scheduled gains
        controller = controller.removesuffix("-scheduled")
        G = scheduled_gains(controller, G, P["Mp"])
    A23, A43, B2, B4, B6 = coefficients(P["R"], P["L"], P["d"], P["g"], P["Mp"], P["Mw"])
    mdl = dict(NOMINAL, **(model or {}))
    mA23, mA43, mB2, mB4, mB6 = coefficients(*(float(mdl[k]) for k in ("R", "L", "d", "g", "Mp", "Mw")))
    amp = _per_sample(disturbance, N)
    Cmax = _per_sample(torque_limit, N)
    S = _per_sample(slew_limit, N)
    Tm = _per_sample(motor_tau, N)
    D = _per_sample(delay, N, np.int64)
    sig, b, q = _channels(noise, N), _channels(bias, N), _channels(quantum, N)
    if not hardware and (np.any(np.isfinite(Cmax)) or np.any(np.isfinite(S)) or np.any(Tm != 0)
                         or np.any(D != 0) or np.any(sig != 0) or np.any(b != 0)
                         or np.any(q != 0)):
        raise ValueError("hardware=False takes no §12.2-12.4 option")
    if np.any(D < 0) or np.any(q < 0) or np.any(sig < 0) or np.any(Tm < 0):
        raise ValueError("negative delay, quantum, noise or lag")

    n = int(round(T / dt))
    k_start = int(round(disturbance_start / dt))
    k_stop = k_start + int(round(disturbance_duration / dt))
    ud_at = disturbance_sampler(ud, amp, k_start, k_stop, dt)
    sample = np.arange(N) if sample is None else _per_sample(sample, N, np.int64)
    noisy = hardware and np.any(sig != 0)
    # (n, 8, U): period, channel, distinct noise key, and each sample's key among them (skipped
    # when every sigma is 0: x + b + 0 n = x + b); samples sharing a key share its draws
    nz, nz_of = noise_rows(_per_sample(seed, N, np.int64), sample, n) if noisy else (None, None)
    # channels whose bias / noise / quantum is zero for every sample skip that operation, which
    # changes nothing (x + 0 = x; a zero quantum leaves the channel alone)
    use_b, use_sig, use_q = (np.any(z != 0, axis=0) for z in (b, sig, q))
    q_safe = np.where(q > 0, q, 1.0)

    a, kx, ky, lx, ly = KIN["a"], KIN["kx"], KIN["ky"], KIN["lx"], KIN["ly"]
    # --- initial state (§3, §12.1) ---
    xd0, yd0, xdd0, ydd0, _, _ = reference_point(0.0)
    phi0 = math.atan2(ydd0, xdd0)
    th = _per_sample(theta0, N)
    ph = phi0 + _per_sample(heading0, N)
    X = xd0 + _per_sample(offset_x, N) - a * np.cos(ph)
    Y = yd0 + _per_sample(offset_y, N) - a * np.sin(ph)
    s, v, thd, phd = (np.zeros(N) for _ in range(4))
    s_d, ph_d = np.zeros(N), np.full(N, phi0)
    tau_l, tau_r = np.zeros(N), np.zeros(N)
    # the controllers' outputs of the last max(D) + 1 periods, the delay buffer (§12.3), a ring:
    # period k's in slot k mod n_hist
    n_hist = int(D.max(initial=0)) + 1
    hist = np.zeros((n_hist, 2, N))
    cols = np.arange(N)
    if controller == "lqr":
        K0, K1 = [G["K"][:, 0, j] for j in range(6)], [G["K"][:, 1, j] for j in range(6)]
    # PID internal state (§6.3): tilt and heading integrals, the three filter states
    pid_int, pid_filt = np.zeros((2, N)), None
    step_max = S * dt
    slew_off = np.isinf(S)  # S = inf skips the slew limit (m' = m)
    any_lag, all_lag = bool(np.any(Tm > 0)), bool(np.all(Tm > 0))
    with np.errstate(divide="ignore"):
        lag = np.where(Tm > 0, -np.expm1(-dt / np.where(Tm > 0, Tm, 1.0)), 1.0)

    # --- metric accumulators (§8) ---
    count = np.zeros(N)
    sum_e, sum_e2, last_e, max_th = (np.zeros(N) for _ in range(4))
    sum_ct2, peak_ct, sum_w2, peak_w, tv_ct, prev_ct, n_sat = (np.zeros(N) for _ in range(7))
    alive = np.ones(N, dtype=bool)
    fell_at = np.full(N, np.nan)

    def fin(x):
        return np.where(np.abs(x) <= 1e30, x, 0.0)  # NaN -> 0 too

    def f(st, U, Cp):
        """Eq. 4-5: the derivative of the state rows (X, Y, s, v, th, thd, ph, phd), with
        ``U = C_theta + u_d`` and ``Cp = C_phi`` held."""
        out = np.empty_like(st)
        out[0] = st[3] * np.cos(st[6])   # X' = v cos phi
        out[1] = st[3] * np.sin(st[6])   # Y' = v sin phi
        out[2] = st[3]                   # s' = v
        out[3] = A23 * st[4] + B2 * U    # v' = A23 theta + B2 (C_theta + u_d)
        out[4] = st[5]                   # theta' = theta_dot
        out[5] = A43 * st[4] + B4 * U    # theta'' = A43 theta + B4 (C_theta + u_d)
        out[6] = st[7]                   # phi' = phi_dot
        out[7] = B6 * Cp                 # phi'' = B6 C_phi
        return out

    with np.errstate(all="ignore"):
        for k in range(n):
            if not alive.any():
                break
            t = k * dt
            xd, yd, xdd, ydd, xddd, yddd = reference_point(t)
            ud = ud_at(k)
            # (1) tracking error of the TRUE tracked point (metrics never see the measurement)
            ex_t = xd - (X + a * np.cos(ph))
            ey_t = yd - (Y + a * np.sin(ph))
            e = np.sqrt(ex_t * ex_t + ey_t * ey_t)
            # (§12.2) measurement y = Q(x + b + sigma n_k), channels in CHANNELS order
            if hardware:
                nzk = nz[k][:, nz_of] if noisy else None  # (8, N): this period's draws
                meas = []
                for j, xj in enumerate((th, thd, v, s, ph, phd, X, Y)):
                    yj = xj + b[:, j] if use_b[j] else xj
                    if use_sig[j]:
                        yj = yj + sig[:, j] * nzk[j]
                    if use_q[j]:
                        yj = np.where(q[:, j] > 0, q[:, j] * np.round(yj / q_safe[:, j]), yj)
                    meas.append(yj)
                mth, mthd, mv, ms, mph, mphd, mX, mY = meas
            else:
                mth, mthd, mv, ms, mph, mphd, mX, mY = th, thd, v, s, ph, phd, X, Y
            # (1) kinematic controller eq. 9 on the measurement, and its exact rate
            cp, sp = np.cos(mph), np.sin(mph)
            ex = xd - (mX + a * cp)
            ey = yd - (mY + a * sp)
            tx, ty = np.tanh(kx * ex / lx), np.tanh(ky * ey / ly)
            ux = xdd + lx * tx
            uy = ydd + ly * ty
            vd = cp * ux + sp * uy
            wd = (-sp * ux + cp * uy) / a
            # (2) controller on the measurement
            if controller == "lqr":
                err = (ms - s_d, mv - vd, mth, mthd, mph - ph_d, mphd - wd)
                Cth = -sum(K0[j] * err[j] for j in range(6))
                Cph = -sum(K1[j] * err[j] for j in range(6))
            elif controller == "pid":
                # §6.3: e = reference - measurement; the speed loop's integral is s_d - s
                pe = np.stack(np.broadcast_arrays(vd - mv, -mth, ph_d - mph))
                if pid_filt is None:  # x_f(0) = e(0), the first measurement's error
                    pid_filt = pe.copy()
                integ = np.stack(np.broadcast_arrays(s_d - ms, pid_int[0], pid_int[1]))
                kp, ki, kd, nf = G["kp"].T, G["ki"].T, G["kd"].T, G["n_filter"]
                u = kp * pe + ki * integ + kd * (nf * (pe - pid_filt))
                Cth, Cph = u[0] + u[1], u[2]
                # forward-Euler rates at t_k (§5 step 5), applied below if the sample moves
                new_int = pid_int + dt * pe[1:]
                new_filt = pid_filt + dt * (nf * (pe - pid_filt))
            else:
                # d/dt along the motion: X' = v cos phi, Y' = v sin phi, phi' = phi_dot (measured)
                dhx = mv * cp - a * sp * mphd
                dhy = mv * sp + a * cp * mphd
                dux = xddd + kx * (1.0 - tx * tx) * (xdd - dhx)
                duy = yddd + ky * (1.0 - ty * ty) * (ydd - dhy)
                vd_dot = cp * dux + sp * duy + mphd * (-sp * ux + cp * uy)
                wd_dot = (-sp * dux + cp * duy - mphd * (cp * ux + sp * uy)) / a
                (c1, c2, c3), (e1, e2, e3) = G["c"].T, G["eta"].T
                eps, sg = G["eps"], G["sigma"]
                ev, ew = mv - vd, mphd - wd
                s1 = c1 * (ms - s_d) + ev
                s2 = c2 * mth + mthd
                s3 = c3 * (mph - ph_d) + ew
                tv1 = (vd_dot - c1 * ev - e1 * np.tanh(s1 / eps) - mA23 * mth) / mB2
                tv2 = (-c2 * mthd - e2 * np.tanh(s2 / eps) - mA43 * mth) / mB4
                tw = (wd_dot - c3 * ew - e3 * np.tanh(s3 / eps)) / mB6
                Cth = G["k_v"] * (tv2 + sg * tv1)
                Cph = G["k_w"] * tw
            Cth, Cph = np.broadcast_to(Cth, (N,)), np.broadcast_to(Cph, (N,))
            if hardware:
                # (§12.3) delay buffer: the command of period k - D, zero before the first one
                hist[k % n_hist, 0], hist[k % n_hist, 1] = Cth, Cph
                j = k - D
                have = j >= 0
                jj = np.where(have, j, 0) % n_hist
                cth_cmd = np.where(have, hist[jj, 0, cols], 0.0)
                cph_cmd = np.where(have, hist[jj, 1, cols], 0.0)
                # (§12.4) per wheel: slew limit, first-order lag, torque limit incl. u_d
                m_l = 0.5 * cth_cmd + 0.5 * cph_cmd
                m_r = 0.5 * cth_cmd - 0.5 * cph_cmd
                ml2 = np.where(slew_off, m_l,
                               tau_l + np.minimum(np.maximum(m_l - tau_l, -step_max), step_max))
                mr2 = np.where(slew_off, m_r,
                               tau_r + np.minimum(np.maximum(m_r - tau_r, -step_max), step_max))
                if any_lag:  # T_m = 0: tau_k = m'
                    ntau_l = tau_l + lag * (ml2 - tau_l)
                    ntau_r = tau_r + lag * (mr2 - tau_r)
                    if not all_lag:
                        ntau_l = np.where(Tm > 0, ntau_l, ml2)
                        ntau_r = np.where(Tm > 0, ntau_r, mr2)
                else:
                    ntau_l, ntau_r = ml2, mr2
                raw_l, raw_r = ntau_l + 0.5 * ud, ntau_r + 0.5 * ud
                C_l = np.minimum(np.maximum(raw_l, -Cmax), Cmax)
                C_r = np.minimum(np.maximum(raw_r, -Cmax), Cmax)
                sat = (np.abs(raw_l) >= Cmax) | (np.abs(raw_r) >= Cmax)
                U, Cp_in = C_l + C_r, C_l - C_r
            else:
                U, Cp_in = Cth + ud, Cph
                C_l = 0.5 * U + 0.5 * Cph
                C_r = 0.5 * U - 0.5 * Cph
                sat = np.zeros(N, dtype=bool)
                ntau_l, ntau_r = tau_l, tau_r
            # (4) one classical RK4 step, stage by stage, inputs held
            x0 = np.stack((X, Y, s, v, th, thd, ph, phd))
            k1 = f(x0, U, Cp_in)
            k2 = f(x0 + (0.5 * dt) * k1, U, Cp_in)
            k3 = f(x0 + (0.5 * dt) * k2, U, Cp_in)
            k4 = f(x0 + dt * k3, U, Cp_in)
            x1 = x0 + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            # fall / divergence (§5): the new state and the torques (the controllers' output and,
            # with the hardware model, the motor torques) finite and within the bound
            ok = (np.all(np.abs(x1) <= divergence_bound, axis=0)
                  & (np.abs(Cth) <= divergence_bound) & (np.abs(Cph) <= divergence_bound)
                  & (np.abs(ntau_l) <= divergence_bound) & (np.abs(ntau_r) <= divergence_bound))
            if controller == "pid":  # the controller state too (§5)
                ok = ok & np.all(np.abs(new_int) <= divergence_bound, axis=0) \
                    & np.all(np.abs(new_filt) <= divergence_bound, axis=0)
            th1 = x1[4]
            fall = alive & (~ok | (np.abs(th1) > theta_fall))
            # metrics (§8) over the steps alive at their start, the fall step included
            # (in-place ufuncs with where=alive: a frozen sample's accumulators stay as they are)
            ct = fin(Cth)
            cl, cr = fin(C_l), fin(C_r)
            w = alive
            np.add(count, 1.0, out=count, where=w)
            np.add(sum_e, e, out=sum_e, where=w)
            np.add(sum_e2, e * e, out=sum_e2, where=w)
            np.copyto(last_e, e, where=w)
            np.maximum(max_th, fin(np.abs(th1)), out=max_th, where=w)
            np.add(sum_ct2, ct * ct, out=sum_ct2, where=w)
            np.maximum(peak_ct, np.abs(ct), out=peak_ct, where=w)
            np.add(sum_w2, cl * cl + cr * cr, out=sum_w2, where=w)
            np.maximum(peak_w, np.maximum(np.abs(cl), np.abs(cr)), out=peak_w, where=w)
            if k > 0:
                np.add(tv_ct, np.abs(ct - prev_ct), out=tv_ct, where=w)
            np.copyto(prev_ct, ct, where=w)
            np.add(n_sat, 1.0, out=n_sat, where=w & sat)
            # advance the samples that move; a fallen one keeps the step that crossed the
            # threshold (if it was finite) and is frozen from then on
            move = alive & ok
            X, Y, s, v, th, thd, ph, phd = np.where(move, x1, x0)
            s_d = np.where(move, s_d + vd * dt, s_d)
            ph_d = np.where(move, ph_d + wd * dt, ph_d)
            tau_l = np.where(move, ntau_l, tau_l)
            tau_r = np.where(move, ntau_r, tau_r)
            if controller == "pid":
                pid_int = np.where(move, new_int, pid_int)
                pid_filt = np.where(move, new_filt, pid_filt)
            fell_at = np.where(fall, (k + 1) * dt, fell_at)
            alive = alive & ~fall

    nA = np.maximum(count, 1.0)
    alive_s = count * dt
    return {
        "rms_tracking_error_m": np.sqrt(sum_e2 / nA),
        "max_abs_theta_deg": np.degrees(max_th),
        "fell": ~alive,
        "fell_at_s": fell_at,
        "iae_m_s": sum_e * dt,
        "ise_m2_s": sum_e2 * dt,
        "rms_torque_Nm": np.sqrt(sum_w2 / (2.0 * nA)),
        "peak_torque_Nm": peak_w,
        "rms_c_theta_Nm": np.sqrt(sum_ct2 / nA),
        "peak_c_theta_Nm": peak_ct,
        "chattering_Nm_per_s": tv_ct / np.maximum(alive_s, dt),
        "final_tracking_error_m": last_e,
        "alive_s": alive_s,
        "saturated_fraction": n_sat / nA,
    }


def simulate_rows(df, controller="lqr", *, T, model=None, hardware=True, **kw):
    """:func:`simulate` of the samples of a sweep table ``df`` (the rows ``tj.sweep`` returns):
    every per-sample value is read from its column, so the reference does not depend on how the
    sweep orders its table. A column that is absent means the option's default."""
    def col(name, default):
        return df[name].to_numpy() if name in df.columns else default

    args = {k: col(c, None) for k, c in PARAM_COLUMNS.items()}
    chan = {kind: {ch: df[channel_column(kind, ch)].to_numpy() for ch in CHANNELS
                   if channel_column(kind, ch) in df.columns}
            for kind in ("noise", "bias", "quantum")}
    return simulate(
        controller, **args, disturbance=col("disturbance_Nm", 0.0), model=model, T=T,
        hardware=hardware,
        torque_limit=col("torque_limit_Nm", math.inf),
        slew_limit=col("slew_limit_Nm_per_s", math.inf),
        motor_tau=col("motor_tau_s", 0.0),
        noise=chan["noise"] or None, bias=chan["bias"] or None, quantum=chan["quantum"] or None,
        seed=col("seed", 0), sample=col("sample", None),
        delay=np.rint(col("delay_steps", 0)).astype(np.int64),
        theta0=col("theta0_rad", 0.0), heading0=col("heading0_rad", 0.0),
        offset_x=col("offset_x_m", 0.0), offset_y=col("offset_y_m", 0.0), **kw)
