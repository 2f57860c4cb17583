"""Every study-file kind's round trip: a ``[KIND.NAME]`` job of a study file and the same
command line build equal objects (``twsbr_jax.cli.options``: one builder per subcommand, fed by
the parsed flags or by the job's TOML values); and ``python -m twsbr_jax`` is the command line.

Covers: twsbr_jax.cli.bench, twsbr_jax.cli.certify, twsbr_jax.cli.info, twsbr_jax.cli.options,
    twsbr_jax.cli.paper, twsbr_jax.cli.rare, twsbr_jax.cli.replay, twsbr_jax.cli.sensitivity,
    twsbr_jax.cli.study, twsbr_jax.cli.summary, twsbr_jax.cli.sweep, twsbr_jax.cli.tomltext,
    twsbr_jax.cli.tune, twsbr_jax.cli.verify, twsbr_jax.cli.worst
"""

import subprocess
import sys

import pytest
from helpers import same

from twsbr_jax.cli import build_parser
from twsbr_jax.cli import study as _study
from twsbr_jax.cli.options import ArgValues

KINDS = [  # (argv, the same job as a study file's table)
    (["sweep", "--controller", "smc", "--mp", "1:5:2", "--gain", "c1=0.5:2:2", "--param",
      "R=uniform:0.09:0.11", "--samples", "4", "--require", "no-fall", "--columns",
      "rms_tracking_error_m", "--no-linear", "--T", "1", "--fresh", "--out", "{t}/s.csv"],
     'controller = "smc"\nmp = "1:5:2"\ngain = {c1 = "0.5:2:2"}\nparam = {R = "uniform:0.09:0.11"}\n'
     'samples = 4\nrequire = ["no-fall"]\ncolumns = "rms_tracking_error_m"\nno-linear = true\nT = 1\n'
     'fresh = true\nout = "{t}/s.csv"\n'),
    (["map", "--controller", "lqr", "--mp", "1:5:2", "--disturbance", "0:1:2", "--metric",
      "max_abs_theta_deg", "--x", "disturbance_Nm", "--out", "{t}/m"],
     'controller = "lqr"\nmp = "1:5:2"\ndisturbance = "0:1:2"\nmetric = "max_abs_theta_deg"\n'
     'x = "disturbance_Nm"\nout = "{t}/m"\n'),
    (["summary", "{t}/a.csv", "{t}/b.csv", "--by", "controller", "--metrics", "alive_s",
      "--target-width", "0.1", "--out", "{t}/su.csv"],
     'files = ["{t}/a.csv", "{t}/b.csv"]\nby = "controller"\nmetrics = "alive_s"\n'
     'target-width = 0.1\nout = "{t}/su.csv"\n'),
    (["tune", "--controller", "pid", "--objective", "cvar:0.9", "--steps", "3", "--lr", "0.2",
      "--sensor-noise", "theta=0.001", "--eval-samples", "4", "--seeds", "2", "--out", "{t}/tu"],
     'controller = "pid"\nobjective = "cvar:0.9"\nsteps = 3\nlr = 0.2\n'
     'sensor-noise = {theta = 0.001}\neval-samples = 4\nseeds = 2\nout = "{t}/tu"\n'),
    (["tune", "--controller", "smc", "--robust", "--mp", "uniform:0.5:50", "--mass", "40",
      "--torque-limit", "uniform:4:6", "--require", "max_abs_theta_deg<=10", "--rounds", "2",
      "--round-steps", "3", "--method", "random", "--budget", "16", "--search-seed", "3", "--no-eval",
      "--out", "{t}/tr"],
     'controller = "smc"\nrobust = true\nmp = "uniform:0.5:50"\nmass = 40\ntorque-limit = "uniform:4:6"\n'
     'require = ["max_abs_theta_deg<=10"]\nrounds = 2\nround-steps = 3\nmethod = "random"\nbudget = 16\n'
     'search-seed = 3\nno-eval = true\nout = "{t}/tr"\n'),
    (["paper", "--seed", "2", "--T", "5", "--torque-limit", "30", "--reference", "circle",
      "--out", "{t}/p"],
     'seed = 2\nT = 5\ntorque-limit = 30\nreference = "circle"\nout = "{t}/p"\n'),
    (["bench", "--controller", "smc", "--samples", "64", "--repeat", "2", "--json", "--T", "1"],
     'controller = "smc"\nsamples = 64\nrepeat = 2\njson = true\nT = 1\n'),
    (["info", "{t}/s.csv", "--json"], 'file = "{t}/s.csv"\njson = true\n'),
    (["replay", "{t}/s.csv", "--sample", "3", "--format", "parquet", "--decimate", "10"],
     'file = "{t}/s.csv"\nsample = 3\nformat = "parquet"\ndecimate = 10\n'),
    (["worst-case", "--controller", "lqr", "--mp", "uniform:1:5", "--method", "cem", "--budget",
      "64", "--require", "rms_tracking_error_m<=0.1", "--no-baseline", "--out", "{t}/w"],
     'controller = "lqr"\nmp = "uniform:1:5"\nmethod = "cem"\nbudget = 64\n'
     'require = "rms_tracking_error_m<=0.1"\nno-baseline = true\nout = "{t}/w"\n'),
    (["margin", "--controller", "lqr", "--mp", "uniform:1:5", "--k-max", "4", "--tol", "0.01",
      "--no-per-axis", "--json"],
     'controller = "lqr"\nmp = "uniform:1:5"\nk-max = 4\ntol = 0.01\nno-per-axis = true\njson = true\n'),
    (["first-fall", "--controller", "lqr", "--disturbance", "uniform:0:0.5", "--mass", "1:20",
      "--mass-tol", "2", "--corners", "2", "--method", "random", "--budget", "64", "--realisations",
      "4", "--quantile", "0.25", "--json"],
     'controller = "lqr"\ndisturbance = "uniform:0:0.5"\nmass = "1:20"\nmass-tol = 2\ncorners = 2\n'
     'method = "random"\nbudget = 64\nrealisations = 4\nquantile = 0.25\njson = true\n'),
    (["verify", "--controller", "lqr", "--disturbance", "uniform:0:0.5", "--mass", "1:20",
      "--mass-tol", "2", "--corners", "4", "--methods", "cem", "--budget", "32", "--budget-factor",
      "2", "--realisations", "4", "--search-seed", "3", "--stated-mass", "10", "--also-nonlinear",
      "--json", "--out", "{t}/v"],
     'controller = "lqr"\ndisturbance = "uniform:0:0.5"\nmass = "1:20"\nmass-tol = 2\ncorners = 4\n'
     'methods = "cem"\nbudget = 32\nbudget-factor = 2\nrealisations = 4\nsearch-seed = 3\n'
     'stated-mass = 10\nalso-nonlinear = true\njson = true\nout = "{t}/v"\n'),
    (["fall-probability", "--controller", "lqr", "--mp", "uniform:1:5", "--method", "mc",
      "--target-rel-width", "none", "--budget", "500", "--out", "{t}/f"],
     'controller = "lqr"\nmp = "uniform:1:5"\nmethod = "mc"\ntarget-rel-width = "none"\n'
     'budget = 500\nout = "{t}/f"\n'),
    (["certify", "--controller", "lqr", "--mp", "uniform:1:5", "--epsilon", "0.01", "--confidence",
      "0.9", "--budget", "2000", "--method", "sprt", "--indifference", "3", "--batch", "500", "--json",
      "--out", "{t}/c"],
     'controller = "lqr"\nmp = "uniform:1:5"\nepsilon = 0.01\nconfidence = 0.9\nbudget = 2000\n'
     'method = "sprt"\nindifference = 3\nbatch = 500\njson = true\nout = "{t}/c"\n'),
    (["sensitivity", "--controller", "lqr", "--mp", "uniform:1:5", "--disturbance", "uniform:0:1",
      "--samples", "16", "--require", "no-fall", "--dgsm", "--resamples", "10"],
     'controller = "lqr"\nmp = "uniform:1:5"\ndisturbance = "uniform:0:1"\nsamples = 16\n'
     'require = ["no-fall"]\ndgsm = true\nresamples = 10\n'),
]


