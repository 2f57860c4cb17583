"""``twsbr report STUDY.toml --out DIR``: the verdict suite of a list of designs under one stated
uncertainty model, in one table (``twsbr_jax.analysis.report``).

The study file (docs/report.md)::

    title = "Table 2 under the hardware envelope"     # optional
    verdicts = ["tracking", "mc", "first_fall", "margin", "sobol", "rare", "certify"]  # optional

    [uncertainty]                 # stated once: T, dt, seed, require, and three spaces of sweep keys
    T = "2"
    require = ["no-fall"]
    [uncertainty.box]             # the worst cases (first-fall: without mp, which it bisects)
    mp = "uniform:2:6"
    param = { R = "uniform:0.095:0.105" }
    [uncertainty.distributions]   # the probabilities, Sobol', the certificate
    mp = "truncnormal:3:1:0:inf"
    [uncertainty.nominal]         # tracking
    mp = "3"

    [budgets]                     # each verdict's budget; keys are its subcommand's flags
    mc = 1000                                                  # twsbr sweep --samples
    first-fall = { mass = "0.5:100", mass-tol = 0.5, budget = 256, corners = 16 }
    margin = { method = "cem", budget = 256, k-max = 10, tol = 0.01 }
    sensitivity = { metric = "robustness", samples = 64 }
    fall-probability = { method = "ce", budget = 5000, batch = 500 }
    certify = { epsilon = 1e-3, confidence = 0.999 }
    tracking = { T = 150, realisations = 4 }                   # paper cases 1-4 at the nominal point

    [designs.lqr_paper]           # a design: a controller and --gains (a name or a gains file)
    controller = "lqr"
    gains = "paper"

Errors on bad input are one line naming the file, the line and the key; exit status 2.
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys
import tomllib
from collections.abc import Callable, Mapping
from typing import Any

from twsbr_jax.analysis import report as rp
from twsbr_jax.analysis.bounds import budget_need, make_rule
from twsbr_jax.analysis.certify import BATCH
from twsbr_jax.analysis.estimators.options import RareSearch
from twsbr_jax.analysis.first_fall import default_search
from twsbr_jax.analysis.search import Search
from twsbr_jax.analysis.sensitivity import Sobol, check_output
from twsbr_jax.cli import choices
from twsbr_jax.cli.common import progress as _progress
from twsbr_jax.cli.tomltext import line_index
from twsbr_jax.core import validate

#: a space's keys that are tables of NAME=AXIS: the study key -> the keyword
_TABLE_KEYS = {"param": "params", "gain": "gain_axes", "sensor-noise": "sensor_noise",
               "sensor-bias": "sensor_bias", "sensor-quantum": "sensor_quantum",
               "reference-param": "reference_params"}
_SEARCH = {"method": "method", "budget": "budget", "population": "population", "realisations": "realisations",
           "quantile": "quantile", "spread": "spread", "search-seed": "seed"}
_SOBOL = {"samples": "samples", "resamples": "resamples", "sobol-seed": "seed", "chunk": "batch",
          "realisations": "realisations", "noise": "noise"}
_RARE = {"method": "method", "budget": "budget", "batch": "batch", "p0": "p0", "max-levels": "max_levels",
         "target-rel-width": "target_rel_width", "search-seed": "seed"}


def register(commands) -> None:
    p = commands.add("report", help="the verdict suite of a list of designs under one uncertainty model, "
                                    "in one table: report.md, report.html, verdicts.csv (docs/report.md)")
    p.parser.add_argument("study", metavar="STUDY.toml", help="the report's study file")
    p.parser.add_argument("--out", required=True, metavar="DIR",
                          help="the report's directory (its records are read, not recomputed, where "
                               "their inputs are unchanged)")
    p.parser.add_argument("--dry-run", action="store_true",
                          help="check the study, list the jobs, their commands and which records "
                               "are reused, and estimate the wall time (one simulation timed per "
                               "design); run nothing else")
    p.parser.set_defaults(func=run)


class Study:
    """A report's study file read: its values with their lines, each error located."""

    def __init__(self, path: str):
        self.path = path
        try:
            text = pathlib.Path(path).read_text()
            self.data = tomllib.loads(text)
        except OSError as e:
            raise ValueError(f"{path}: cannot read the study file: {e.strerror or e}") from None
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{path}: not a TOML file: {e}") from None
        self.lines = line_index(text)

    def fail(self, where: tuple, message: str) -> ValueError:
        line = next((self.lines[where[:i]] for i in range(len(where), 0, -1) if where[:i] in self.lines), None)
        table = ".".join(where[:-1]) if len(where) > 1 else ""
        at = f"{self.path}:{line}:" if line is not None else f"{self.path}:"
        key = f" [{table}] {where[-1]}:" if table else f" {where[-1]}:" if where else ""
        return ValueError(f"{at}{key} {message}")

    def table(self, where: tuple) -> dict:
        node: Any = self.data
        for k in where:
            node = node.get(k, {}) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            raise self.fail(where, "must be a table")
        return node

    def convert(self, where: tuple, fn: Callable, *args):
        try:
            return fn(*args)
        except (ValueError, TypeError) as e:
            raise self.fail(where, str(e)) from None

    def known(self, where: tuple, d: Mapping, keys) -> None:
        for k in d:
            if k not in keys:
                raise self.fail((*where, k), f"unknown key; known: {', '.join(sorted(keys))}")


