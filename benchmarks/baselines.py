"""Independent CPU baselines of the paper's LQR closed loop (docs/model.md §1-6, §8).

This module deliberately does not import ``twsbr_jax``: it is a second, independent
implementation written from ``docs/model.md`` and serves both as a timing baseline and as a
cross-check of the JAX engine.  It implements the same closed loop three ways, with the
same arithmetic (same operations in the same order):

* :func:`python_loop`  -- one sample, plain Python floats and :mod:`math`;
* :func:`numpy_batch`  -- NumPy arrays over the samples, Python loop over time;
* :func:`numba_batch`  -- ``numba.njit(parallel=True)``, ``prange`` over the samples,
  each sample's time loop compiled (numba is imported lazily; it is the optional
  "bench" extra, see :func:`numba_available`).

The NumPy and numba versions take ``dtype`` (``np.float64`` or ``np.float32``) and keep
every intermediate -- state, controller, reference, metric accumulators -- in that dtype.

Method (what one control period ``k`` does, ``t_k = k * dt``, ``k = 0 .. n-1``,
``n = round(T / dt)``):

1. reference ``x_d = A sin(W t)``, ``y_d = B sin(2 W t)`` and analytic derivatives at
   ``t_k``; tracked point ``h = (X + a cos phi, Y + a sin phi)``; tracking error
   ``|(x_d, y_d) - h|`` accumulated (RMS, IAE, ISE) while the sample is alive;
   kinematic law (eq. 9) -> ``v_d, w_d``;
2. LQR ``[C_theta, C_phi] = -K e`` with ``e = [s - s_d, v - v_d, theta, theta_dot,
   phi - phi_d, phi_dot - w_d]`` and the paper's ``K``;
3. one classical RK4 step of length ``dt`` of the linear paper plant (docs/model.md §2),
   inputs and the disturbance ``u_d`` (a pulse, active for
   ``k_start <= k < k_start + k_dur``) held;
4. ``s_d += v_d dt``, ``phi_d += w_d dt``;
5. after the step: if any state is not finite, or ``|theta| > theta_fall``, the sample
   has fallen at ``t_{k+1} = (k + 1) dt`` and is frozen (no more steps, no more metric
   accumulation).  ``max_abs_theta_deg`` is taken over the finite post-step states.

Plant coefficients are functions of the (true, per-sample) ``Mp``; the LQR gain is the
paper's fixed ``K`` (no internal model needed).

Run ``python benchmarks/baselines.py`` for a timing of the three baselines.
"""

from __future__ import annotations

import math
import time

import numpy as np

__all__ = [
    "PAPER_K",
    "plant_coefficients",
    "python_loop",
    "numpy_batch",
    "numba_batch",
    "numba_available",
    "METRIC_NAMES",
]

# --- docs/model.md §1 (Table 1) ------------------------------------------------------
R = 0.1
L = 0.3
D = 0.45
G = 9.8
MW = 0.5
# --- docs/model.md §3 (reference) --------------------------------------------------
REF_A = 2.0
REF_B = 1.0
REF_W = 2.0 * math.pi / 75.0
# --- docs/model.md §4 (kinematic controller, Table 2) ------------------------------
A_OFF = 0.45
KX = 4.0
KY = 4.0
LX = 0.025
LY = 0.025
# --- docs/model.md §6 (LQR, Table 2) -----------------------------------------------
PAPER_K = ((-27.0, -51.0, -334.0, -23.0, 0.0, 0.0),
           (0.0, 0.0, 0.0, 0.0, 10.0, 1.0))

RAD2DEG = 180.0 / math.pi

METRIC_NAMES = ("rms_tracking_error_m", "max_abs_theta_deg", "fell", "fell_at_s",
                "iae_m_s", "ise_m2_s")