def test_every_kind_has_its_round_trip():
    kinds = set(build_parser().commands.declared) - {"run", "report"}  # study files of their own
    assert {argv[0] for argv, _ in KINDS} == kinds


@pytest.mark.parametrize("argv,table", KINDS, ids=[k[0][0] for k in KINDS])
def test_a_study_job_builds_the_objects_of_its_command_line(argv, table, tmp_path):
    kind = argv[0]
    argv = [a.replace("{t}", str(tmp_path)) for a in argv]
    (tmp_path / "s.toml").write_text(f"[{kind}.job]\n" + table.replace("{t}", str(tmp_path)))
    job, = _study.Study(tmp_path / "s.toml", build_parser().commands).build()
    args = build_parser().parse_args(argv)
    declared = build_parser().commands.declared[kind]
    direct = declared.build(ArgValues(args, declared.options))
    assert type(job.obj).__name__.endswith("Job")
    assert same(job.obj, direct), (job.obj, direct)
    defaults = declared.build(ArgValues(build_parser().parse_args(argv[:1] + _required(argv)),
                                        declared.options))
    assert not same(direct, defaults)  # the flags given are read


def _required(argv) -> list:
    """The arguments of ``argv`` its subcommand needs (positionals, --controller, the box, a
    certificate's --epsilon)."""
    keep, out, i = {"--controller", "--out", "--sample", "--mp", "--disturbance", "--epsilon"}, [], 1
    while i < len(argv):
        if argv[i] in keep:
            out += argv[i:i + 2]
            i += 2
        elif not argv[i].startswith("-") and not argv[i - 1].startswith("--"):
            out.append(argv[i])
            i += 1
        else:
            i += 1
    return out


def test_python_dash_m_package_is_the_command_line():
    """``python -m twsbr_jax`` (what Python users type) runs ``twsbr``."""
    r = subprocess.run([sys.executable, "-m", "twsbr_jax", "--help"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("usage: twsbr")
    r = subprocess.run([sys.executable, "-m", "twsbr_jax", "sweep", "--controller", "mpc",
                        "--out", "x.csv"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1].startswith("twsbr: error: unknown controller")
