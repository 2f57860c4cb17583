"""Study files (issue 13): ``twsbr run STUDY.toml`` gives the bytes of the same command lines,
``--print-study`` round-trips, and a bad study is one line, exit 2, before anything runs.

Covers: twsbr_jax.cli.bench, twsbr_jax.cli.options, twsbr_jax.cli.paper, twsbr_jax.cli.plans,
    twsbr_jax.cli.run, twsbr_jax.cli.study, twsbr_jax.cli.summary, twsbr_jax.cli.sweep,
    twsbr_jax.cli.tomltext, twsbr_jax.cli.tune, twsbr_jax.sim.programs, twsbr_jax.study.text
"""

import pathlib
import re

import pandas as pd
import pytest
from helpers import same

from twsbr_jax.cli import build_parser, main
from twsbr_jax.cli import study as _study
from twsbr_jax.cli.options import ArgValues, Commands, Parser
from twsbr_jax.sim import programs

STUDY = """\
# a small study: defaults, a sweep, a map and a tuning
[defaults]
T = 1
seed = 3

[sweep.lqr]
controller = "lqr"
mp = "1:5:2"
param = {R = "0.09:0.11:2"}
devices = 1
out = "{t}/study/sweep_lqr.csv"

[map.smc]
controller = "smc"
mp = "1:5:2"
disturbance = "0:1:2"
out = "{t}/study/map"

[tune.smc]
controller = "smc"
samples = 2
steps = 1
mp = "uniform:3:5"
out = "{t}/study/tune"
"""

COMMANDS = [
    ["sweep", "--controller", "lqr", "--mp", "1:5:2", "--param", "R=0.09:0.11:2", "--T", "1",
     "--seed", "3", "--devices", "1", "--out", "{t}/cli/sweep_lqr.csv"],
    ["map", "--controller", "smc", "--mp", "1:5:2", "--disturbance", "0:1:2", "--T", "1",
     "--seed", "3", "--out", "{t}/cli/map"],
    ["tune", "--controller", "smc", "--samples", "2", "--steps", "1", "--mp", "uniform:3:5",
     "--T", "1", "--seed", "3", "--out", "{t}/cli/tune"],
]


def _errors(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("twsbr: note")]


def test_study_gives_the_bytes_of_its_command_lines(tmp_path, capsys):
    study = tmp_path / "study.toml"
    study.write_text(STUDY.replace("{t}", str(tmp_path)))
    assert main(["run", str(study)]) == 0
    for argv in COMMANDS:
        assert main([a.replace("{t}", str(tmp_path)) for a in argv]) == 0
    capsys.readouterr()
    stem = "map/map_smc_paper_Mp_kg_disturbance_Nm"  # controller, gain set, x, y
    same = ["sweep_lqr.csv", f"{stem}.csv", f"{stem}_summary.csv", f"{stem}_rms_tracking_error_m.png",
            "tune/tuned_gains.json", "tune/tuning_eval.csv"]
    for f in same:
        a, b = (tmp_path / d / f for d in ("study", "cli"))
        assert a.read_bytes() == b.read_bytes(), f
    # tuning.csv: the same but for wall_s, the time each step took
    a, b = (pd.read_csv(tmp_path / d / "tune" / "tuning.csv").drop(columns="wall_s")
            for d in ("study", "cli"))
    pd.testing.assert_frame_equal(a, b, check_exact=True)