# ----------------------------------------------------------------------------------
# shared helpers (same arithmetic for floats and arrays)
# ----------------------------------------------------------------------------------
def plant_coefficients(Mp, c=float):
    """(A23, B2, A43, B4, B6) of docs/model.md §2 as functions of ``Mp``.

    ``c`` casts the constants (``float`` for Python floats, ``np.float32`` ... for
    arrays) so that every operation happens in the requested precision.
    """
    R_, D_, G_, MW_, L_ = c(R), c(D), c(G), c(MW), c(L)
    one, third, four_thirds = c(1.0), c(1.0 / 3.0), c(4.0 / 3.0)
    six, one_half, nine, four, three = c(6.0), c(1.5), c(9.0), c(4.0), c(3.0)
    Q = third * Mp * (Mp + six * MW_) * D_ / ((Mp + one_half * MW_) * R_)
    P = one / D_ + Mp / (Mp + one_half * MW_)
    A23 = G_ * (one - four_thirds * D_ * Mp / Q)
    A43 = G_ * Mp / Q
    B2 = four * D_ * P / (three * Q) - one / (Mp * D_)
    B4 = -P / Q
    B6 = six / ((nine * MW_ + Mp) * R_ * L_)
    return A23, B2, A43, B4, B6


def _steps(T, dt, start, duration):
    n = int(round(T / dt))
    k_start = int(round(start / dt))
    k_dur = int(round(duration / dt))
    return n, k_start, k_dur


def _initial_heading():
    """phi0 = atan2(yd_dot(0), xd_dot(0)) and the start position (float64)."""
    xdd0 = REF_A * REF_W * math.cos(REF_W * 0.0)
    ydd0 = REF_B * (2.0 * REF_W) * math.cos((2.0 * REF_W) * 0.0)
    xd0 = REF_A * math.sin(REF_W * 0.0)
    yd0 = REF_B * math.sin((2.0 * REF_W) * 0.0)
    phi0 = math.atan2(ydd0, xdd0)
    X0 = xd0 - A_OFF * math.cos(phi0)
    Y0 = yd0 - A_OFF * math.sin(phi0)
    return phi0, X0, Y0


def _reference_table(n, dt, dtype, amp, k_start, k_dur):
    """Sample-independent per-step tables (t_k, x_d, y_d, xd_dot, yd_dot, u_d) in dtype."""
    c = dtype
    t = np.arange(n, dtype=np.int64).astype(dtype) * c(dt)  # t_k = k * dt
    w, w2 = c(REF_W), c(2.0 * REF_W)
    xd = c(REF_A) * np.sin(w * t)
    yd = c(REF_B) * np.sin(w2 * t)
    xdd = c(REF_A * REF_W) * np.cos(w * t)
    ydd = c(REF_B * 2.0 * REF_W) * np.cos(w2 * t)
    ud = np.zeros(n, dtype=dtype)
    k = np.arange(n)
    ud[(k >= k_start) & (k < k_start + k_dur)] = c(amp)
    return xd, yd, xdd, ydd, ud


def _finalize(sum_e, sum_e2, count, max_th, fell, fell_k, dt, dtype):
    c = dtype
    cnt = np.maximum(count, 1).astype(dtype)
    fell = np.asarray(fell, dtype=bool)
    return {
        "rms_tracking_error_m": np.sqrt(sum_e2 / cnt),
        "max_abs_theta_deg": max_th * c(RAD2DEG),
        "fell": fell,
        "fell_at_s": np.where(fell, (fell_k + 1).astype(np.float64) * dt, np.nan),
        "iae_m_s": sum_e * c(dt),
        "ise_m2_s": sum_e2 * c(dt),
    }


