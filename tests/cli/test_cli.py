"""Bad input at the boundary (issue 7): one line ``twsbr: error: ...``, exit status 2, no
traceback, nothing compiled.

Covers: twsbr_jax.cli.paper, twsbr_jax.cli.sweep, twsbr_jax.cli.tune, twsbr_jax.control.lqr,
    twsbr_jax.model.reference, twsbr_jax.sim.rollout
"""

import json
import subprocess
import sys

import pytest

from twsbr_jax.cli import main


@pytest.fixture
def files(tmp_path):
    (tmp_path / "notjson.json").write_text("{not json")
    (tmp_path / "unknown.json").write_text(json.dumps({"controller": "smc", "gains": {"zeta": 1}}))
    (tmp_path / "shape.json").write_text(json.dumps({"controller": "smc", "gains": {"c": [1, 2]}}))
    (tmp_path / "nan.json").write_text('{"controller": "smc", "gains": {"eta": [1, NaN, 2]}}')
    (tmp_path / "inf.json").write_text('{"controller": "smc", "gains": {"k_v": Infinity}}')
    (tmp_path / "other.json").write_text(json.dumps({"controller": "pid", "gains": {}}))
    (tmp_path / "wp_short.csv").write_text("t,x,y\n0,0,0\n1,1,0\n")
    (tmp_path / "wp_back.csv").write_text("t,x,y\n0,0,0\n2,1,0\n1,2,0\n3,3,0\n")
    (tmp_path / "wp_cols.csv").write_text("time,x,y\n0,0,0\n1,1,0\n2,2,0\n")
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "file").write_text("x")
    return tmp_path