PRINTED = [
    ["sweep", "--controller", "lqr", "--mp", "1:5:2", "--require", "no-fall", "--require",
     "rms_tracking_error_m<=0.1", "--columns", "rms_tracking_error_m,alive_s", "--no-linear",
     "--T", "1", "--out", "{t}/data.parquet/"],
    ["sweep", "--controller", "smc", "--mp", "1:5:2", "--gain", "c1=0.5:2:2", "--gain",
     "eta2=3", "--sensor-noise", "theta=0.001", "--torque-limit", "20", "--fresh", "--T", "1",
     "--out", "{t}/printed.csv"],
    ["map", "--controller", "lqr", "--metric", "max_abs_theta_deg", "--param", "R=0.1",
     "--reference", "circle", "--reference-param", "radius=2", "--out", "{t}/m"],
    ["tune", "--controller", "pid", "--objective", "cvar:0.9", "--no-eval", "--eval-T", "2",
     "--out", "{t}/tu"],
    ["paper", "--gains", "{t}/a.json", "--gains", "{t}/b.json", "--seed", "2", "--out", "{t}/p"],
    ["bench", "--controller", "smc", "--json", "--samples", "64"],
]


@pytest.mark.parametrize("argv", PRINTED, ids=[a[0] for a in PRINTED])
def test_print_study_builds_the_same_objects_as_the_command_line(argv, tmp_path, capsys):
    """A study job is the objects its command line's builder makes of its flags."""
    argv = [a.replace("{t}", str(tmp_path)) for a in argv]
    assert main(argv + ["--print-study"]) == 0
    text = capsys.readouterr().out
    assert not list(tmp_path.iterdir())  # printed, nothing run
    assert "quiet" not in text  # --quiet acts on the command line (it printed quiet = false once)
    path = tmp_path / "printed.toml"
    path.write_text(text)
    job, = _study.Study(path, build_parser().commands).build()
    direct = build_parser().parse_args(argv)
    assert job.invocation["study"] == text and job.invocation["job"] == job.label
    assert same(job.obj, built(direct))


def built(args):
    """The objects the command line ``args`` is made into."""
    declared = build_parser().commands.declared[args.command]
    return declared.build(ArgValues(args, declared.options))


def test_printed_study_runs_as_the_command_line(tmp_path, capsys):
    argv = ["sweep", "--controller", "lqr", "--mp", "1:4:2", "--torque-limit", "30",
            "--T", "1", "--devices", "1"]  # one device: one program, not one per device
    assert main(argv + ["--out", str(tmp_path / "cli.csv")]) == 0
    assert main(argv + ["--out", str(tmp_path / "run.csv"), "--print-study"]) == 0
    (tmp_path / "s.toml").write_text(capsys.readouterr().out)
    assert main(["run", str(tmp_path / "s.toml")]) == 0
    assert (tmp_path / "run.csv").read_bytes() == (tmp_path / "cli.csv").read_bytes()


def test_a_negative_grid_runs_as_the_command_line(tmp_path, capsys):
    """``disturbance = "-0.5:0.5:3"`` becomes ``--disturbance -0.5:0.5:3``, which the parser
    joins (argparse took a negative grid for an option)."""
    study = tmp_path / "s.toml"
    # T = 1 s, 3 samples, one device: the program of STUDY's LQR sweep (4 samples), compiled above
    study.write_text(f'[sweep.neg]\ncontroller = "lqr"\ndisturbance = "-0.5:0.5:3"\nT = 1\n'
                     f'devices = 1\nout = "{tmp_path}/run.csv"\n')
    assert main(["sweep", "--controller", "lqr", "--disturbance=-0.5:0.5:3", "--T", "1",
                 "--devices", "1", "--out", str(tmp_path / "cli.csv")]) == 0
    assert main(["run", str(study)]) == 0, capsys.readouterr().err
    assert (tmp_path / "run.csv").read_bytes() == (tmp_path / "cli.csv").read_bytes()
    assert sorted(pd.read_csv(tmp_path / "run.csv").disturbance_Nm) == [-0.5, 0.0, 0.5]


GOOD_JOB = """\
[sweep.first]
controller = "lqr"
T = 1
out = "{t}/first.csv"
"""

