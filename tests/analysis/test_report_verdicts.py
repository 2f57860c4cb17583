"""Design comparisons (twsbr_jax.analysis.report, ``twsbr report``): a tiny study (two LQR designs,
Table 2's gains and those designed on Table 1's linearisation, T = 1 s, tiny budgets) run once;
its files, an HTML page with no external reference, a second run that reads its records instead
of recomputing them, each verdict against the library function called directly and against the
command its record names, bad input.

Covers: twsbr_jax.analysis.report, twsbr_jax.cli.report, twsbr_jax.viz.report
"""

from __future__ import annotations

import json
import re
import shlex

import pandas as pd
import pytest

import twsbr_jax as tj
from tests.helpers import twsbr_here
from twsbr_jax.analysis import report as rp
from twsbr_jax.cli import report as cli_report

STUDY = """\
title = "tiny comparison"

[uncertainty]
T = "1"
require = "no-fall"  # what the verdicts imply; stated, the Monte-Carlo sweep is Sobol's program
[uncertainty.box]
mp = "uniform:2:4"
param = { R = "uniform:0.09:0.11" }
[uncertainty.distributions]
mp = "truncnormal:3:1:0:inf"
param = { R = "uniform:0.09:0.11" }
[uncertainty.nominal]
mp = "3"
torque-limit = "5"
delay-steps = "1"
sensor-noise = { theta = "0.001", theta_dot = "0.004" }

[budgets]
mc = 64
first-fall = { mass = "0.5:40", mass-tol = 5, corners = 4, budget = 32, realisations = 2 }
margin = { method = "cem", budget = 32, population = 16, k-max = 4, tol = 0.2 }
sensitivity = { metric = "robustness", samples = 8, resamples = 50 }
fall-probability = { method = "mc", budget = 256, batch = 128 }  # the first-fall search's batch: one program
certify = { epsilon = 0.2, confidence = 0.9, budget = 200 }
tracking = { T = 1, realisations = 2 }

[designs.lqr]
controller = "lqr"
gains = "paper"

# the same controller with other gains: the two designs' verdicts share their compiled programs
# (a second controller compiled every verdict's program again, half of the study's time); the
# report treats every design alike, whatever its controller
[designs.nominal]
controller = "lqr"
gains = "nominal"
"""


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    study = d / "study.toml"
    study.write_text(STUDY)
    r = twsbr_here(["report", study, "--out", d / "out"])
    assert r.returncode == 0, r.stderr
    return study, d / "out"


def test_files(done):
    _, out = done
    for name in ("report.md", "report.html", "verdicts.csv", "report.png"):
        assert (out / name).stat().st_size > 0
    rows = pd.read_csv(out / "verdicts.csv")
    assert len(rows) == 2 * len(rp.VERDICTS)
    for row in rows.itertuples():
        rec = json.loads((out / row.record).read_text())
        assert rec["command"] == row.command
        assert rec["command"].startswith("for s in 0 1; do twsbr paper " if row.verdict == "tracking" else "twsbr ")
    md = (out / "report.md").read_text()
    assert "truncnormal:3:1:0:inf" in md and "## Budgets" in md  # the model stated, and the budgets
    said = "paper cases 1-4 at the envelope point, T = 1 s, 2 realisations"
    assert said in md and said in (out / "report.html").read_text()
    assert all(said in t for t in rows[rows.verdict == "tracking"].budget)
    r = twsbr_here(["report", done[0], "--out", out, "--dry-run"])
    assert r.returncode == 0 and f"{len(rows)} jobs, 0 to run" in r.stderr, r.stderr
    assert r.stdout.count("(reused, at most ~") == len(rows)


def test_html_is_self_contained(done):
    page = (done[1] / "report.html").read_text()
    assert "http" not in page and "<script" not in page and "<link" not in page
    srcs = re.findall(r"src='([^']*)'", page)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)


def test_second_run_reads_the_records(done):
    study, out = done
    recs = sorted((out / "records").rglob("*.json"))
    before = {p: p.stat().st_mtime_ns for p in recs}
    r = twsbr_here(["report", study, "--out", out])
    assert r.returncode == 0, r.stderr
    assert f"({len(recs)} read from their records)" in r.stderr
    assert {p: p.stat().st_mtime_ns for p in recs} == before
    # a changed budget reruns that verdict alone
    study2 = study.with_name("study2.toml")
    study2.write_text(STUDY.replace("epsilon = 0.2", "epsilon = 0.3"))
    r = twsbr_here(["report", study2, "--out", out])
    assert r.returncode == 0, r.stderr
    changed = {p for p in recs if p.stat().st_mtime_ns != before[p]}
    assert changed == {out / "records" / d / "certify.json" for d in ("lqr", "nominal")}
    twsbr_here(["report", study, "--out", out])  # as it was, for the other tests