# (argv, what its one line on stderr says: a fragment, or a tuple of fragments, of the problem the
# case is for; {t} is the case's folder), so that an early check failing for another reason fails
BAD = [
    (["sweep", "--controller", "lqr", "--mp", "-3", "--out", "{t}/o.csv"],
     "mp: values must be > 0, got '-3'"),
    (["sweep", "--controller", "lqr", "--mp", "0", "--out", "{t}/o.csv"],
     "mp: values must be > 0, got '0'"),
    (["sweep", "--controller", "lqr", "--mp", "nan", "--out", "{t}/o.csv"],
     "mp: 'nan' in 'nan' is not finite"),
    (["sweep", "--controller", "lqr", "--mp", "1:2:x", "--out", "{t}/o.csv"],
     "mp: COUNT 'x' in '1:2:x' is not an integer"),
    (["sweep", "--controller", "lqr", "--mp", "uniform:5:1", "--out", "{t}/o.csv"],
     "mp: 'uniform:5:1' needs LO < HI"),
    (["sweep", "--controller", "lqr", "--disturbance", "1::2", "--out", "{t}/o.csv"],
     "disturbance: '' in '1::2' is not a number"),
    (["sweep", "--controller", "lqr", "--dt", "0", "--out", "{t}/o.csv"],
     "dt must be positive and finite, got '0'"),
    (["sweep", "--controller", "lqr", "--dt", "-0.001", "--out", "{t}/o.csv"],
     "dt must be positive and finite, got '-0.001'"),
    (["sweep", "--controller", "lqr", "--T", "inf", "--out", "{t}/o.csv"],
     "T must be positive and finite, got 'inf'"),
    (["sweep", "--controller", "lqr", "--T", "0.0001", "--dt", "0.001", "--out", "{t}/o.csv"],
     "T (0.0001 s) must be at least dt (0.001 s)"),
    (["sweep", "--controller", "mpc", "--out", "{t}/o.csv"], "unknown controller 'mpc'"),
    (["sweep", "--controller", "lqr", "--plant", "quantum", "--out", "{t}/o.csv"],
     "unknown plant 'quantum'"),
    (["sweep", "--controller", "lqr", "--dtype", "float16", "--out", "{t}/o.csv"],
     "dtype must be float32 or float64, got 'float16'"),
    (["sweep", "--controller", "lqr", "--samples", "0", "--out", "{t}/o.csv"],
     "samples must be at least 1, got '0'"),
    (["sweep", "--controller", "lqr", "--chunk", "0", "--out", "{t}/o.csv"],
     "chunk must be at least 1, got '0'"),
    (["sweep", "--controller", "lqr", "--seed", "x", "--out", "{t}/o.csv"],
     "seed must be an integer, got 'x'"),
    (["sweep", "--controller", "lqr", "--devices", "99", "--out", "{t}/o.csv"],
     ("devices must be between 1 and", "got 99")),  # the upper bound: this machine's
    (["sweep", "--controller", "smc", "--gain", "zeta=1", "--out", "{t}/o.csv"],
     "unknown gain axis zeta for smc"),
    (["sweep", "--controller", "smc", "--gain", "c1", "--out", "{t}/o.csv"],
     "--gain expects NAME=VALUE, got 'c1'"),
    (["sweep", "--controller", "smc", "--gains", "{t}/missing.json", "--out", "{t}/o.csv"],
     "gains file '{t}/missing.json' does not exist"),
    (["sweep", "--controller", "smc", "--gains", "{t}/notjson.json", "--out", "{t}/o.csv"],
     "gains file '{t}/notjson.json' is not valid JSON"),
    (["sweep", "--controller", "smc", "--gains", "{t}/unknown.json", "--out", "{t}/o.csv"],
     "gains file '{t}/unknown.json': unknown key(s) zeta for smc"),
    (["sweep", "--controller", "smc", "--gains", "{t}/shape.json", "--out", "{t}/o.csv"],
     "gains file '{t}/shape.json': c must have shape [3], got [2]"),
    (["sweep", "--controller", "smc", "--gains", "{t}/nan.json", "--out", "{t}/o.csv"],
     "gains file '{t}/nan.json': eta has non-finite values"),
    (["sweep", "--controller", "smc", "--gains", "{t}/inf.json", "--out", "{t}/o.csv"],
     "gains file '{t}/inf.json': k_v has non-finite values inf"),
    (["sweep", "--controller", "smc", "--gains", "{t}/other.json", "--out", "{t}/o.csv"],
     "gains file '{t}/other.json' is for controller 'pid', not 'smc'"),
    (["sweep", "--controller", "lqr", "--out", "{t}/ro/file/o.csv"],
     "output directory '{t}/ro/file' cannot be created"),
    (["sweep", "--controller", "lqr", "--out", "{t}/o.txt"],
     "output file '{t}/o.txt' must end in .csv or .parquet"),
    # an existing directory is a dataset's: one holding other files is never written into
    (["sweep", "--controller", "lqr", "--out", "{t}"],
     "output directory '{t}' holds other files and is not a twsbr sweep dataset"),
    (["map", "--controller", "lqr", "--metric", "happiness", "--out", "{t}/m"],
     "unknown metric 'happiness'"),
    (["paper", "--T", "-1", "--out", "{t}/p"], "T must be positive and finite, got '-1'"),
    (["paper", "--dtype", "int8", "--out", "{t}/p"],
     "dtype must be float32 or float64, got 'int8'"),
    (["paper", "--gains", "{t}/notjson.json", "--out", "{t}/p"],
     "gains file '{t}/notjson.json' is not valid JSON"),
    (["paper", "--out", "{t}/ro/file"], "output directory '{t}/ro/file' cannot be created"),
    # the uncertainty model: bad values, unknown names, bad waypoint files
    (["sweep", "--controller", "lqr", "--torque-limit", "-2", "--out", "{t}/o.csv"],
     "torque_limit: '-2' gives 1 value(s) not > 0"),
    (["sweep", "--controller", "lqr", "--torque-limit", "0", "--out", "{t}/o.csv"],
     "torque_limit: '0' gives 1 value(s) not > 0"),
    (["sweep", "--controller", "lqr", "--slew-limit", "0", "--out", "{t}/o.csv"],
     "slew_limit: '0' gives 1 value(s) not > 0"),
    (["sweep", "--controller", "lqr", "--motor-tau", "-0.01", "--out", "{t}/o.csv"],
     "motor_tau: '-0.01' gives 1 value(s) not >= 0"),
    (["sweep", "--controller", "lqr", "--sensor-noise", "theta=-0.1", "--out", "{t}/o.csv"],
     "sensor_noise theta: '-0.1' gives 1 value(s) not >= 0"),
    (["sweep", "--controller", "lqr", "--sensor-noise", "theta=normal:0:1", "--samples", "50",
      "--out", "{t}/o.csv"],  # draws negative standard deviations (how many: the seed's)
     ("sensor_noise theta: 'normal:0:1' gives", "value(s) not >= 0")),
    (["sweep", "--controller", "lqr", "--sensor-noise", "yaw=0.1", "--out", "{t}/o.csv"],
     "unknown sensor noise channel yaw"),
    (["sweep", "--controller", "lqr", "--sensor-quantum", "s=-1", "--out", "{t}/o.csv"],
     "sensor_quantum s: '-1' gives 1 value(s) not >= 0"),
    (["sweep", "--controller", "lqr", "--sensor-bias", "theta", "--out", "{t}/o.csv"],
     "--sensor-bias expects NAME=VALUE, got 'theta'"),
    (["sweep", "--controller", "lqr", "--delay-steps", "5000", "--out", "{t}/o.csv"],
     "delay_steps: '5000' is beyond the maximum of 1024 periods"),
    (["sweep", "--controller", "lqr", "--delay-steps", "0.5", "--out", "{t}/o.csv"],
     "delay_steps: '0.5' must be a whole number of periods"),
    (["sweep", "--controller", "lqr", "--delay-steps", "-1", "--out", "{t}/o.csv"],
     "delay_steps: '-1' gives 1 value(s) not >= 0"),
    (["sweep", "--controller", "lqr", "--param", "R=0", "--out", "{t}/o.csv"],
     "R: '0' gives 1 value(s) not > 0"),
    (["sweep", "--controller", "lqr", "--param", "d=-0.1:0.5:3", "--out", "{t}/o.csv"],
     "d: '-0.1:0.5:3' gives 1 value(s) not > 0"),
    (["sweep", "--controller", "lqr", "--param", "Mw=-1", "--out", "{t}/o.csv"],
     "Mw: '-1' gives 1 value(s) not >= 0"),
    (["sweep", "--controller", "lqr", "--param", "mass=3", "--out", "{t}/o.csv"],
     "unknown parameter mass"),
    (["sweep", "--controller", "lqr", "--param", "Mp=3", "--mp", "4", "--out", "{t}/o.csv"],
     "give the body mass once: --mp or --param Mp=..., not both"),
    (["sweep", "--controller", "lqr", "--model", "g=0", "--out", "{t}/o.csv"],
     "model g: '0' gives 1 value(s) not > 0"),
    (["sweep", "--controller", "lqr", "--model", "Mp=x", "--out", "{t}/o.csv"],
     "model Mp must be a number, got 'x'"),
    (["sweep", "--controller", "lqr", "--reference", "{t}/missing.csv", "--out", "{t}/o.csv"],
     "waypoint file '{t}/missing.csv' does not exist"),
    (["sweep", "--controller", "lqr", "--reference", "{t}/wp_short.csv", "--out", "{t}/o.csv"],
     "waypoint file '{t}/wp_short.csv': need at least 3 points, got 2"),
    (["sweep", "--controller", "lqr", "--reference", "{t}/wp_back.csv", "--out", "{t}/o.csv"],
     "waypoint file '{t}/wp_back.csv': t must increase strictly; row 3 has t = 1 after 2"),
    (["sweep", "--controller", "lqr", "--reference", "{t}/wp_cols.csv", "--out", "{t}/o.csv"],
     "waypoint file '{t}/wp_cols.csv' needs the columns t, x, y; missing t"),
    (["sweep", "--controller", "lqr", "--reference", "spiral", "--out", "{t}/o.csv"],
     "unknown reference 'spiral'"),
    (["sweep", "--controller", "lqr", "--reference", "circle", "--reference-param", "A=1",
      "--out", "{t}/o.csv"], "unknown parameter of the Circle reference A"),
    (["sweep", "--controller", "lqr", "--reference", "circle", "--reference-param", "radius=0",
      "--out", "{t}/o.csv"], "reference radius: '0' gives 1 value(s) not > 0"),
    (["tune", "--controller", "smc", "--torque-limit", "-1", "--out", "{t}/tu"],
     "torque_limit: '-1' gives 1 value(s) not > 0"),
    (["tune", "--controller", "smc", "--sensor-noise", "phi=-1", "--out", "{t}/tu"],
     "sensor_noise phi: '-1' gives 1 value(s) not >= 0"),
    (["paper", "--torque-limit", "1:5:3", "--out", "{t}/p"],
     "torque_limit: give one value here, not '1:5:3'"),  # one value for the five cases
    (["paper", "--param", "Mp=5", "--out", "{t}/p"],
     "the paper's cases fix the body mass; --param Mp is not for paper"),
    (["sweep", "--controller", "lqr"],
     "the following arguments are required: --out"),  # missing --out
    (["frobnicate"], "invalid choice: 'frobnicate'"),
]