BAD = [  # (study text after GOOD_JOB, the line named, what the message says)
    ('[sweep.lqr]\ncontroller = "lqr"\nmq = "3"\nout = "{t}/o.csv"\n', 8,
     "[sweep.lqr] mq: unknown key"),
    ('[sweep.lqr]\ncontroller = "lqr"\nmp = "1:2:x"\nout = "{t}/o.csv"\n', 8,
     "[sweep.lqr] mp: COUNT 'x'"),
    ('[sweep.lqr]\ncontroller = "lqr"\nfresh = 3\nout = "{t}/o.csv"\n', 8,
     "[sweep.lqr] fresh: expects true or false"),
    ('[sweep.lqr]\ncontroller = "lqr"\nmp = {a = 1}\nout = "{t}/o.csv"\n', 8,
     "[sweep.lqr] mp: expects a string or a number"),
    ('[sweep.lqr]\ncontroller = "mpc"\nout = "{t}/o.csv"\n', 7,
     "[sweep.lqr] controller: unknown controller"),
    ('[sweep.lqr]\ncontroller = "lqr"\nout = "{t}/o.csv"\n[sweep.lqr.param]\nR = "-1"\n', 10,
     "[sweep.lqr] param: R: '-1' gives 1 value(s) not > 0"),
    ('[map.smc]\ncontroller = "smc"\nmetric = "joy"\nout = "{t}/m"\n', 8,
     "[map.smc] metric: unknown metric"),
    ('[sweep.lqr]\ncontroller = "lqr"\ncolumns = "joy"\nout = "{t}/d/"\n', 8,
     "[sweep.lqr] columns: unknown metric joy"),
    ('[sweep.lqr]\ncontroller = "lqr"\nrequire = ["no-fall", "joy<=1"]\nout = "{t}/d/"\n', 8,
     "[sweep.lqr] require: "),
    ('[tune.smc]\ncontroller = "smc"\nsteps = 0\nout = "{t}/tu"\n', 8, "[tune.smc] steps: steps must be at least 1"),
    ('[sweep.lqr]\ncontroller = "lqr"\n', 6, "[sweep.lqr] the following arguments are required: --out"),
    ('[swoop.lqr]\ncontroller = "lqr"\n', 6, "unknown job kind 'swoop'"),
    ('[run.again]\nstudy = "x.toml"\n', 6, "unknown job kind 'run'"),
    ('[sweep.lqr]\ncontroller = "lqr\nout = "{t}/o.csv"\n', 7, "invalid TOML"),
]


