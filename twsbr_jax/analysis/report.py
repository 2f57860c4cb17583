"""One page that compares designs (docs/report.md): a list of designs (controller + gains)
under one stated uncertainty model, the verdict suite in one table.

**The uncertainty model** (:class:`Uncertainty`) is stated once, as the sweep flags' texts
(:func:`~twsbr_jax.study.text.plan_from_text`'s keywords): ``box`` (the worst cases: the margin;
the first falling mass under the box without its body mass, which it bisects), ``distributions``
(the probabilities: Monte-Carlo, Sobol', rare event, certificate), ``nominal`` (the envelope's
point where tracking is measured: its hardware and plant values but the body mass, which the
paper's cases set), the horizon ``T``, ``dt``, the requirements and the seed.
Each design's plans are made of it and the design's controller and gains alone.

**The verdicts** (:data:`VERDICTS`), each the library function called on those plans with the
budget of :class:`Budgets`:

* ``tracking``: :func:`~twsbr_jax.envelope_tracking` at the nominal point's hardware (the
  envelope's point): the paper's cases 1-4 over ``Budgets.tracking_T`` (150 s) and
  ``Budgets.tracking_realisations`` (4) noise realisations, the mean RMS tracking error of the
  cases that stand, the cases that fall named;
* ``mc``: :func:`~twsbr_jax.sweep` of ``Budgets.mc`` draws of the distributions, the fall share
  with its Wilson 95 % interval;
* ``first_fall``: :func:`~twsbr_jax.first_fall` of the box (the first falling mass, worst point);
* ``margin``: :func:`~twsbr_jax.margin` of the box (k* and the smallest per-axis margin);
* ``sobol``: :func:`~twsbr_jax.sensitivity` of ``Budgets.sobol_output`` (the three largest total
  indices with their bootstrap 95 % half-widths);
* ``rare``: :func:`~twsbr_jax.fall_probability` with ``Budgets.rare``;
* ``certify``: :func:`~twsbr_jax.certify` at ``Budgets.epsilon``, ``Budgets.confidence``.

**Records.** Each verdict of each design is a job whose record is
``out/records/<design>/<verdict>.json``: its summary, the whole result, the ``twsbr`` command that
reproduces it and the digest of its inputs (the design, the uncertainty texts, the verdict's
budget, a gains file's bytes, the package's version). A record whose digest matches is read, not
recomputed: an interrupted report started again goes on where it stopped.
"""

from __future__ import annotations

import base64
import csv
import dataclasses
import hashlib
import html
import json
import math
import pathlib
import re
import shlex
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

from tqdm.auto import tqdm

from twsbr_jax.analysis.certify import Certificate, certify
from twsbr_jax.analysis.certify import check as certify_check
from twsbr_jax.analysis.estimators.options import RareSearch
from twsbr_jax.analysis.first_fall import CORNERS, default_search, first_fall
from twsbr_jax.analysis.first_fall import check as first_fall_check
from twsbr_jax.analysis.inputs import plan_inputs
from twsbr_jax.analysis.margin import margin
from twsbr_jax.analysis.rare import fall_inputs, fall_probability
from twsbr_jax.analysis.search import Search
from twsbr_jax.analysis.sensitivity import Sobol, check_output, sensitivity, sensitivity_inputs
from twsbr_jax.analysis.tracking import TRACKING_CASES, envelope_tracking, fixed_tree
from twsbr_jax.core import validate
from twsbr_jax.core.version import __version__
from twsbr_jax.io.provenance import jsonable
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.study.stats import wilson_interval
from twsbr_jax.study.sweep import sweep
from twsbr_jax.study.text import plan_from_text
from twsbr_jax.viz.report import report_figure

__all__ = ["Design", "Uncertainty", "Budgets", "Plans", "VERDICTS", "design_plans", "report",
           "run_verdict", "verdict_command", "check_report", "job_digest", "read_record", "report_jobs",
           "Report", "Job", "simulations_bound", "seconds_per_simulation"]


class Design(NamedTuple):
    """A design: a name (a record folder's), a controller and its gains (a gain-set name or a
    gains file, as ``--gains`` takes them)."""

    name: str
    controller: str
    gains: str = "paper"


