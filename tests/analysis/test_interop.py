"""python-control interop (twsbr_jax.analysis.interop): the project's LQR design against ``control.lqr``,
the closed loop's poles against the project's own eigenvalues (linear.py), and the digital
loop's stability against the sweep's ``stable_digital`` column. python-control is part of the
``test`` extra (pyproject.toml), so these run wherever the suite does.

Covers: twsbr_jax.analysis.interop, twsbr_jax.control.design, twsbr_jax.control.gainsets,
    twsbr_jax.control.linear, twsbr_jax.control.lqr, twsbr_jax.control.riccati,
    twsbr_jax.control.smc, twsbr_jax.model.nonlinear, twsbr_jax.model.params, twsbr_jax.model.plant
"""

import subprocess
import sys

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import text_sweep

import twsbr_jax as tj
from twsbr_jax.analysis import interop
from twsbr_jax.control.design import bryson_weights, lqr_design
from twsbr_jax.control.gainsets import named_gains
from twsbr_jax.control.linear import NEUTRAL_TOL, closed_loop_matrix, digital_loop_matrix, linear_stability
from twsbr_jax.control.lqr import PAPER_K, LQRGains
from twsbr_jax.control.riccati import solve_care
from twsbr_jax.model.nonlinear import linearise
from twsbr_jax.model.params import PlantParams, as_params
from twsbr_jax.model.plant import get_plant

# Two backward-stable CARE solvers (python-control's, through SciPy or Slycot, and riccati.py's
# sign iteration) differ by cond * eps; tests/control/test_design.py measured 4e-13 relative to max |K|
# against SciPy on these weights and plants, so 1e-9 leaves three orders of margin.
_RTOL_CARE = 1e-9
# The same Jacobian, eigenvalues taken by NumPy (python-control) and by jnp.linalg.eigvals: they
# agree to eps * ||A||; the loops' fastest poles are ~1e3 1/s, so 1e-9 relative to max |pole|.
_RTOL_EIG = 1e-9
# interop compiles the Jacobian that linear.py's functions take eagerly: the same operations,
# fused by XLA, so round-off only (a few eps relative to the largest entry).
_RTOL_JAC = 1e-13

_closed = jax.jit(closed_loop_matrix, static_argnames=("controller", "plant"))
_digital = jax.jit(digital_loop_matrix, static_argnames=("controller", "dt", "plant"))
_stability = jax.jit(linear_stability, static_argnames=("controller", "dt", "plant"))
_lqr_design = jax.jit(lqr_design, static_argnames=("plant",))


def _same_matrix(got, want):
    want = np.asarray(want)
    np.testing.assert_allclose(got, want, rtol=0, atol=_RTOL_JAC * np.abs(want).max())


def _p(**kw):
    return as_params(jnp.float64, **kw)