# ----------------------------------------------------------------------------------
# 1. plain Python
# ----------------------------------------------------------------------------------
def python_loop(Mp, T=150.0, dt=0.001, disturbance=0.0, disturbance_start=10.0,
                disturbance_duration=1.0, theta_fall=math.pi / 2, K=PAPER_K):
    """One sample, Python floats.  Returns a dict of the metrics (floats / bool)."""
    n, k_start, k_dur = _steps(T, dt, disturbance_start, disturbance_duration)
    A23, B2, A43, B4, B6 = plant_coefficients(float(Mp))
    (K00, K01, K02, K03, K04, K05), (K10, K11, K12, K13, K14, K15) = K
    a, kx, ky, lx, ly = A_OFF, KX, KY, LX, LY
    w, w2 = REF_W, 2.0 * REF_W
    Aa, Bb, Aw, Bw2 = REF_A, REF_B, REF_A * REF_W, REF_B * 2.0 * REF_W
    h2, h6, two = dt * 0.5, dt / 6.0, 2.0
    sin, cos, tanh, sqrt, isfinite = math.sin, math.cos, math.tanh, math.sqrt, math.isfinite

    phi0, X, Y = _initial_heading()
    s = v = th = thd = phd = 0.0
    ph = phi0
    s_d, ph_d = 0.0, phi0
    sum_e = sum_e2 = 0.0
    count = 0
    max_th = 0.0
    fell, fell_k = False, -1

    for k in range(n):
        t = k * dt
        xd = Aa * sin(w * t)
        yd = Bb * sin(w2 * t)
        xdd = Aw * cos(w * t)
        ydd = Bw2 * cos(w2 * t)
        ud = disturbance if k_start <= k < k_start + k_dur else 0.0
        # (1) tracking error and kinematic law
        cp, sp = cos(ph), sin(ph)
        ex = xd - (X + a * cp)
        ey = yd - (Y + a * sp)
        err = sqrt(ex * ex + ey * ey)
        sum_e += err
        sum_e2 += err * err
        count += 1
        px = xdd + lx * tanh(kx * ex / lx)
        py = ydd + ly * tanh(ky * ey / ly)
        vd = cp * px + sp * py
        wd = (-sp / a) * px + (cp / a) * py
        # (2) LQR
        e0, e1, e2, e3, e4, e5 = s - s_d, v - vd, th, thd, ph - ph_d, phd - wd
        Cth = -(K00 * e0 + K01 * e1 + K02 * e2 + K03 * e3 + K04 * e4 + K05 * e5)
        Cph = -(K10 * e0 + K11 * e1 + K12 * e2 + K13 * e3 + K14 * e4 + K15 * e5)
        # (3) RK4 of the plant, inputs held
        u1 = Cth + ud
        bu2, bu4, dphd = B2 * u1, B4 * u1, B6 * Cph
        # stage 1
        k1X, k1Y, k1s, k1v = v * cos(ph), v * sin(ph), v, A23 * th + bu2
        k1t, k1w, k1p, k1q = thd, A43 * th + bu4, phd, dphd
        # stage 2
        v2, t2, w2s, p2, q2 = v + h2 * k1v, th + h2 * k1t, thd + h2 * k1w, ph + h2 * k1p, phd + h2 * k1q
        k2X, k2Y, k2s, k2v = v2 * cos(p2), v2 * sin(p2), v2, A23 * t2 + bu2
        k2t, k2w, k2p, k2q = w2s, A43 * t2 + bu4, q2, dphd
        # stage 3
        v3, t3, w3s, p3, q3 = v + h2 * k2v, th + h2 * k2t, thd + h2 * k2w, ph + h2 * k2p, phd + h2 * k2q
        k3X, k3Y, k3s, k3v = v3 * cos(p3), v3 * sin(p3), v3, A23 * t3 + bu2
        k3t, k3w, k3p, k3q = w3s, A43 * t3 + bu4, q3, dphd
        # stage 4
        v4, t4, w4s, p4, q4 = v + dt * k3v, th + dt * k3t, thd + dt * k3w, ph + dt * k3p, phd + dt * k3q
        k4X, k4Y, k4s, k4v = v4 * cos(p4), v4 * sin(p4), v4, A23 * t4 + bu2
        k4t, k4w, k4p, k4q = w4s, A43 * t4 + bu4, q4, dphd
        X = X + h6 * (k1X + two * k2X + two * k3X + k4X)
        Y = Y + h6 * (k1Y + two * k2Y + two * k3Y + k4Y)
        s = s + h6 * (k1s + two * k2s + two * k3s + k4s)
        v = v + h6 * (k1v + two * k2v + two * k3v + k4v)
        th = th + h6 * (k1t + two * k2t + two * k3t + k4t)
        thd = thd + h6 * (k1w + two * k2w + two * k3w + k4w)
        ph = ph + h6 * (k1p + two * k2p + two * k3p + k4p)
        phd = phd + h6 * (k1q + two * k2q + two * k3q + k4q)
        # (4) integrated references
        s_d = s_d + vd * dt
        ph_d = ph_d + wd * dt
        # fall / freeze
        finite = (isfinite(X) and isfinite(Y) and isfinite(s) and isfinite(v)
                  and isfinite(th) and isfinite(thd) and isfinite(ph) and isfinite(phd))
        if finite:
            ath = abs(th)
            if ath > max_th:
                max_th = ath
        if (not finite) or abs(th) > theta_fall:
            fell, fell_k = True, k
            break

    cnt = max(count, 1)
    return {
        "rms_tracking_error_m": sqrt(sum_e2 / cnt),
        "max_abs_theta_deg": max_th * RAD2DEG,
        "fell": fell,
        "fell_at_s": (fell_k + 1) * dt if fell else math.nan,
        "iae_m_s": sum_e * dt,
        "ise_m2_s": sum_e2 * dt,
    }