@pytest.mark.parametrize("text,line,what", BAD, ids=[b[2].split(":")[0] for b in BAD])
def test_bad_study_is_one_line_exit_2_and_nothing_runs(text, line, what, tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text((GOOD_JOB + "\n" + text).replace("{t}", str(tmp_path)))
    compiled = programs.compile_count()
    assert main(["run", str(study)]) == 2
    lines = _errors(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith(f"twsbr: error: {study}:{line}: "), lines
    assert what in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]  # nothing written
    assert programs.compile_count() == compiled  # nothing compiled


SHARED = [  # (study text, the line named, the message after "[KIND.NAME] out: ")
    ('[sweep.a]\ncontroller = "lqr"\nout = "{t}/x.csv"\n\n'
     '[sweep.b]\ncontroller = "smc"\nout = "{t}/./x.csv"\n', 7,
     "[sweep.b] out: '{t}/./x.csv' is also the output of [sweep.a] (line 3)"),
    ('[defaults.sweep]\nout = "{t}/x.csv"\n\n[sweep.a]\ncontroller = "lqr"\n\n'
     '[sweep.b]\ncontroller = "smc"\n', 2,
     "[sweep.b] out: '{t}/x.csv' is also the output of [sweep.a] (line 2)"),
    ('[sweep.a]\ncontroller = "lqr"\nout = "{t}/x.csv"\n\n'
     '[summary.a]\nfiles = ["{t}/x.csv"]\nout = "{t}/x.csv"\n', 7,
     "[summary.a] out: '{t}/x.csv' is also the output of [sweep.a] (line 3)"),
    ('[map.a]\ncontroller = "smc"\nmp = "1:5:2"\nout = "{t}/m"\n\n'
     '[map.b]\ncontroller = "smc"\nmp = "2:6:2"\nout = "{t}/m/"\n', 9,
     "[map.b] out: '{t}/m/' is also the output of [map.a] (line 4)"),
    ('[tune.a]\ncontroller = "smc"\nout = "{t}/tu"\n\n'
     '[tune.b]\ncontroller = "pid"\nout = "{t}/tu"\n', 7,
     "[tune.b] out: '{t}/tu' is also the output of [tune.a] (line 3)"),
]


@pytest.mark.parametrize("check", [False, True], ids=["run", "check"])
@pytest.mark.parametrize("text,line,what", SHARED, ids=["sweeps", "defaults", "summary", "maps",
                                                        "tunings"])
def test_jobs_sharing_an_output_are_refused(text, line, what, check, tmp_path, capsys):
    """The second job would replace the first's files: refused before the first runs."""
    study = tmp_path / "s.toml"
    study.write_text(text.replace("{t}", str(tmp_path)))
    assert main(["run", str(study)] + (["--check"] if check else [])) == 2
    lines = _errors(capsys.readouterr().err)
    assert lines == [f"twsbr: error: {study}:{line}: {what.replace('{t}', str(tmp_path))}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]  # nothing written


def test_jobs_writing_other_files_of_one_directory_are_accepted(tmp_path, capsys):
    """Maps of two controllers, a paper run and a tuning name their files apart."""
    study = tmp_path / "s.toml"
    study.write_text(f"""[defaults]\nT = 0.02\nout = "{tmp_path}/d"\n
[map.lqr]\ncontroller = "lqr"\nmp = "1:5:2"\n
[map.smc]\ncontroller = "smc"\nmp = "1:5:2"\n
[paper.p]\n
[tune.t]\ncontroller = "smc"\n
[sweep.s]\ncontroller = "lqr"\nout = "{tmp_path}/d/s.csv"\n""")
    assert main(["run", str(study), "--check"]) == 0, capsys.readouterr().err
    assert "5 jobs checked" in capsys.readouterr().err


def test_missing_study_file_and_defaults_no_job_takes(tmp_path, capsys):
    assert main(["run", str(tmp_path / "none.toml")]) == 2
    lines = _errors(capsys.readouterr().err)
    assert lines == [f"twsbr: error: {tmp_path / 'none.toml'}: no such study file"]
    study = tmp_path / "s.toml"
    study.write_text("[defaults]\nmetric = 'fell'\n\n" + GOOD_JOB.replace("{t}", str(tmp_path)))
    assert main(["run", str(study)]) == 2
    lines = _errors(capsys.readouterr().err)
    assert lines == [f"twsbr: error: {study}:2: metric: no job of this study accepts it"]


def test_keys_are_the_declared_options():
    """Every long flag that a subcommand's help shows (but run's, --help, --print-study and
    --quiet) is a key of its jobs, spelled either way, and every key is such a flag."""
    for kind, declared in build_parser().commands.declared.items():
        if kind in ("run", "report"):  # study files of their own
            continue
        shown = set(re.findall(r"^  (?:-\w, )?(--[\w-]+)", declared.parser.format_help(), re.M))
        shown -= {"--help", "--print-study", "--quiet"}
        keys = _study.job_keys(declared)
        assert {f"--{k}" for k, o in keys.items() if o.kind != "positional"} == shown, kind
    assert _study._norm("torque_limit") == "torque-limit"


def test_jobs_run_in_file_order_with_kind_defaults(tmp_path):
    text = ("[defaults]\nT = 1\n[defaults.sweep]\nT = 2\n"
            "[sweep.a]\ncontroller = 'lqr'\nout = 'a.csv'\n"
            "[map.b]\ncontroller = 'lqr'\nout = 'b'\n"
            "[sweep.c]\ncontroller = 'smc'\nT = 3\nout = 'c.csv'\n")
    (tmp_path / "s.toml").write_text(text)
    jobs = _study.Study(tmp_path / "s.toml", build_parser().commands).build()
    assert [(j.kind, j.name, j.obj.plan.sim.T) for j in jobs] == [("sweep", "a", 2.0), ("map", "b", 1.0),
                                                                   ("sweep", "c", 3.0)]
    assert pathlib.Path(jobs[0].obj.out) == pathlib.Path("a.csv")  # relative to the cwd


def test_a_new_subcommand_gets_its_keys_and_positional_arrays(tmp_path):
    """The dispatcher knows no list of kinds: a subcommand with a positional FILE... works."""
    parser = Parser(prog="t")
    commands = Commands(parser.add_subparsers(dest="command", required=True, parser_class=Parser))
    p = commands.add("summary", help="")
    p.add("files", nargs="+", metavar="FILE")
    p.add("--by", default=None)
    p.add("--sensor-noise", action="append", default=[], metavar="CHANNEL=AXIS")
    p.job(lambda v: (v.items("files"), v.text("by"), v.entries("sensor-noise")),
          lambda job, **kw: None)
    (tmp_path / "s.toml").write_text("[summary.all]\nfiles = ['a.csv', '-b.csv']\nby = 'gains'\n"
                                     "[summary.all.sensor-noise]\ntheta = 0.01\n")
    job, = _study.Study(tmp_path / "s.toml", commands).build()
    assert job.obj == (["a.csv", "-b.csv"], "gains", {"theta": "0.01"})
    args = parser.parse_args(["summary", "a.csv", "--by", "gains", "--sensor-noise", "theta=0.01"])
    assert p.build(ArgValues(args, p.options)) == (["a.csv"], "gains", {"theta": "0.01"})


BY_KEY = [  # (study text, the line named, what the message says): the line is the key's
    # a bad value given in [defaults] names the defaults' line, for the job that takes it
    ('[defaults]\nT = -1\n\n[sweep.a]\ncontroller = "lqr"\nout = "{t}/a.csv"\n', 2,
     "[sweep.a] T: T must be positive"),
    ('[defaults.sweep]\nmp = "3:1:2"\n\n[sweep.a]\ncontroller = "lqr"\nout = "{t}/a.csv"\n', 2,
     "[sweep.a] mp: grid '3:1:2' needs LO < HI"),
    # a bad mp axis on line 6, after other keys
    ('[sweep.a]\ncontroller = "lqr"\nT = 0.05\ndisturbance = "0:1:2"\nout = "{t}/a.csv"\n'
     'mp = "uniform:5:1"\n', 6, "[sweep.a] mp: 'uniform:5:1' needs LO < HI"),
    # an unknown gain name for the controller: the gain table's key line, or the inline table's
    ('[sweep.a]\ncontroller = "lqr"\nout = "{t}/a.csv"\n\n[sweep.a.gain]\nk_scale = "0.5:1:2"\n'
     'c1 = "1:2:2"\n', 7, "[sweep.a] gain: unknown gain axis c1 for lqr; choose from k_scale"),
    ('[sweep.a]\ncontroller = "smc"\ngain = {c1 = 1, k_scale = 2}\nout = "{t}/a.csv"\n', 3,
     "[sweep.a] gain: unknown gain axis k_scale for smc"),
    # fine as text, bad for this controller: a gain set LQR does not have
    ('[sweep.a]\ncontroller = "lqr"\ngains = "search"\nout = "{t}/a.csv"\n', 3,
     "[sweep.a] gains:"),
    # a range the whole plan checks: a negative radius drawn from a normal axis
    ('[sweep.a]\ncontroller = "lqr"\nsamples = 20\nout = "{t}/a.csv"\n[sweep.a.param]\n'
     'Mw = 1\nR = "normal:0.1:1"\n', 7, "[sweep.a] param: R: 'normal:0.1:1' gives"),
    # two keys together: T below dt names T (here from [defaults]), a mass given twice the second
    ('[defaults]\nT = 0.0005\n[sweep.a]\ncontroller = "lqr"\nout = "{t}/a.csv"\n', 2,
     "[sweep.a] T: T (0.0005 s) must be at least dt"),
    ('[sweep.a]\ncontroller = "lqr"\nmp = 3\nparam = {Mp = 4}\nout = "{t}/a.csv"\n', 4,
     "[sweep.a] param: give the body mass once"),
    ('[map.a]\ncontroller = "lqr"\nmp = "1:2:2"\ny = "Mp_kg"\nx = "mp"\nout = "{t}/m"\n', 4,
     "[map.a] y: the map's two axes are both Mp_kg"),
    # a kind without typed objects: the key that fails its check alone, from [defaults] too
    ('[defaults]\nseed = -1\n\n[tune.t]\ncontroller = "smc"\nout = "{t}/tu"\n', 2,
     "[tune.t] seed: seed must be at least 0"),
]


@pytest.mark.parametrize("check", [False, True], ids=["run", "check"])
@pytest.mark.parametrize("text,line,what", BY_KEY, ids=[f"{i}" for i in range(len(BY_KEY))])
def test_an_error_names_the_line_its_key_was_read_from(text, line, what, check, tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(text.replace("{t}", str(tmp_path)))
    compiled = programs.compile_count()
    assert main(["run", str(study)] + (["--check"] if check else [])) == 2
    lines = _errors(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith(f"twsbr: error: {study}:{line}: {what}"), lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]  # nothing written
    assert programs.compile_count() == compiled  # nothing compiled


def test_the_line_is_found_from_the_key_not_from_the_message(tmp_path, capsys, monkeypatch):
    """A converter whose message names other keys (or none) still names its own key's line."""
    from twsbr_jax.study import text as _text

    def reworded(text):
        raise ValueError(f"disturbance and seed: T out of range for {text!r}")

    monkeypatch.setitem(_text.CONVERTERS, "mp", reworded)
    study = tmp_path / "s.toml"
    study.write_text(f'[defaults]\nseed = 1\n[sweep.a]\ncontroller = "lqr"\ndisturbance = 0\n'
                     f'T = 0.05\nmp = "1:2:2"\nout = "{tmp_path}/a.csv"\n')
    assert main(["run", str(study)]) == 2
    lines = _errors(capsys.readouterr().err)
    assert lines == [f"twsbr: error: {study}:7: [sweep.a] mp: disturbance and seed: T out of "
                     "range for '1:2:2'"]


def test_a_study_sweep_gives_the_bytes_of_its_command_line(tmp_path, capsys):
    """Numbers, tables and defaults of a study job against the same flags."""
    study = tmp_path / "s.toml"
    study.write_text(f'[defaults]\nT = 0.05\n[sweep.a]\ncontroller = "smc"\nmp = 2\n'
                     f'disturbance = "0:0.5:2"\nseed = 2\nsamples = 2\ntorque-limit = 30\n'
                     f'out = "{tmp_path}/run.csv"\n[sweep.a.param]\nR = "uniform:0.09:0.11"\n'
                     f'[sweep.a.gain]\nc1 = 1.5\n[sweep.a.sensor-noise]\ntheta = 0.001\n')
    assert main(["run", str(study)]) == 0, capsys.readouterr().err
    assert main(["sweep", "--controller", "smc", "--mp", "2", "--disturbance", "0:0.5:2",
                 "--seed", "2", "--samples", "2", "--torque-limit", "30", "--T", "0.05",
                 "--param", "R=uniform:0.09:0.11", "--gain", "c1=1.5", "--sensor-noise",
                 "theta=0.001", "--out", str(tmp_path / "cli.csv")]) == 0
    assert (tmp_path / "run.csv").read_bytes() == (tmp_path / "cli.csv").read_bytes()