def _match(a, b):
    """Largest distance from a pole of ``a`` to the nearest of ``b`` and back (multisets of the
    same size; robust to the order each eigensolver returns)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    d = np.abs(a[:, None] - b[None, :])
    return max(d.min(axis=1).max(), d.min(axis=0).max())


def test_importing_the_package_does_not_import_control():
    code = ("import sys, twsbr_jax, twsbr_jax.analysis.interop; "
            "print('control' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


def test_missing_control_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)  # makes `import control` fail
    with pytest.raises(ImportError, match=r"pip install twsbr_jax\[control\]"):
        interop.plant_ss()
    with pytest.raises(ImportError, match=r"pip install twsbr_jax\[control\]"):
        interop.closed_loop_ss("lqr")


@pytest.mark.parametrize("plant", ["paper", "nonlinear"])
def test_plant_ss_is_the_linearisation(plant):
    p = _p(Mp=7.0)
    sys_ = interop.plant_ss(p, plant)
    A, B = linearise(get_plant(plant), p)
    np.testing.assert_array_equal(sys_.A, np.asarray(A))
    np.testing.assert_array_equal(sys_.B, np.asarray(B))
    assert sys_.isctime() and list(sys_.input_labels) == ["C_theta", "C_phi"]
    assert list(sys_.state_labels) == list(interop.STATE_NAMES)
    d = interop.plant_ss(p, plant, dt=0.01)  # exact ZOH
    assert d.isdtime() and d.dt == 0.01
    np.testing.assert_allclose(d.A, control.c2d(sys_, 0.01, "zoh").A, rtol=0, atol=1e-14)


@pytest.mark.parametrize("plant", ["paper", "nonlinear"])
def test_lqr_design_matches_control_lqr(plant):
    """The paper's LQR problem (eqs. 21-22) on Table 1's model with the project's weights
    (Table 2 gives only K, not Q and R: design.py's Bryson weights stand in for them)."""
    p = PlantParams()  # Table 1
    Q, R = (np.asarray(M) for M in bryson_weights())
    K_ref, S_ref, E_ref = control.lqr(interop.plant_ss(p, plant), Q, R)
    K = np.asarray(_lqr_design(plant, _p()).K)
    A, B = linearise(get_plant(plant), _p())
    S = np.asarray(solve_care(A, B, jnp.asarray(Q), jnp.asarray(R)))
    np.testing.assert_allclose(K, K_ref, rtol=0, atol=_RTOL_CARE * np.abs(K_ref).max())
    np.testing.assert_allclose(S, S_ref, rtol=0, atol=_RTOL_CARE * np.abs(S_ref).max())
    # and the loop it closes: python-control's closed-loop eigenvalues are those of the loop
    # closed_loop_ss builds around the designed gain (the controller's model is the plant here)
    poles = interop.closed_loop_ss("lqr", "nominal", p, plant=plant).poles()
    assert _match(poles, E_ref) < 1e-8 * np.abs(E_ref).max()  # the CARE tolerance, on the poles
    assert np.all(poles.real < 0)


SAMPLES = [  # (controller, gains, true plant, nominal model)
    ("lqr", None, {}, {}),
    ("lqr", "nominal", {"Mp": 50.0}, {}),
    ("lqr", "scheduled", {"Mp": 120.0, "d": 0.5}, {}),
    ("smc", None, {"Mp": 10.0}, {"Mp": 5.0}),
    ("smc-sign", None, {"Mp": 2.0, "R": 0.12}, {}),
    ("pid", "search", {"Mp": 5.0}, {}),
    ("pid", None, {}, {}),  # Table 2's PID: unstable, poles in the right half-plane
]


@pytest.mark.parametrize("ctrl,gains,true,model", SAMPLES, ids=[f"{s[0]}-{s[1]}" for s in SAMPLES])
def test_closed_loop_poles_are_the_projects_eigenvalues(ctrl, gains, true, model):
    params, nominal = _p(**true), _p(**model)
    sys_ = interop.closed_loop_ss(ctrl, gains, params, model=nominal)
    g = interop._gains(tj.get_controller(ctrl), gains, params, nominal, "paper", jnp.float64)
    A = np.asarray(_closed(tj.get_controller(ctrl), g, params, nominal))
    _same_matrix(sys_.A, A)  # the same Jacobian, not a re-derivation
    ev = np.linalg.eigvals(A)
    assert _match(sys_.poles(), ev) <= _RTOL_EIG * np.abs(ev).max()
    assert sys_.nstates == A.shape[0] and sys_.ninputs == 2 and sys_.noutputs == 6
    # linear.py sets neutral modes apart (|lambda| < NEUTRAL_TOL: the sign SMC's switching has
    # zero slope, a PID integral with Ki = 0 feeds nothing); the rest decide stability
    lin = _stability(tj.get_controller(ctrl), g, params, nominal, 0.001)
    poles = sys_.poles()
    neutral = np.abs(poles) < NEUTRAL_TOL
    assert neutral.sum() == int(lin.n_neutral)
    np.testing.assert_allclose(poles[~neutral].real.max(), float(lin.max_real),
                               rtol=_RTOL_EIG, atol=1e-12)
    assert bool(np.all(poles[~neutral].real < 0)) == bool(lin.stable_linear)


def test_input_is_a_torque_added_to_the_controller():
    """``dC_theta`` enters where the disturbance u_d does: B's first column is the plant's."""
    sys_ = interop.closed_loop_ss("lqr", LQRGains(jnp.asarray(PAPER_K)))
    plant = interop.plant_ss()
    np.testing.assert_allclose(sys_.B, plant.B, rtol=0, atol=1e-15)
    np.testing.assert_allclose(sys_.A, plant.A - plant.B @ np.asarray(PAPER_K), rtol=0, atol=1e-12)
    # a PID's internal states get their names
    names = interop.closed_loop_ss("pid", named_gains("pid", "search")).state_labels
    assert names[6:] == ["pid_integral[0]", "pid_integral[1]", "pid_filt[0]", "pid_filt[1]",
                         "pid_filt[2]"]


def test_digital_stability_matches_the_sweep():
    """A sweep's ``stable_digital`` / ``spectral_radius`` and ``stable_linear`` columns against
    the discrete and continuous systems of each row; at dt = 30 ms the 3 kg loop is stable and
    the heavier ones are not, so both outcomes are checked."""
    dt = 0.03
    df = text_sweep("lqr", mp="3:200:3", gains="nominal", T=dt, dt=dt)
    assert set(df["stable_digital"]) == {True, False}
    for _, row in df.iterrows():
        p = _p(Mp=row["Mp_kg"])
        d = interop.closed_loop_ss("lqr", "nominal", p, dt=dt)
        assert d.isdtime() and d.dt == dt
        rho = np.abs(d.poles()).max()
        np.testing.assert_allclose(rho, row["spectral_radius"], rtol=1e-12)  # sweep: 17 digits
        assert bool(rho < 1) == bool(row["stable_digital"])
        c = interop.closed_loop_ss("lqr", "nominal", p)
        assert bool(np.all(c.poles().real < 0)) == bool(row["stable_linear"])


def test_fast_pole_stable_in_continuous_time_not_digitally():
    """At dt = 60 ms the nominal LQR's -29 1/s pole is beyond one RK4 period: the continuous loop
    is stable, the digital one is not, in both views."""
    ctrl, p = tj.get_controller("lqr"), _p()
    d = interop.closed_loop_ss("lqr", "nominal", p, dt=0.06)
    c = interop.closed_loop_ss("lqr", "nominal", p)
    g = interop._gains(ctrl, "nominal", p, p, "paper", jnp.float64)
    _same_matrix(d.A, _digital(ctrl, g, p, p, 0.06))
    lin = _stability(ctrl, g, p, p, 0.06)
    assert bool(lin.stable_linear) and not bool(lin.stable_digital)
    assert np.all(c.poles().real < 0) and np.abs(d.poles()).max() > 1


@pytest.mark.parametrize("kw,needle", [
    (dict(dt=0.0), "dt must be positive"),
    (dict(dt="x"), "dt"),
    (dict(plant="quantum"), "unknown plant"),
    (dict(controller="mpc"), "unknown controller"),
    (dict(gains="nosuch"), "no gain set"),
    (dict(plant_params=PlantParams(Mp=-1.0)), "Mp must be positive"),
    (dict(plant_params=PlantParams(Mp=np.ones(3))), "one sample"),
    (dict(gains=LQRGains(jnp.zeros((4, 2, 6)))), "one sample"),
    (dict(gains=tj.SMC.default_gains()), "must be a LQRGains"),
])
def test_bad_input_is_a_value_error(kw, needle):
    kw = {"controller": "lqr", **kw}
    with pytest.raises(ValueError, match=needle):
        interop.closed_loop_ss(**kw)