def _text(v) -> str:
    return str(v).lower() if isinstance(v, bool) else str(v)


def space(st: Study, name: str) -> dict:
    """``[uncertainty.NAME]``: sweep keys -> :func:`~twsbr_jax.study.text.plan_from_text`'s
    keywords, the values as texts."""
    where = ("uncertainty", name)
    out: dict[str, Any] = {}
    for k, v in st.table(where).items():
        if k in _TABLE_KEYS:
            if not isinstance(v, dict):
                raise st.fail((*where, k), "must be a table of NAME = AXIS")
            out[_TABLE_KEYS[k]] = {n: _text(x) for n, x in v.items()}
        elif k in ("T", "dt", "seed", "require", "controller", "gains", "samples"):
            raise st.fail((*where, k), "set once for the report ([uncertainty], [designs.NAME], [budgets])")
        else:
            out[k.replace("-", "_")] = _text(v)
    return out


def uncertainty(st: Study) -> rp.Uncertainty:
    u = st.table(("uncertainty",))
    if not u:
        raise st.fail(("uncertainty",), "the study states no uncertainty model: give [uncertainty] "
                                        "with its box and distributions")
    st.known(("uncertainty",), u, {"T", "dt", "seed", "require", "box", "distributions", "nominal"})
    reqs = u.get("require", [])
    if isinstance(reqs, str):
        reqs = [reqs]
    return rp.Uncertainty(box=space(st, "box"), distributions=space(st, "distributions"),
                          nominal=space(st, "nominal"), T=_text(u.get("T", "2")), dt=_text(u.get("dt", "0.001")),
                          requirements=tuple(_text(r) for r in reqs), seed=_text(u.get("seed", "0")))


def _options(st: Study, where: tuple, given: Mapping, base, names: Mapping[str, str]):
    """``base`` (a dataclass of options) with ``given``'s keys (``names``: key -> field) replaced."""
    st.known(where, given, set(names))
    kw = {names[k]: (None if str(v).lower() == "none" else _text(v)) for k, v in given.items() if k in names}
    return st.convert(where, lambda: dataclasses.replace(base, **kw))


def _pop(st: Study, where: tuple, d: dict, key: str, fn: Callable, default):
    if key not in d:
        return default
    return st.convert((*where, key), fn, key, d.pop(key))


def _mass(name, text) -> tuple[float, float]:
    lo, sep, hi = str(text).partition(":")
    if not sep:
        raise ValueError(f"give the mass range as LO:HI, got {text!r}")
    return validate.positive("mass low", lo), validate.positive("mass high", hi)


def _unit(name, text) -> float:
    x = validate.finite(name, text)
    if not 0.0 < x < 1.0:
        raise ValueError(f"{name} must lie in (0, 1), got {text!r}")
    return x


def budgets(st: Study) -> rp.Budgets:
    """``[budgets]``: each verdict's budget (module docstring), every value checked."""
    top = dict(st.table(("budgets",)))
    st.known(("budgets",), top, {"mc", "first-fall", "margin", "sensitivity", "fall-probability", "certify",
                                 "tracking"})
    b = rp.Budgets()
    mc = _pop(st, ("budgets",), top, "mc", validate.count, b.mc)
    w = ("budgets", "first-fall")
    ff = dict(st.table(w))
    mass = _pop(st, w, ff, "mass", _mass, b.mass_range)
    mass_tol = _pop(st, w, ff, "mass-tol", validate.positive, b.mass_tol)
    corners = _pop(st, w, ff, "corners", validate.count, b.corners)
    ff_search = _options(st, w, ff, default_search(), {k: v for k, v in _SEARCH.items() if k != "spread"})
    w = ("budgets", "margin")
    mg = dict(st.table(w))
    k_max = _pop(st, w, mg, "k-max", validate.positive, b.k_max)
    mg_tol = _pop(st, w, mg, "tol", validate.positive, b.margin_tol)
    mg_search = _options(st, w, mg, Search(), _SEARCH)
    w = ("budgets", "sensitivity")
    so = dict(st.table(w))
    metric = _pop(st, w, so, "metric", lambda k, t: check_output(str(t)), b.sobol_output)
    sobol = _options(st, w, so, Sobol(), _SOBOL)
    rare = _options(st, ("budgets", "fall-probability"), st.table(("budgets", "fall-probability")),
                    RareSearch(), _RARE)
    w = ("budgets", "tracking")
    tr = dict(st.table(w))
    st.known(w, tr, {"T", "realisations"})
    tracking_T = _pop(st, w, tr, "T", validate.positive, b.tracking_T)
    tracking_r = _pop(st, w, tr, "realisations", validate.count, b.tracking_realisations)
    return rp.Budgets(mc, mass, mass_tol, ff_search, corners, mg_search, k_max, mg_tol, sobol, metric, rare,
                      *certificate(st), tracking_T=tracking_T, tracking_realisations=tracking_r)