# ----------------------------------------------------------------------------------
# 2. NumPy, vectorised over samples
# ----------------------------------------------------------------------------------
def numpy_batch(Mp, T=150.0, dt=0.001, dtype=np.float64, disturbance=0.0,
                disturbance_start=10.0, disturbance_duration=1.0,
                theta_fall=math.pi / 2, K=PAPER_K):
    """Batch over ``Mp`` (1-D array); returns a dict of arrays of shape ``(N,)``.

    The float metrics are in ``dtype``; ``fell`` is bool; ``fell_at_s`` is float64,
    ``(k + 1) * dt`` with ``k`` the step after which the sample fell (NaN if it did not).
    """
    dtype = np.dtype(dtype).type
    c = dtype
    Mp = np.atleast_1d(np.asarray(Mp, dtype=dtype))
    N = Mp.shape[0]
    n, k_start, k_dur = _steps(T, dt, disturbance_start, disturbance_duration)
    with np.errstate(all="ignore"):
        A23, B2, A43, B4, B6 = plant_coefficients(Mp, c)
    Kc = np.asarray(K, dtype=dtype)
    (K00, K01, K02, K03, K04, K05), (K10, K11, K12, K13, K14, K15) = Kc
    a, kx, ky, lx, ly = c(A_OFF), c(KX), c(KY), c(LX), c(LY)
    dtc = c(dt)
    h2, h6, two = c(dt * 0.5), c(dt / 6.0), c(2.0)
    th_fall = c(theta_fall)
    xdT, ydT, xddT, yddT, udT = _reference_table(n, dt, dtype, disturbance, k_start, k_dur)
    sin, cos, tanh, sqrt, isfinite, where = np.sin, np.cos, np.tanh, np.sqrt, np.isfinite, np.where

    phi0, X0, Y0 = _initial_heading()
    X = np.full(N, X0, dtype=dtype)
    Y = np.full(N, Y0, dtype=dtype)
    s, v, th, thd, phd = (np.zeros(N, dtype=dtype) for _ in range(5))
    ph = np.full(N, phi0, dtype=dtype)
    s_d = np.zeros(N, dtype=dtype)
    ph_d = np.full(N, phi0, dtype=dtype)
    sum_e = np.zeros(N, dtype=dtype)
    sum_e2 = np.zeros(N, dtype=dtype)
    count = np.zeros(N, dtype=np.int64)
    max_th = np.zeros(N, dtype=dtype)
    alive = np.ones(N, dtype=bool)
    fell_k = np.full(N, -1, dtype=np.int64)

    with np.errstate(all="ignore"):
        for k in range(n):
            if not alive.any():
                break
            xd, yd, xdd, ydd, ud = xdT[k], ydT[k], xddT[k], yddT[k], udT[k]
            # (1)
            cp, sp = cos(ph), sin(ph)
            ex = xd - (X + a * cp)
            ey = yd - (Y + a * sp)
            err = sqrt(ex * ex + ey * ey)
            sum_e = where(alive, sum_e + err, sum_e)
            sum_e2 = where(alive, sum_e2 + err * err, sum_e2)
            count += alive
            px = xdd + lx * tanh(kx * ex / lx)
            py = ydd + ly * tanh(ky * ey / ly)
            vd = cp * px + sp * py
            wd = (-sp / a) * px + (cp / a) * py
            # (2)
            e0, e1, e2, e3, e4, e5 = s - s_d, v - vd, th, thd, ph - ph_d, phd - wd
            Cth = -(K00 * e0 + K01 * e1 + K02 * e2 + K03 * e3 + K04 * e4 + K05 * e5)
            Cph = -(K10 * e0 + K11 * e1 + K12 * e2 + K13 * e3 + K14 * e4 + K15 * e5)
            # (3)
            u1 = Cth + ud
            bu2, bu4, dphd = B2 * u1, B4 * u1, B6 * Cph
            k1X, k1Y, k1s, k1v = v * cos(ph), v * sin(ph), v, A23 * th + bu2
            k1t, k1w, k1p, k1q = thd, A43 * th + bu4, phd, dphd
            v2, t2, w2s, p2, q2 = v + h2 * k1v, th + h2 * k1t, thd + h2 * k1w, ph + h2 * k1p, phd + h2 * k1q
            k2X, k2Y, k2s, k2v = v2 * cos(p2), v2 * sin(p2), v2, A23 * t2 + bu2
            k2t, k2w, k2p, k2q = w2s, A43 * t2 + bu4, q2, dphd
            v3, t3, w3s, p3, q3 = v + h2 * k2v, th + h2 * k2t, thd + h2 * k2w, ph + h2 * k2p, phd + h2 * k2q
            k3X, k3Y, k3s, k3v = v3 * cos(p3), v3 * sin(p3), v3, A23 * t3 + bu2
            k3t, k3w, k3p, k3q = w3s, A43 * t3 + bu4, q3, dphd
            v4, t4, w4s, p4, q4 = v + dtc * k3v, th + dtc * k3t, thd + dtc * k3w, ph + dtc * k3p, phd + dtc * k3q
            k4X, k4Y, k4s, k4v = v4 * cos(p4), v4 * sin(p4), v4, A23 * t4 + bu2
            k4t, k4w, k4p, k4q = w4s, A43 * t4 + bu4, q4, dphd
            nX = X + h6 * (k1X + two * k2X + two * k3X + k4X)
            nY = Y + h6 * (k1Y + two * k2Y + two * k3Y + k4Y)
            ns = s + h6 * (k1s + two * k2s + two * k3s + k4s)
            nv = v + h6 * (k1v + two * k2v + two * k3v + k4v)
            nth = th + h6 * (k1t + two * k2t + two * k3t + k4t)
            nthd = thd + h6 * (k1w + two * k2w + two * k3w + k4w)
            nph = ph + h6 * (k1p + two * k2p + two * k3p + k4p)
            nphd = phd + h6 * (k1q + two * k2q + two * k3q + k4q)
            # (4)
            ns_d = s_d + vd * dtc
            nph_d = ph_d + wd * dtc
            # freeze the fallen samples (state of the step at which they fell is kept)
            X, Y = where(alive, nX, X), where(alive, nY, Y)
            s, v = where(alive, ns, s), where(alive, nv, v)
            th, thd = where(alive, nth, th), where(alive, nthd, thd)
            ph, phd = where(alive, nph, ph), where(alive, nphd, phd)
            s_d, ph_d = where(alive, ns_d, s_d), where(alive, nph_d, ph_d)
            finite = (isfinite(X) & isfinite(Y) & isfinite(s) & isfinite(v)
                      & isfinite(th) & isfinite(thd) & isfinite(ph) & isfinite(phd))
            ath = abs(th)
            upd = alive & finite & (ath > max_th)
            max_th = where(upd, ath, max_th)
            fell_now = alive & ((~finite) | (ath > th_fall))
            fell_k = where(fell_now, k, fell_k)
            alive = alive & ~fell_now

    return _finalize(sum_e, sum_e2, count, max_th, ~alive, fell_k, dt, dtype)