class Uncertainty(NamedTuple):
    """The one uncertainty model of a report, as sweep texts (module docstring)."""

    box: Mapping[str, Any]
    distributions: Mapping[str, Any]
    nominal: Mapping[str, Any] = {}
    T: str = "2"
    dt: str = "0.001"
    requirements: tuple[str, ...] = ()
    seed: str = "0"

    def lines(self) -> list[str]:
        """The model in words, one line each (what the report prints)."""
        def flags(d):
            return " ".join(_space_flags(d)) or "(the nominal values)"
        reqs = ", ".join(self.requirements) or "no-fall"
        return [f"horizon T = {self.T} s, dt = {self.dt} s, seed {self.seed}; requirements: {reqs}",
                f"box (worst cases: margin; first falling mass: the box but the body mass, which it "
                f"bisects): {flags(self.box)}",
                f"distributions (probabilities, Sobol', certificate): {flags(self.distributions)}",
                f"nominal (tracking): {flags(self.nominal)}"]


class Budgets(NamedTuple):
    """Each verdict's budget (the defaults are small: a report states its own)."""

    mc: int = 1000  # Monte-Carlo draws of the distributions
    mass_range: tuple[float, float] = (0.5, 100.0)
    mass_tol: float = 0.25
    first_fall: Search = default_search()
    corners: int = CORNERS
    margin: Search = Search()
    k_max: float = 100.0
    margin_tol: float = 1e-3
    sobol: Sobol = Sobol()
    sobol_output: str = "robustness"
    rare: RareSearch = RareSearch()
    epsilon: float = 1e-3
    confidence: float = 0.999
    certify_budget: int = 10000
    certify_method: str = "cp"
    tracking_T: float = 150.0  # the tracking verdict's horizon [s] (the paper's)
    tracking_realisations: int = 4  # its sensor-noise realisations of each case


class Plans(NamedTuple):
    """A design's plans under the uncertainty model."""

    nominal: SweepPlan
    mc: SweepPlan
    box: SweepPlan
    distributions: SweepPlan
    first_fall: SweepPlan  # the box without the body mass (what first-fall bisects)


def _plan(design: Design, unc: Uncertainty, space: Mapping[str, Any], samples: int = 1) -> SweepPlan:
    return plan_from_text(design.controller, gains=design.gains, samples=str(samples), seed=unc.seed,
                          T=unc.T, dt=unc.dt, requirements=tuple(unc.requirements), **dict(space))


def _without_mass(space: Mapping[str, Any]) -> dict:
    return {k: v for k, v in space.items() if k != "mp"}


def design_plans(design: Design, unc: Uncertainty, budgets: Budgets) -> Plans:
    """The design's plans: the nominal point, ``budgets.mc`` draws of the distributions, the box
    and the distributions (one sample: each analysis draws its own)."""
    try:
        return Plans(_plan(design, unc, unc.nominal), _plan(design, unc, unc.distributions, budgets.mc),
                     _plan(design, unc, unc.box), _plan(design, unc, unc.distributions),
                     _plan(design, unc, _without_mass(unc.box)))
    except (ValueError, OSError) as e:
        raise ValueError(f"design {design.name!r} ({design.controller}, gains {design.gains}): {e}") from None


def _tracking(p: Plans, b: Budgets) -> tuple[dict, dict]:
    plan = p.nominal
    space = plan.space
    hardware = space.hardware if space.hardware is not None else space.scenario.hardware
    gains = plan.gains.name if plan.gains.values is None else plan.gains.values
    sim = dataclasses.replace(plan.sim, T=b.tracking_T)
    r = envelope_tracking(plan.controller, gains, fixed_tree(hardware), realisations=b.tracking_realisations,
                          seed=plan.seed, sim=sim, plant_params=fixed_tree(space.plant), model=plan.model)
    s = {"rms_tracking_error_m": r.mean_m, "fell": bool(any(r.fell)), "fallen": list(r.fallen),
         "cases": list(r.cases), "mean_rms_m": list(r.mean_rms_m), "max_rms_m": list(r.max_rms_m),
         "realisations": r.realisations, "T": r.T, "simulations": r.simulations}
    return s, jsonable(r.to_json())


def _mc(p: Plans, b: Budgets) -> tuple[dict, dict]:
    rows = sweep(p.mc)
    k, n = int(rows["fell"].sum()), len(rows)
    lo, hi = wilson_interval(k, n)
    return {"p": k / n, "lo": lo, "hi": hi, "falls": k, "simulations": n}, {"fell": k, "samples": n}


def _first_fall(p: Plans, b: Budgets) -> tuple[dict, dict]:
    r = first_fall(p.first_fall, b.mass_range, tol=b.mass_tol, search=b.first_fall, corners=b.corners)
    point = None if r.at_first is None else r.at_first.point
    return ({"first_falling_mass_kg": r.first_falling_mass_kg, "last_safe_mass_kg": r.last_safe_mass_kg,
             "point": jsonable(point), "simulations": r.simulations}, jsonable(r.to_json()))