def test_verdicts_equal_the_library(done):
    study, out = done
    designs, unc, b, _, _ = cli_report.build(str(study))
    d = designs[0]
    p = rp.design_plans(d, unc, b)

    def summary(v):
        return json.loads((out / "records" / d.name / f"{v}.json").read_text())["summary"]

    rows = tj.sweep(p.mc)
    assert summary("mc")["falls"] == int(rows["fell"].sum()) and summary("mc")["simulations"] == 64
    ff = tj.first_fall(p.first_fall, b.mass_range, tol=b.mass_tol, search=b.first_fall, corners=b.corners)
    assert summary("first_fall")["first_falling_mass_kg"] == ff.first_falling_mass_kg
    m = tj.margin(p.box, b.margin, k_max=b.k_max, tol=b.margin_tol)
    assert summary("margin")["k"] == m.margin
    assert summary("margin")["smallest_axis_k"] == min(m.per_axis.values())
    fp = tj.fall_probability(p.distributions, b.rare)
    assert [summary("rare")[k] for k in ("p", "lo", "hi")] == [fp.p, *fp.ci95]
    c = tj.certify(p.distributions, b.epsilon, b.confidence, b.certify_budget)
    assert (summary("certify")["verdict"], summary("certify")["upper"]) == (c.verdict, c.upper)
    s = tj.sensitivity(p.distributions, "robustness", b.sobol)
    assert {c: st for c, st, _ in summary("sobol")["top"]} == {k: s.ST[k] for k in s.ST}
    hw = tj.Hardware(torque_limit=5.0, delay_steps=1.0, noise=tj.Channels(theta=0.001, theta_dot=0.004))
    tr = tj.envelope_tracking("lqr", "paper", hw, realisations=2, seed=0, sim=tj.SimOptions(T=1.0))
    assert summary("tracking")["mean_rms_m"] == list(tr.mean_rms_m)
    assert summary("tracking")["rms_tracking_error_m"] == tr.mean_m and summary("tracking")["simulations"] == 8


def test_commands_reproduce_their_records(done):
    out = done[1]
    for v in ("certify", "rare"):
        rec = json.loads((out / "records" / "nominal" / f"{v}.json").read_text())
        r = twsbr_here(shlex.split(rec["command"])[1:])
        assert r.returncode == 0, r.stderr
        got = json.loads(r.stdout)
        if v == "certify":
            assert (got["verdict"], got["upper"], got["simulations"]) == \
                (rec["summary"]["verdict"], rec["summary"]["upper"], rec["summary"]["simulations"])
        else:
            assert (got["p"], got["ci95"]) == (rec["summary"]["p"], [rec["summary"]["lo"], rec["summary"]["hi"]])


@pytest.mark.parametrize("edit, message", [
    (lambda s: s[:s.index("[designs.lqr]")], "no designs"),
    (lambda s: s.replace('gains = "nominal"', 'gains = "/nonexistent/gains.json"'), "design 'nominal'"),
    (lambda s: s.replace('mp = "truncnormal:3:1:0:inf"', 'mp = "2:4:3"'), "verdict"),
    (lambda s: s.replace("epsilon = 0.2", "epsilon = 1.5"), "epsilon must lie in (0, 1)"),
    (lambda s: s.replace("confidence = 0.9", "confidence = 0"), "confidence must lie in (0, 1)"),
    (lambda s: s.replace("[uncertainty]\n", "[uncertainty]\nbogus = 1\n"), "unknown key"),
])
def test_bad_input(tmp_path, edit, message):
    study = tmp_path / "bad.toml"
    study.write_text(edit(STUDY))
    r = twsbr_here(["report", study, "--out", tmp_path / "out"])
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twsbr: error: ") and message in lines[0], r.stderr
    assert not (tmp_path / "out").exists()


def test_a_verdict_a_design_has_not_is_said_in_its_cell():
    # e.g. a margin where the nominal point already falls: recorded as its error, the report goes on
    assert rp.cell("margin", {"error": "the nominal point already violates"}, rp.Budgets()) == \
        "n/a: the nominal point already violates"