# ----------------------------------------------------------------------------------
# 3. numba, prange over samples (lazy import)
# ----------------------------------------------------------------------------------
_NUMBA_KERNELS = {}
#: numba's fast-math flags for the ``fastmath=True`` variant: every LLVM fast-math flag except
#: ``nnan`` and ``ninf``, so NaN and infinity still behave (the fall test relies on them)
NUMBA_FASTMATH = frozenset({"contract", "nsz", "arcp", "afn", "reassoc"})


def numba_available():
    """True if numba can be imported (the optional "bench" extra)."""
    try:
        import numba  # noqa: F401
    except Exception:
        return False
    return True


def _numba_kernel(fastmath=False):
    if fastmath in _NUMBA_KERNELS:
        return _NUMBA_KERNELS[fastmath]
    import numba
    from numba import prange

    @numba.njit(parallel=True, cache=False, fastmath=set(NUMBA_FASTMATH) if fastmath else False)
    def kernel(A23a, B2a, A43a, B4a, B6a, Kc, cst, init, xdT, ydT, xddT, yddT, udT,
               sum_e_o, sum_e2_o, count_o, max_th_o, fell_k_o):
        # cst = [a, kx, ky, lx, ly, dt, h2, h6, two, theta_fall, zero]
        a, kx, ky, lx, ly = cst[0], cst[1], cst[2], cst[3], cst[4]
        dt, h2, h6, two, th_fall, zero = cst[5], cst[6], cst[7], cst[8], cst[9], cst[10]
        K00, K01, K02, K03, K04, K05 = Kc[0, 0], Kc[0, 1], Kc[0, 2], Kc[0, 3], Kc[0, 4], Kc[0, 5]
        K10, K11, K12, K13, K14, K15 = Kc[1, 0], Kc[1, 1], Kc[1, 2], Kc[1, 3], Kc[1, 4], Kc[1, 5]
        n = xdT.shape[0]
        N = A23a.shape[0]
        for i in prange(N):
            A23, B2, A43, B4, B6 = A23a[i], B2a[i], A43a[i], B4a[i], B6a[i]
            X, Y, ph = init[0], init[1], init[2]
            s, v, th, thd, phd = zero, zero, zero, zero, zero
            s_d, ph_d = zero, init[2]
            sum_e, sum_e2, max_th = zero, zero, zero
            count = 0
            fell_k = -1
            for k in range(n):
                xd, yd, xdd, ydd, ud = xdT[k], ydT[k], xddT[k], yddT[k], udT[k]
                cp, sp = math.cos(ph), math.sin(ph)
                ex = xd - (X + a * cp)
                ey = yd - (Y + a * sp)
                err = math.sqrt(ex * ex + ey * ey)
                sum_e += err
                sum_e2 += err * err
                count += 1
                px = xdd + lx * math.tanh(kx * ex / lx)
                py = ydd + ly * math.tanh(ky * ey / ly)
                vd = cp * px + sp * py
                wd = (-sp / a) * px + (cp / a) * py
                e0, e1, e2, e3, e4, e5 = s - s_d, v - vd, th, thd, ph - ph_d, phd - wd
                Cth = -(K00 * e0 + K01 * e1 + K02 * e2 + K03 * e3 + K04 * e4 + K05 * e5)
                Cph = -(K10 * e0 + K11 * e1 + K12 * e2 + K13 * e3 + K14 * e4 + K15 * e5)
                u1 = Cth + ud
                bu2, bu4, dphd = B2 * u1, B4 * u1, B6 * Cph
                k1X, k1Y, k1s, k1v = v * math.cos(ph), v * math.sin(ph), v, A23 * th + bu2
                k1t, k1w, k1p, k1q = thd, A43 * th + bu4, phd, dphd
                v2, t2, w2s, p2, q2 = v + h2 * k1v, th + h2 * k1t, thd + h2 * k1w, ph + h2 * k1p, phd + h2 * k1q
                k2X, k2Y, k2s, k2v = v2 * math.cos(p2), v2 * math.sin(p2), v2, A23 * t2 + bu2
                k2t, k2w, k2p, k2q = w2s, A43 * t2 + bu4, q2, dphd
                v3, t3, w3s, p3, q3 = v + h2 * k2v, th + h2 * k2t, thd + h2 * k2w, ph + h2 * k2p, phd + h2 * k2q
                k3X, k3Y, k3s, k3v = v3 * math.cos(p3), v3 * math.sin(p3), v3, A23 * t3 + bu2
                k3t, k3w, k3p, k3q = w3s, A43 * t3 + bu4, q3, dphd
                v4, t4, w4s, p4, q4 = v + dt * k3v, th + dt * k3t, thd + dt * k3w, ph + dt * k3p, phd + dt * k3q
                k4X, k4Y, k4s, k4v = v4 * math.cos(p4), v4 * math.sin(p4), v4, A23 * t4 + bu2
                k4t, k4w, k4p, k4q = w4s, A43 * t4 + bu4, q4, dphd
                X = X + h6 * (k1X + two * k2X + two * k3X + k4X)
                Y = Y + h6 * (k1Y + two * k2Y + two * k3Y + k4Y)
                s = s + h6 * (k1s + two * k2s + two * k3s + k4s)
                v = v + h6 * (k1v + two * k2v + two * k3v + k4v)
                th = th + h6 * (k1t + two * k2t + two * k3t + k4t)
                thd = thd + h6 * (k1w + two * k2w + two * k3w + k4w)
                ph = ph + h6 * (k1p + two * k2p + two * k3p + k4p)
                phd = phd + h6 * (k1q + two * k2q + two * k3q + k4q)
                s_d = s_d + vd * dt
                ph_d = ph_d + wd * dt
                finite = (math.isfinite(X) and math.isfinite(Y) and math.isfinite(s)
                          and math.isfinite(v) and math.isfinite(th) and math.isfinite(thd)
                          and math.isfinite(ph) and math.isfinite(phd))
                ath = abs(th)
                if finite and ath > max_th:
                    max_th = ath
                if (not finite) or ath > th_fall:
                    fell_k = k
                    break
            sum_e_o[i] = sum_e
            sum_e2_o[i] = sum_e2
            count_o[i] = count
            max_th_o[i] = max_th
            fell_k_o[i] = fell_k

    _NUMBA_KERNELS[fastmath] = kernel
    return kernel