def _margin(p: Plans, b: Budgets) -> tuple[dict, dict]:
    r = margin(p.box, b.margin, k_max=b.k_max, tol=b.margin_tol)
    axis = min(r.per_axis, key=lambda c: r.per_axis[c]) if r.per_axis else None
    return ({"k": r.margin, "bounded": r.bounded, "smallest_axis": axis,
             "smallest_axis_k": None if axis is None else r.per_axis[axis], "simulations": r.simulations},
            jsonable(r.to_json()))


def _sobol(p: Plans, b: Budgets) -> tuple[dict, dict]:
    r = sensitivity(p.distributions, b.sobol_output, b.sobol)
    top = sorted(r.ST, key=lambda c: -r.ST[c])[:3]
    res = {"output": r.output, "S1": r.S1, "ST": r.ST, "S1_conf": r.S1_conf, "ST_conf": r.ST_conf,
           "samples": r.samples, "simulations": r.simulations, "mean": r.mean, "variance": r.variance}
    return ({"top": [[c, float(r.ST[c]), float(r.ST_conf[c])] for c in top], "simulations": r.simulations},
            jsonable(res))


def _rare(p: Plans, b: Budgets) -> tuple[dict, dict]:
    r = fall_probability(p.distributions, b.rare)
    return ({"p": r.p, "lo": r.ci95[0], "hi": r.ci95[1], "method": r.method, "converged": r.converged,
             "simulations": r.simulations}, jsonable(r.to_json()))


def _certify(p: Plans, b: Budgets) -> tuple[dict, dict]:
    c: Certificate = certify(p.distributions, b.epsilon, b.confidence, b.certify_budget, b.certify_method)
    return ({"verdict": c.verdict, "epsilon": c.epsilon, "confidence": c.confidence, "upper": c.upper,
             "lower": c.lower, "simulations": c.simulations, "violations": c.violations},
            jsonable(c.to_json()))


#: verdict name -> the function computing its (summary, result) from a design's plans
VERDICTS: dict[str, Callable[[Plans, Budgets], tuple[dict, dict]]] = {
    "tracking": _tracking, "mc": _mc, "first_fall": _first_fall, "margin": _margin, "sobol": _sobol,
    "rare": _rare, "certify": _certify}


def run_verdict(verdict: str, design: Design, unc: Uncertainty, budgets: Budgets) -> tuple[dict, dict]:
    """One verdict of one design, computed (no record read or written)."""
    return VERDICTS[verdict](design_plans(design, unc, budgets), budgets)


#: the space keywords that are tables of NAME=AXIS, and their flags
_TABLES = {"params": "--param", "gain_axes": "--gain", "sensor_noise": "--sensor-noise",
           "sensor_bias": "--sensor-bias", "sensor_quantum": "--sensor-quantum",
           "reference_params": "--reference-param"}


def _text(x) -> str:
    return "none" if x is None else f"{x:g}" if isinstance(x, float) else str(x)


def _space_flags(space: Mapping[str, Any]) -> list[str]:
    out: list[str] = []
    for k, v in space.items():
        if k in _TABLES:
            for name, axis in dict(v).items():
                out += [_TABLES[k], f"{name}={axis}"]
        else:
            out += ["--" + k.replace("_", "-"), _text(v)]
    return out


def _search_flags(s: Search, spread: bool = True) -> list[str]:
    out = ["--method", s.method, "--budget", str(s.budget), "--population", str(s.population),
           "--realisations", str(s.realisations), *(["--spread", str(s.spread)] if spread else []),
           "--search-seed", str(s.seed)]
    return out + ([] if s.quantile is None else ["--quantile", _text(s.quantile)])