@pytest.mark.parametrize("argv,needle", BAD, ids=[" ".join(a[:4]) for a, _ in BAD])
def test_bad_input_is_one_line_and_exit_2(argv, needle, files, capsys):
    args = [a.replace("{t}", str(files)) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("twsbr: error: "), err
    assert "Traceback" not in err
    for fragment in (needle,) if isinstance(needle, str) else needle:
        assert fragment.replace("{t}", str(files)).lower() in lines[0].lower(), lines[0]


def test_real_process_exit_code(tmp_path):
    r = subprocess.run([sys.executable, "-m", "twsbr_jax.cli", "sweep", "--controller", "lqr",
                        "--mp", "-1", "--out", str(tmp_path / "o.csv")], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()]
    assert r.stderr.startswith("twsbr: error: mp")


NEGATIVE = [  # (controller, flag, a value starting with "-DIGIT" or "NAME=-", its column, values)
    ("lqr", "--disturbance", "-0.5:0.5:3", "disturbance_Nm", [-0.5, 0.0, 0.5]),
    ("lqr", "--theta0", "-0.05:0.05:3", "theta0_rad", [-0.05, 0.0, 0.05]),
    ("smc", "--gain", "c1=-1:1:3", "c1", [-1.0, 0.0, 1.0]),
    ("lqr", "--sensor-bias", "theta=-0.01:0.01:3", "bias_theta_rad", [-0.01, 0.0, 0.01]),
]


@pytest.mark.parametrize("controller", ["lqr", "smc"])
def test_negative_axis_in_both_flag_forms(controller, tmp_path, capsys):
    """``--flag -0.5:0.5:3`` is ``--flag=-0.5:0.5:3`` (argparse took the first for an option):
    the flags of NEGATIVE of one controller in one sweep (one program, not one per flag), each
    spaced, then each joined."""
    import pandas as pd

    cases = [n[1:] for n in NEGATIVE if n[0] == controller]
    argv = ["sweep", "--controller", controller, "--T", "0.02", "--samples", "1"]
    spaced, joined = tmp_path / "spaced.csv", tmp_path / "joined.csv"
    assert main(argv + [a for flag, value, *_ in cases for a in (flag, value)]
                + ["--out", str(spaced)]) == 0, capsys.readouterr().err
    assert main(argv + [f"{flag}={value}" for flag, value, *_ in cases]
                + ["--out", str(joined)]) == 0, capsys.readouterr().err
    assert spaced.read_bytes() == joined.read_bytes()
    df = pd.read_csv(spaced)
    assert len(df) == 3 ** len(cases)
    for _, _, column, values in cases:
        assert sorted(df[column].unique()) == pytest.approx(values)


def test_negative_values_are_joined_only_to_flags_that_take_one():
    from twsbr_jax.cli import build_parser

    join = build_parser().commands.declared["sweep"].parser.join_negative_values
    assert join(["--disturbance", "-0.5:0.5:3", "--theta0", "-.1", "--mp", "-3"]) == \
        ["--disturbance=-0.5:0.5:3", "--theta0=-.1", "--mp=-3"]
    assert join(["--gain", "c1=-1:1:3", "--disturbance=-1:1:3"]) == \
        ["--gain", "c1=-1:1:3", "--disturbance=-1:1:3"]  # nothing to join
    assert join(["--fresh", "-1:1:3"]) == ["--fresh", "-1:1:3"]  # a flag without a value
    assert join(["--theta0", "--", "-1:1:3"]) == ["--theta0", "--", "-1:1:3"]  # not a value
    assert join(["--", "--theta0", "-1:1:3"]) == ["--", "--theta0", "-1:1:3"]  # not an option
    assert join(["--theta", "-1:1:3"]) == ["--theta=-1:1:3"]  # a unique prefix of --theta0


# --- Waypoint paths of any length (issue 24, item 6) -------------------------------------------
# The natural spline solved in O(M) (the Thomas algorithm), evaluated in O(log M) (binary search),
# and bad waypoints rejected at the boundary. A self-contained block: its imports are local.


def _dense_natural_spline(t, y):
    """The former solve, an M x M dense matrix: the reference for small M."""
    import numpy as np

    m, h = len(t), np.diff(t)
    A, rhs = np.zeros((m, m)), np.zeros(m)
    A[0, 0] = A[-1, -1] = 1.0
    for i in range(1, m - 1):
        A[i, i - 1], A[i, i], A[i, i + 1] = h[i - 1], 2.0 * (h[i - 1] + h[i]), h[i]
        rhs[i] = 6.0 * ((y[i + 1] - y[i]) / h[i] - (y[i] - y[i - 1]) / h[i - 1])
    M = np.linalg.solve(A, rhs)
    b = (y[1:] - y[:-1]) / h - h * (2.0 * M[:-1] + M[1:]) / 6.0
    return np.stack([y[:-1], b, 0.5 * M[:-1], (M[1:] - M[:-1]) / (6.0 * h)], axis=1)


@pytest.mark.parametrize("m", [3, 4, 7, 60])
def test_waypoint_spline_matches_the_dense_solve_and_scipy(m):
    """The coefficients agree with the dense solve to round-off and with SciPy's natural cubic
    spline (SciPy: a reference of the tests only); the path between the knots, its velocity and
    acceleration too. Steps below and above 1 s (where the dense solve pivoted)."""
    import jax.numpy as jnp
    import numpy as np
    from scipy.interpolate import CubicSpline

    from twsbr_jax.model.reference import reference_and_rate, waypoints

    rng = np.random.default_rng(m)
    t = np.cumsum(rng.uniform(0.05, 3.0, m)) - 1.0
    xy = rng.normal(size=(2, m))
    w = waypoints(t, *xy)
    for c, v in zip((w.cx, w.cy), xy):
        scale = np.max(np.abs(c), axis=0)
        assert np.all(np.abs(c - _dense_natural_spline(t, v)) <= 1e-14 * scale)
        ref = CubicSpline(t, v, bc_type="natural")
        assert np.all(np.abs(c - ref.c[::-1].T) <= 1e-12 * scale)
    ts = rng.uniform(t[0], t[-1], 20)
    for tt in ts:
        r, rr = reference_and_rate(w, jnp.asarray(tt))
        for got, (i, nu) in zip((r.x, r.y, r.xdot, r.ydot, rr.xdot, rr.ydot),
                                [(0, 0), (1, 0), (0, 1), (1, 1), (0, 2), (1, 2)]):
            want = CubicSpline(t, xy[i], bc_type="natural")(tt, nu)
            assert abs(float(got) - want) <= 1e-12 * (1.0 + abs(want)), (tt, i, nu)


def test_waypoint_path_of_a_million_knots():
    """A 10^6-knot path (1,000 s at 1 kHz; the dense solve would have needed 8 M^2 bytes, 7 TiB)
    is built in O(M) and followed: a short run on it is the run on its first 1,000 knots (the far
    end does not reach back: the spline's influence decays by about 0.27 a knot)."""
    import numpy as np

    import twsbr_jax as tj
    from twsbr_jax.model.reference import Figure8, waypoints

    f8, m = Figure8(), 10**6
    t = np.arange(m) * 1e-3
    x, y = f8.A * np.sin(f8.Omega * t), f8.B * np.sin(2.0 * f8.Omega * t)
    long, short = waypoints(t, x, y), waypoints(t[:1000], x[:1000], y[:1000])
    assert long.cx.shape == long.cy.shape == (m - 1, 4)
    for a, b in ((long.cx, short.cx), (long.cy, short.cy)):
        assert np.all(np.abs(a[:900] - b[:900]) <= 1e-15 * np.max(np.abs(b), axis=0))
    runs = [tj.simulate(tj.LQR, scenario=tj.Scenario(trajectory=w), T=0.05)[0] for w in (long, short)]
    assert not bool(runs[0].fell)
    for f in runs[0]._fields:
        np.testing.assert_allclose(np.asarray(getattr(runs[0], f)), np.asarray(getattr(runs[1], f)),
                                   rtol=1e-12, atol=1e-15, err_msg=f)


BAD_WAYPOINTS = [  # (the rows of a waypoint file after "t,x,y", what its one error line says)
    ("0,0,0\n1,1e300,0\n2,2,0", "x must be finite and within [-100000, 100000] m; row 2 has x = 1e+300"),
    ("0,0,0\n1,0,-2e5\n2,2,0",
     "y must be finite and within [-100000, 100000] m; row 2 has y = -200000.0"),
    ("0,0,0\n1,1,0\n2,nan,0", "x must be finite and within [-100000, 100000] m; row 3 has x = nan"),
    ("0,0,0\n1,1,\n2,2,0", "y must be finite and within [-100000, 100000] m; row 2 has y = nan"),
    ("0,0,0\n1,1,0\ninf,2,0", "t must be finite and within [-1e+09, 1e+09] s; row 3 has t = inf"),
    ("0,0,0\n1,1,0\n1e12,2,0", "t must be finite and within [-1e+09, 1e+09] s; row 3 has t = 1000000000000.0"),
    ("0,0,0\n1e-12,1,0\n1,2,0",
     "consecutive t must be at least 1e-09 s apart; row 2 has t = 1e-12 after 0.0"),
]


@pytest.mark.parametrize("rows,needle", BAD_WAYPOINTS,
                         ids=[n.split(";")[0] for _, n in BAD_WAYPOINTS])
def test_bad_waypoints_are_one_line_and_exit_2(rows, needle, tmp_path, capsys):
    """Absurd coordinates and times are bad input (1e300 m was accepted, and every sample then
    "fell" at the first step with every metric 0): one line naming the file, column and row; the
    library's ``waypoints`` says the same."""
    import re

    import pandas as pd

    from twsbr_jax.model.reference import waypoints

    path = tmp_path / "wp.csv"
    path.write_text("t,x,y\n" + rows + "\n")
    assert main(["sweep", "--controller", "lqr", "--reference", str(path), "--out",
                 str(tmp_path / "o.csv")]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert lines == [f"twsbr: error: waypoint file {str(path)!r}: {needle}"]
    assert not (tmp_path / "o.csv").exists()
    df = pd.read_csv(path)
    with pytest.raises(ValueError, match=f"^waypoints: {re.escape(needle)}$"):
        waypoints(df["t"], df["x"], df["y"])


def test_waypoint_velocity_at_the_ends_is_the_paths():
    """At ``t_0`` (where a path usually starts: the first step) and ``t_last`` the velocity is the
    spline's one-sided derivative, not half of it (``jnp.clip``'s derivative at a bound), and the
    acceleration zero (a natural spline); outside, the end point is held at rest."""
    import jax.numpy as jnp
    import numpy as np

    from twsbr_jax.model.reference import reference_and_rate, waypoints

    t = np.array([0.0, 1.0, 2.5, 3.0])
    w = waypoints(t, [0.0, 0.3, 0.2, 0.5], [0.0, 0.1, 0.4, 0.4])
    h = t[-1] - t[-2]
    first = [c[0, 1] for c in (w.cx, w.cy)]
    last = [c[-1, 1] + 2.0 * c[-1, 2] * h + 3.0 * c[-1, 3] * h**2 for c in (w.cx, w.cy)]
    for tt, want in ((t[0], first), (t[-1], last)):
        r, rr = reference_and_rate(w, jnp.asarray(tt))
        assert [float(r.xdot), float(r.ydot)] == pytest.approx(want, rel=1e-14), tt
        assert abs(float(rr.xdot)) < 1e-14 and abs(float(rr.ydot)) < 1e-14
    for tt, end in ((t[0] - 0.5, (0.0, 0.0)), (t[-1] + 0.5, (0.5, 0.4))):
        r, rr = reference_and_rate(w, jnp.asarray(tt))
        assert float(r.xdot) == float(r.ydot) == float(rr.xdot) == float(rr.ydot) == 0.0
        assert (float(r.x), float(r.y)) == pytest.approx(end, abs=1e-15)