def certificate(st: Study) -> tuple[float, float, int, str]:
    """``[budgets.certify]``: epsilon, confidence, budget (default the zero-failure need), method."""
    w = ("budgets", "certify")
    c = dict(st.table(w))
    st.known(w, c, {"epsilon", "confidence", "budget", "method"})
    b = rp.Budgets()
    eps = _pop(st, w, c, "epsilon", _unit, b.epsilon)
    conf = _pop(st, w, c, "confidence", _unit, b.confidence)
    method = str(c.pop("method", b.certify_method))
    need = st.convert(w, lambda: budget_need(make_rule(method, eps, conf, 1, BATCH), BATCH))
    return eps, conf, _pop(st, w, c, "budget", validate.count, need), method


def designs(st: Study) -> list[rp.Design]:
    """``[designs.NAME]``: controller and gains (a gain-set name or a gains file)."""
    ds = st.table(("designs",))
    if not ds:
        raise st.fail(("designs",), "the study has no designs: give at least one [designs.NAME] with "
                                    "controller and gains")
    out = []
    for name, d in ds.items():
        where = ("designs", name)
        if not isinstance(d, dict):
            raise st.fail(where, "must be a table (controller, gains)")
        st.known(where, d, {"controller", "gains"})
        if "controller" not in d:
            raise st.fail(where, f"give the design's controller ({choices.controllers()})")
        out.append(rp.Design(name, _text(d["controller"]), _text(d.get("gains", "paper"))))
    return out


def build(path: str) -> tuple[list[rp.Design], rp.Uncertainty, rp.Budgets, tuple[str, ...], str]:
    """The study's designs, uncertainty model, budgets, verdicts and title, every one checked
    (the designs' plans and each verdict's inputs too) before anything is compiled."""
    st = Study(path)
    st.known((), st.data, {"title", "verdicts", "uncertainty", "budgets", "designs"})
    verdicts = tuple(st.data.get("verdicts", tuple(rp.VERDICTS)))
    ds, unc, b = designs(st), uncertainty(st), budgets(st)
    title = _text(st.data.get("title", "Design comparison"))
    try:
        rp.check_report(ds, unc, b, verdicts)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    return ds, unc, b, verdicts, title


#: a dry run's allowance for each job's compilation (seconds; a guess, said with the estimate)
COMPILE_S = 10.0


def dry_run(ds, unc: rp.Uncertainty, b: rp.Budgets, verdicts, out) -> None:
    """The jobs, their commands, which records are reused, and the wall time of the rest: each
    verdict's bound of simulations (:func:`~twsbr_jax.analysis.report.simulations_bound`) times
    one simulation's time, calibrated here on each design's distributions, plus
    :data:`COMPILE_S` a job."""
    jobs = rp.report_jobs(ds, unc, b, out, verdicts)
    plans = {d.name: rp.design_plans(d, unc, b) for d in ds}
    per = {}
    total, todo = 0.0, 0
    for j in jobs:
        reused = rp.read_record(j) is not None
        sims = rp.simulations_bound(j.verdict, plans[j.design.name], b)
        if not reused:
            if j.design.name not in per:
                per[j.design.name] = rp.seconds_per_simulation(plans[j.design.name])
            total += sims * per[j.design.name] + COMPILE_S
            todo += 1
        print(f"{j.design.name}/{j.verdict} ({'reused' if reused else 'to run'}, at most ~{sims} "
              f"simulations): {j.command}")
    rates = ", ".join(f"{n} {s * 1e3:.2f} ms" for n, s in per.items())
    print(f"twsbr report: {len(jobs)} jobs, {todo} to run; about {total / 60:.0f} min at most "
          f"(one simulation: {rates or 'none to run'}; {COMPILE_S:g} s of compilation a job)", file=sys.stderr)


def run(args) -> None:
    ds, unc, b, verdicts, title = build(args.study)
    if args.dry_run:
        dry_run(ds, unc, b, verdicts, args.out)
        return
    r = rp.report(ds, unc, args.out, b, verdicts=verdicts, title=title, progress=_progress())
    print(f"twsbr report: {len(r.records)} verdicts ({len(r.reused)} read from their records); wrote "
          f"{', '.join(str(f) for f in r.files)}", file=sys.stderr)