def _verdict_flags(verdict: str, b: Budgets, record: pathlib.Path) -> tuple[str, str, list[str]]:
    """(subcommand, which space, its own flags) of a verdict's reproducing command."""
    r, o = b.rare, b.sobol
    table: dict[str, tuple[str, str, list[str]]] = {
        "mc": ("sweep", "distributions", ["--samples", str(b.mc), "--out", str(record.with_suffix(".csv"))]),
        "first_fall": ("first-fall", "first_fall", ["--mass", f"{b.mass_range[0]:g}:{b.mass_range[1]:g}",
                                             "--mass-tol", _text(b.mass_tol), "--corners", str(b.corners),
                                             *_search_flags(b.first_fall, False), "--json"]),
        "margin": ("margin", "box", ["--k-max", _text(b.k_max), "--tol", _text(b.margin_tol),
                                     *_search_flags(b.margin), "--json"]),
        "sobol": ("sensitivity", "distributions", [
            "--metric", b.sobol_output, "--samples", str(o.samples), "--resamples", str(o.resamples),
            "--sobol-seed", str(o.seed), "--chunk", str(o.batch), "--realisations", str(o.realisations),
            "--noise", o.noise, "--json"]),
        "rare": ("fall-probability", "distributions", [
            "--method", r.method, "--budget", str(r.budget), "--batch", str(r.batch), "--p0", _text(r.p0),
            "--max-levels", str(r.max_levels), "--target-rel-width", _text(r.target_rel_width),
            "--search-seed", str(r.seed), "--json"]),
        "certify": ("certify", "distributions", [
            "--epsilon", _text(b.epsilon), "--confidence", _text(b.confidence), "--budget",
            str(b.certify_budget), "--method", b.certify_method, "--json"])}
    return table[verdict]


def _tracking_command(design: Design, unc: Uncertainty, b: Budgets, record: pathlib.Path) -> str:
    """``twsbr paper`` once a realisation (seed ``SEED + r``, :mod:`~twsbr_jax.analysis.tracking`'s
    rule): the design's rows of cases 1-4, averaged over the seeds, are the verdict."""
    seeds = " ".join(str(int(unc.seed) + r) for r in range(b.tracking_realisations))
    gains = ["--gains", design.gains] if pathlib.Path(design.gains).is_file() else []
    argv = ["twsbr", "paper", "--T", _text(b.tracking_T), "--dt", unc.dt, "--seed", "$s",
            *_space_flags(_without_mass(unc.nominal)), *gains, "--out", str(record.with_suffix("")) + "_seed$s"]
    cmd = " ".join(a if a.startswith("$") or "$s" in a else shlex.quote(a) for a in argv)
    rows = f"the rows of {design.controller} with gains {design.gains}, cases 1-4"
    return f"for s in {seeds}; do {cmd}; done  # {rows}: mean RMS over the seeds, a case that falls marked"


def verdict_command(verdict: str, design: Design, unc: Uncertainty, budgets: Budgets,
                    record: pathlib.Path = pathlib.Path("record.json")) -> str:
    """The ``twsbr`` command line that reproduces ``verdict`` of ``design`` (``record``: where
    the sweeps' rows go)."""
    if verdict == "tracking":
        return _tracking_command(design, unc, budgets, record)
    sub, which, own = _verdict_flags(verdict, budgets, record)
    space = _without_mass(unc.box) if which == "first_fall" else getattr(unc, which)
    argv = ["twsbr", sub, "--controller", design.controller, "--gains", design.gains, "--T", unc.T,
            "--dt", unc.dt, "--seed", unc.seed, *[a for r in unc.requirements for a in ("--require", r)],
            *_space_flags(space), *own]
    return shlex.join(argv)


def _budget_of(verdict: str, b: Budgets) -> tuple:
    """The part of ``b`` that ``verdict`` reads (its digest's)."""
    return {"tracking": (b.tracking_T, b.tracking_realisations), "mc": (b.mc,),
            "first_fall": (b.mass_range, b.mass_tol, b.first_fall, b.corners),
            "margin": (b.margin, b.k_max, b.margin_tol), "sobol": (b.sobol, b.sobol_output), "rare": (b.rare,),
            "certify": (b.epsilon, b.confidence, b.certify_budget, b.certify_method)}[verdict]


def job_digest(verdict: str, design: Design, unc: Uncertainty, budgets: Budgets) -> str:
    """The digest of a job's inputs (module docstring)."""
    gains = pathlib.Path(design.gains)
    blob = gains.read_bytes().hex() if gains.is_file() else ""
    parts = [verdict, repr(tuple(design)), repr(_sorted(unc._asdict())), repr(_budget_of(verdict, budgets)),
             blob, __version__]
    return hashlib.sha256(repr(parts).encode()).hexdigest()


def _sorted(x):
    if isinstance(x, Mapping):
        return [(k, _sorted(x[k])) for k in sorted(x)]
    if isinstance(x, (list, tuple)):
        return [_sorted(v) for v in x]
    return x