def numba_batch(Mp, T=150.0, dt=0.001, dtype=np.float64, disturbance=0.0,
                disturbance_start=10.0, disturbance_duration=1.0,
                theta_fall=math.pi / 2, K=PAPER_K, num_threads=None, fastmath=False):
    """Same as :func:`numpy_batch`, compiled with numba (``prange`` over samples).

    ``num_threads``: passed to ``numba.set_num_threads`` (default: all cores).
    ``fastmath``: compile with :data:`NUMBA_FASTMATH` (LLVM may reassociate, contract to FMA,
    use reciprocals and approximate functions; NaN and infinity still behave). The engine uses
    no fast-math, so the default baseline does not either; this variant shows how much a user
    who accepts it gains.
    """
    kernel = _numba_kernel(bool(fastmath))
    if num_threads is not None:
        import numba
        numba.set_num_threads(int(num_threads))
    dtype = np.dtype(dtype).type
    c = dtype
    Mp = np.atleast_1d(np.asarray(Mp, dtype=dtype))
    N = Mp.shape[0]
    n, k_start, k_dur = _steps(T, dt, disturbance_start, disturbance_duration)
    with np.errstate(all="ignore"):
        A23, B2, A43, B4, B6 = plant_coefficients(Mp, c)
    Kc = np.ascontiguousarray(np.asarray(K, dtype=dtype))
    cst = np.array([A_OFF, KX, KY, LX, LY, dt, dt * 0.5, dt / 6.0, 2.0, theta_fall, 0.0],
                   dtype=dtype)
    phi0, X0, Y0 = _initial_heading()
    init = np.array([X0, Y0, phi0], dtype=dtype)
    tables = _reference_table(n, dt, dtype, disturbance, k_start, k_dur)
    sum_e = np.zeros(N, dtype=dtype)
    sum_e2 = np.zeros(N, dtype=dtype)
    count = np.zeros(N, dtype=np.int64)
    max_th = np.zeros(N, dtype=dtype)
    fell_k = np.full(N, -1, dtype=np.int64)
    kernel(A23, B2, A43, B4, B6, Kc, cst, init, *tables, sum_e, sum_e2, count, max_th, fell_k)
    return _finalize(sum_e, sum_e2, count, max_th, fell_k >= 0, fell_k, dt, dtype)


# ----------------------------------------------------------------------------------
# timing
# ----------------------------------------------------------------------------------
def _bench(N=256, T=2.0, dt=0.001, python_samples=4):
    n = int(round(T / dt))
    rng = np.random.default_rng(0)
    Mp = rng.uniform(2.0, 10.0, N)
    print(f"baselines: LQR closed loop, T={T} s, dt={dt} s ({n} steps)")

    t0 = time.perf_counter()
    for m in Mp[:python_samples]:
        python_loop(m, T, dt)
    el = time.perf_counter() - t0
    print(f"  python_loop            {python_samples:5d} samples: {el:8.3f} s  "
          f"{python_samples * n / el:12.4g} sample-steps/s")

    for dtype in (np.float64, np.float32):
        numpy_batch(Mp[:2], 0.01, dt, dtype)  # warm
        t0 = time.perf_counter()
        numpy_batch(Mp, T, dt, dtype)
        el = time.perf_counter() - t0
        print(f"  numpy_batch {np.dtype(dtype).name:8s}   {N:5d} samples: {el:8.3f} s  "
              f"{N * n / el:12.4g} sample-steps/s")

    if not numba_available():
        print("  numba not installed: numba_batch skipped")
        return
    import numba
    print(f"  numba threads: {numba.get_num_threads()}")
    for dtype in (np.float64, np.float32):
        t0 = time.perf_counter()
        numba_batch(Mp[:2], 0.01, dt, dtype)  # compiles this dtype's specialisation
        comp = time.perf_counter() - t0
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            numba_batch(Mp, T, dt, dtype)
            best = min(best, time.perf_counter() - t0)
        print(f"  numba_batch {np.dtype(dtype).name:8s}   {N:5d} samples: {best:8.3f} s  "
              f"{N * n / best:12.4g} sample-steps/s  (compile {comp:.2f} s, best of 3)")


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--T", type=float, default=2.0)
    ap.add_argument("--dt", type=float, default=0.001)
    ap.add_argument("--python-samples", type=int, default=4)
    args = ap.parse_args()
    _bench(args.samples, args.T, args.dt, args.python_samples)