def check_report(designs: Sequence[Design], unc: Uncertainty, budgets: Budgets,
                 verdicts: Sequence[str] = tuple(VERDICTS)) -> list[Plans]:
    """Every design's plans and every verdict's inputs checked before anything is compiled: a
    report without designs, a design whose gains do not load, a probability asked of a grid axis,
    epsilon or confidence outside (0, 1) are ``ValueError``."""
    if not designs:
        raise ValueError("the report has no designs: give at least one [designs.NAME] (controller, gains)")
    unknown = sorted(set(verdicts) - set(VERDICTS))
    if unknown:
        raise ValueError(f"unknown verdict(s) {', '.join(unknown)}; known: {', '.join(VERDICTS)}")
    names = [d.name for d in designs]
    if len(set(names)) != len(names):
        raise ValueError(f"two designs share a name: {', '.join(sorted({n for n in names if names.count(n) > 1}))}")
    for name in names:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
            raise ValueError(f"design name {name!r}: letters, digits, '_', '.' and '-' only (a folder's name)")
    for x, what in ((budgets.epsilon, "epsilon"), (budgets.confidence, "confidence")):
        if not (isinstance(x, (int, float)) and 0.0 < float(x) < 1.0):
            raise ValueError(f"{what} must lie in (0, 1), got {x!r}")
    out = []
    for d in designs:
        p = design_plans(d, unc, budgets)
        _check_verdicts(d, p, budgets, verdicts)
        out.append(p)
    return out


def _check_verdicts(d: Design, p: Plans, b: Budgets, verdicts: Sequence[str]) -> None:
    checks: dict[str, Callable[[], Any]] = {
        "first_fall": lambda: first_fall_check(p.first_fall, b.mass_range, b.mass_tol, b.first_fall, b.corners),
        "sobol": lambda: (check_output(b.sobol_output), sensitivity_inputs(p.distributions)),
        "rare": lambda: fall_inputs(p.distributions),
        "mc": lambda: fall_inputs(p.distributions),
        "certify": lambda: certify_check(p.distributions, b.epsilon, b.confidence, b.certify_budget,
                                         b.certify_method)}
    for v in verdicts:
        if v in checks:
            try:
                checks[v]()
            except ValueError as e:
                raise ValueError(f"design {d.name!r}, verdict {v}: {e}") from None


class Job(NamedTuple):
    """One verdict of one design: its record, digest and reproducing command."""

    design: Design
    verdict: str
    record: pathlib.Path
    digest: str
    command: str


def read_record(job: Job) -> dict | None:
    try:
        rec = json.loads(job.record.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("digest") == job.digest else None


def _compute(job: Job, unc: Uncertainty, budgets: Budgets) -> dict:
    t0 = time.perf_counter()
    try:
        summary, result = run_verdict(job.verdict, job.design, unc, budgets)
    except ValueError as e:  # a verdict the design has not (a nominal point that already falls: no margin)
        summary, result = {"error": str(e)}, {}
    rec = {"design": job.design.name, "controller": job.design.controller, "gains": job.design.gains,
           "verdict": job.verdict, "digest": job.digest, "command": job.command,
           "summary": jsonable(summary), "wall_s": time.perf_counter() - t0, "version": __version__,
           "result": result}
    job.record.parent.mkdir(parents=True, exist_ok=True)
    tmp = job.record.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    tmp.replace(job.record)  # a record is whole or absent: an interrupted job is rerun
    return rec


def report_jobs(designs: Sequence[Design], unc: Uncertainty, budgets: Budgets, out,
                verdicts: Sequence[str] = tuple(VERDICTS)) -> list[Job]:
    """The report's jobs, design by design, verdict by verdict (nothing run)."""
    out = pathlib.Path(out)
    jobs = []
    for d in designs:
        for v in verdicts:
            rec = out / "records" / d.name / f"{v}.json"
            jobs.append(Job(d, v, rec, job_digest(v, d, unc, budgets), verdict_command(v, d, unc, budgets, rec)))
    return jobs


class Report(NamedTuple):
    """The result of :func:`report`: each job's record, which were read, the files written."""

    records: dict  # {(design, verdict): record}
    reused: tuple  # the (design, verdict) pairs read, not recomputed
    files: tuple


def report(designs: Sequence[Design], uncertainty: Uncertainty, out, budgets: Budgets | None = None, *,
           verdicts: Sequence[str] = tuple(VERDICTS), title: str = "Design comparison",
           progress: bool = False) -> Report:
    """The verdict suite (module docstring) of every design under ``uncertainty`` with
    ``budgets``, written into directory ``out``: ``report.md``, ``report.html`` (self-contained,
    figures inline), ``verdicts.csv`` and ``records/<design>/<verdict>.json``. A record whose
    inputs' digest matches is read, not recomputed. Everything is checked before anything is
    compiled (:func:`check_report`)."""
    budgets = Budgets() if budgets is None else budgets
    if not validate.x64_enabled():
        raise ValueError("a report needs JAX's 64-bit mode: jax.config.update('jax_enable_x64', True)")
    check_report(designs, uncertainty, budgets, verdicts)
    out = validate.writable_dir(out)
    jobs = report_jobs(designs, uncertainty, budgets, out, verdicts)
    records, reused = {}, []
    bar = tqdm(jobs, desc="report", unit="job", disable=not progress)
    for job in bar:
        bar.set_postfix_str(f"{job.design.name}/{job.verdict}")
        rec = read_record(job)
        if rec is None:
            rec = _compute(job, uncertainty, budgets)
        else:
            reused.append((job.design.name, job.verdict))
        records[(job.design.name, job.verdict)] = rec
    bar.close()
    files = write_report(out, designs, uncertainty, budgets, records, verdicts, title)
    return Report(records, tuple(reused), tuple(files))


#: the table's columns: verdict -> its heading
HEADINGS = {"tracking": "tracking RMS, paper cases 1-4 at the envelope point",
            "mc": "P(fall) Monte-Carlo [Wilson 95 %]",
            "first_fall": "first falling mass (worst point)", "margin": "margin k* (smallest axis)",
            "sobol": "largest Sobol' total indices (± 95 %)", "rare": "P(fall) rare-event [95 %]",
            "certify": "certificate"}


def heading(verdict: str, b: Budgets) -> str:
    """A verdict's column heading (tracking's states its horizon and realisations)."""
    if verdict == "tracking":
        return f"{HEADINGS[verdict]} (T = {b.tracking_T:g} s, {b.tracking_realisations} realisations)"
    return HEADINGS[verdict]


def _g(x, fmt: str = ".3g") -> str:
    return "n/a" if x is None else format(float(x), fmt)


def cell(verdict: str, s: Mapping[str, Any], budgets: Budgets) -> str:
    """A verdict's summary in words (one table cell)."""
    if "error" in s:
        return f"n/a: {s['error']}"
    if verdict == "tracking":
        if s["rms_tracking_error_m"] is None:
            return "every case falls"
        fallen = ", ".join(str(c) for c in s["fallen"])
        return f"{float(s['rms_tracking_error_m']) * 1e3:.2f} mm" + (f" (falls in case {fallen})" if fallen else "")
    if verdict == "mc":
        return f"{_g(s['p'])} [{_g(s['lo'])}, {_g(s['hi'])}] ({s['falls']}/{s['simulations']})"
    if verdict == "first_fall":
        if s["first_falling_mass_kg"] is None:
            return f"none up to {budgets.mass_range[1]:g} kg"
        pt = ", ".join(f"{k} {_g(v, '.4g')}" for k, v in (s["point"] or {}).items())
        return f"{_g(s['first_falling_mass_kg'], '.4g')} kg" + (f" at {pt}" if pt else "")
    if verdict == "margin":
        k = _g(s["k"]) + ("" if s["bounded"] else "+")
        return f"{k} ({s['smallest_axis']} {_g(s['smallest_axis_k'])})" if s["smallest_axis"] else k
    if verdict == "sobol":
        return "; ".join(f"{c} {st:.2f} ± {h:.2f}" for c, st, h in s["top"])
    if verdict == "rare":
        tail = "" if s["converged"] else ", not converged: a bound"
        return f"{_g(s['p'])} [{_g(s['lo'])}, {_g(s['hi'])}] ({s['method']}, {s['simulations']}{tail})"
    return (f"{s['verdict']} (P ≤ {_g(s['epsilon'])} at confidence {_g(s['confidence'], 'g')}; exact bounds "
            f"[{_g(s['lower'])}, {_g(s['upper'])}], {s['violations']}/{s['simulations']})")


def budget_lines(b: Budgets) -> dict[str, str]:
    """Each verdict's budget in words."""
    ff, mg, so, r = b.first_fall, b.margin, b.sobol, b.rare
    return {"tracking": f"paper cases {TRACKING_CASES[0].number}-{TRACKING_CASES[-1].number} at the envelope "
                        f"point, T = {b.tracking_T:g} s, {b.tracking_realisations} realisations (seed + r for "
                        f"realisation r; a falling case marked, the mean over the cases that stand)",
            "mc": f"{b.mc} draws of the distributions",
            "first_fall": f"bisection over {b.mass_range[0]:g}-{b.mass_range[1]:g} kg to {b.mass_tol:g} kg; at "
                          f"each mass {b.corners} corners at most and {ff.method} of {ff.budget} simulations "
                          f"({ff.realisations} realisations, quantile {_text(ff.quantile)})",
            "margin": f"k up to {b.k_max:g}, tol {b.margin_tol:g}; {mg.method} of {mg.budget} simulations "
                      f"per scale ({mg.realisations} realisations)",
            "sobol": f"output {b.sobol_output}; {so.samples} base samples, {so.resamples} bootstrap resamples",
            "rare": f"{r.method}, {r.budget} simulations at most, batch {r.batch}, target width "
                    f"{_text(r.target_rel_width)}",
            "certify": f"{b.certify_method}, epsilon {b.epsilon:g}, confidence {b.confidence:g}, at most "
                       f"{b.certify_budget} simulations"}


def csv_rows(designs: Sequence[Design], records: Mapping, verdicts: Sequence[str], budgets: Budgets,
             out: pathlib.Path) -> list[dict]:
    """``verdicts.csv``'s rows: one a design's verdict, its headline value, interval and text."""
    keys = {"tracking": ("rms_tracking_error_m", None, None), "mc": ("p", "lo", "hi"),
            "first_fall": ("first_falling_mass_kg", None, None), "margin": ("k", None, None),
            "sobol": (None, None, None), "rare": ("p", "lo", "hi"), "certify": ("upper", "lower", "upper")}
    rows = []
    for d in designs:
        for v in verdicts:
            rec = records[(d.name, v)]
            s = rec["summary"]
            val, lo, hi = (None if k is None else s.get(k) for k in keys[v])
            rows.append({"design": d.name, "controller": d.controller, "gains": d.gains, "verdict": v,
                         "value": val, "lo": lo, "hi": hi, "text": cell(v, s, budgets),
                         "budget": budget_lines(budgets)[v], "command": rec["command"],
                         "record": str(pathlib.Path(rec_path(d, v)))})
    return rows


def rec_path(d: Design, verdict: str) -> str:
    """A record's path relative to the report's directory."""
    return f"records/{d.name}/{verdict}.json"


def _figure(designs: Sequence[Design], records: Mapping, verdicts: Sequence[str], path: pathlib.Path,
            title: str) -> bool:
    probs: dict[str, list] = {}
    for v, label in (("mc", "Monte-Carlo"), ("rare", "rare-event"), ("certify", "certificate bounds")):
        if v in verdicts:
            s = [records[(d.name, v)]["summary"] for d in designs]
            keys = ("upper", "lower", "upper") if v == "certify" else ("p", "lo", "hi")
            probs[label] = [None if "error" in x else tuple(x[k] for k in keys) for x in s]
    masses = [records[(d.name, "first_fall")]["summary"].get("first_falling_mass_kg") if "first_fall" in verdicts
              else None for d in designs]
    if not probs and all(m is None for m in masses):
        return False
    report_figure([d.name for d in designs], probs, masses, path, title)
    return True


def _markdown(title, unc, budgets, designs, records, verdicts, figure: bool) -> str:
    lines = [f"# {title}", "", "## The uncertainty model", ""] + [f"- {x}" for x in unc.lines()]
    lines += ["", "## Verdicts", "", "Each cell links to its record (the JSON of the verdict, with the "
              "command that reproduces it).", "",
              "| design | controller | gains | " + " | ".join(heading(v, budgets) for v in verdicts) + " |",
              "|" + "---|" * (3 + len(verdicts))]
    for d in designs:
        cells = [f"[{cell(v, records[(d.name, v)]['summary'], budgets)}]({rec_path(d, v)})" for v in verdicts]
        lines.append(f"| {d.name} | {d.controller} | `{d.gains}` | " + " | ".join(c.replace("|", "/")
                                                                               for c in cells) + " |")
    if figure:
        lines += ["", "![fall probabilities and first falling masses](report.png)"]
    lines += ["", "## Budgets", ""] + [f"- **{v}**: {t}" for v, t in budget_lines(budgets).items() if v in verdicts]
    lines += ["", "## Commands", "", "Each number above is reproduced by its command:", ""]
    for d in designs:
        lines += [f"### {d.name}", ""]
        for v in verdicts:
            lines += [f"- {v} ([record]({rec_path(d, v)})):", "", "  ```", "  " + records[(d.name, v)]["command"],
                      "  ```"]
        lines.append("")
    return "\n".join(lines) + "\n"


_STYLE = ("body{font-family:sans-serif;max-width:80em;margin:1em auto;padding:0 1em}"
          "table{border-collapse:collapse;font-size:90%}td,th{border:1px solid #999;padding:4px 6px;"
          "vertical-align:top}th{background:#eee}code,pre{font-size:85%;white-space:pre-wrap}")


def _html(title, unc, budgets, designs, records, verdicts, png: bytes | None) -> str:
    e = html.escape
    h = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title>"
         f"<style>{_STYLE}</style></head><body><h1>{e(title)}</h1><h2>The uncertainty model</h2><ul>"]
    h += [f"<li>{e(x)}</li>" for x in unc.lines()]
    h.append("</ul><h2>Verdicts</h2><p>Each cell links to its record; hover for its command.</p><table><tr>"
             "<th>design</th><th>controller</th><th>gains</th>" + "".join(f"<th>{e(heading(v, budgets))}</th>"
                                                                       for v in verdicts) + "</tr>")
    for d in designs:
        row = [f"<td>{e(d.name)}</td><td>{e(d.controller)}</td><td><code>{e(d.gains)}</code></td>"]
        for v in verdicts:
            rec = records[(d.name, v)]
            row.append(f"<td><a href='{e(rec_path(d, v))}' title='{e(rec['command'])}'>"
                       f"{e(cell(v, rec['summary'], budgets))}</a></td>")
        h.append("<tr>" + "".join(row) + "</tr>")
    h.append("</table>")
    if png is not None:
        h.append("<p><img alt='fall probabilities and first falling masses' "
                 f"src='data:image/png;base64,{base64.b64encode(png).decode()}'></p>")
    h.append("<h2>Budgets</h2><ul>")
    h += [f"<li><b>{e(v)}</b>: {e(t)}</li>" for v, t in budget_lines(budgets).items() if v in verdicts]
    h.append("</ul><h2>Commands</h2>")
    for d in designs:
        h.append(f"<h3>{e(d.name)}</h3><ul>")
        h += [f"<li>{e(v)} (<a href='{e(rec_path(d, v))}'>record</a>):<pre>{e(records[(d.name, v)]['command'])}"
              "</pre></li>" for v in verdicts]
        h.append("</ul>")
    return "\n".join(h) + "\n</body></html>\n"


def write_report(out: pathlib.Path, designs, unc: Uncertainty, budgets: Budgets, records: Mapping,
                 verdicts: Sequence[str], title: str) -> list[pathlib.Path]:
    """Write ``report.md``, ``report.html``, ``verdicts.csv`` (and ``report.png``) into ``out``."""
    out = pathlib.Path(out)
    png_path = out / "report.png"
    figure = _figure(designs, records, verdicts, png_path, title)
    png = png_path.read_bytes() if figure else None
    (out / "report.md").write_text(_markdown(title, unc, budgets, designs, records, verdicts, figure))
    (out / "report.html").write_text(_html(title, unc, budgets, designs, records, verdicts, png))
    rows = csv_rows(designs, records, verdicts, budgets, out)
    with open(out / "verdicts.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    files = [out / "report.md", out / "report.html", out / "verdicts.csv"]
    return files + ([png_path] if figure else [])


def _log2(x: float) -> int:
    return max(1, int(math.ceil(math.log2(max(x, 2.0)))))


def simulations_bound(verdict: str, p: Plans, b: Budgets) -> int:
    """A rough upper bound of the simulations a verdict spends (what a dry run multiplies by the
    time of one simulation): the bisections' steps times each step's budget; Sobol's ``N (D + 2)``
    points times the realisations; the budgets of the rest."""
    if verdict == "tracking":  # in simulations of the report's horizon
        return len(TRACKING_CASES) * b.tracking_realisations * max(1, math.ceil(b.tracking_T / p.nominal.sim.T))
    if verdict == "mc":
        return p.mc.samples
    if verdict == "first_fall":
        d = len(plan_inputs(p.first_fall).box())
        lo, hi = b.mass_range
        per = min(b.corners, 2 ** d) * b.first_fall.realisations + b.first_fall.budget
        return (_log2((hi - lo) / b.mass_tol) + 2) * per
    if verdict == "margin":
        d = len(plan_inputs(p.box).box())
        steps = _log2(b.k_max) + _log2(1.0 / b.margin_tol) + 1
        return (d + 1) * steps * b.margin.budget
    if verdict == "sobol":
        return b.sobol.samples * (len(sensitivity_inputs(p.distributions)[0]) + 2) * b.sobol.realisations
    if verdict == "rare":
        return b.rare.budget
    return b.certify_budget


def seconds_per_simulation(p: Plans, samples: int = 256) -> float:
    """The wall time of one simulation of ``p``'s distributions, ``samples`` of them compiled and
    run twice (the second timed)."""
    plan = dataclasses.replace(p.mc, samples=samples)
    sweep(plan)
    t0 = time.perf_counter()
    sweep(plan)
    return (time.perf_counter() - t0) / samples
