"""A front of tracking against worst-case payload, one robust tuning per design
(docs/robust-tuning.md): for a controller family, the required mass ``M`` swept over at least six
values, each design the robust tuning of the family's gains against the hardware box
(``hardware_worst.box_hardware``: tilt bias +-0.5 deg, each noise std 0.5-2x, 0-2 periods of
delay, 4-6 N m per wheel) with every mass up to ``M`` (``Robust.mass``), the tracking cost on
the envelope's point (``ENVELOPE``: bias +0.5 deg, the envelope's noise, 1 period, 5 N m) over
training masses in [3, M] kg (``--train-mass``: another range); the set's gradient by truncated backpropagation over
``--truncation`` s (the light end's loop is chaotic: docs/robust-tuning.md).

Each design's columns:

* ``tracking_m``: ``tj.envelope_tracking`` of its gains (the paper's cases 1-4 at the envelope
  point, ``--tracking-T`` s, ``--tracking-realisations`` realisations; the mean over the cases that
  stand), ``tracking_fallen`` the cases that fall (``;``-separated, empty: none);
* ``worst_first_fall_kg``: ``tj.first_fall`` of its gains on the box over 0.5-100 kg (the box's
  corners, at most ``--corners``, and CEM of ``--ff-budget`` simulations at each mass, each
  candidate the median of ``--ff-realisations`` realisations, to ``--mass-tol`` kg, horizon
  ``--ff-T``); empty where nothing falls up to 100 kg;
* ``verified_first_fall_kg``: ``tj.verify_design`` (its own seeds and budgets), empty with
  ``--no-verify``; ``verified_nonlinear_first_fall_kg`` the same on the nonlinear plant
  (``--verify-nonlinear``), ``verified_tracking_m`` the tracking on fresh noise
  (``--verify-tracking``);
* ``peak_torque_Nm``, ``chattering_Nm_per_s``, ``saturated_fraction``: of the same tracking runs
  (``twsbr_jax.analysis.tracking.envelope_runs``, the rows ``envelope_tracking`` summarises, run
  again: ``EnvelopeTracking`` carries the RMS and the falls only): the largest peak torque, the
  mean chattering and the mean share of periods with a wheel at its torque limit over the runs.

The ``lqr-model`` family is the LQR tuned by its weights (as ``lqr-design``) on a nominal model
heavier than Table 1's, one model mass a design (``--model-masses``, parallel to ``--masses``,
column ``model_Mp_kg``; empty: Table 1's 3 kg): the design model's mass is the LQR's payload
knob (docs/robust-tuning.md). Its designs are stored, and evaluated, as the plain ``lqr`` of the
``K`` their tuned weights design on that model (``K_gains.json`` beside ``tuned_gains.json``),
so ``--controller lqr --gains K_gains.json`` runs one without ``--model``. The ``lqr-k`` family is
the plain LQR's ``K`` tuned entry by entry (each keeps its sign, a zero stays zero) from the
``lqr-model`` design of M = 33.5 kg: the static feedback past what any weights design.

Reference rows (``kind`` = ``reference``): Table 2's designs (``smc_paper``, ``lqr_paper``), the
PID's ``search`` set, the LQR's ``nominal`` design and the mean-tuned SMC (``results/tune_smc``),
their tracking and first falling mass read from ``results/hardware_report/verdicts.csv`` (T = 150
s, 4 realisations; first fall at T = 10 s, CEM 4,096, R = 16): not recomputed, and at the report's
budgets, not this run's; their torque metrics recomputed as the designs' (the same runs as the
report's tracking: seeds 0-3).

Writes ``results/robust_design/``: ``front.csv`` (``FRONT_COLUMNS``, one row a design), ``front.png``
(``front_figure``; ``--figure`` draws it alone) and, per
design, ``FAMILY/M.../`` (the tuning's ``tuned_gains.json``, loadable by ``--gains``, its
``rounds.csv``, ``rounds.png`` and state; ``first_fall.json``, ``tracking.json``). Resumable
design by design: a design whose row is in ``front.csv`` is not run again, and a design
interrupted mid-tuning continues from its last finished round (with the same sizes).

Run: ``python experiments/robust_design.py [--family smc] [--masses 20,30,40,50,60,77.5] [--T 10]
[--rounds 4] [--budget 256] [--ff-budget 1024] [--only 20,30] [--no-verify] [--fill]`` (``--only``:
run these masses of the front now, the rest later; ``--fill``: only compute the empty torque
metrics and, without ``--no-verify``, verified masses of the designs already in ``front.csv``,
with ``--only`` of those masses of ``--family`` alone; ``--fill --verify-references smc_paper``:
the named reference rows verified the same way instead, into
``results/robust_design/references/NAME/verify.json``).
The full front is long (hours on two cores); nothing here runs it by default in the tests.
``results/robust_design/README.md`` gives the sizes of the run there.
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import json
import pathlib
import sys
import time
from typing import NamedTuple

import jax
import matplotlib
import pandas as pd

matplotlib.use("Agg")  # an entry point: the figure is written, never shown

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
OUT = ROOT / "results" / "robust_design"


class Family(NamedTuple):
    """A controller family of the front: its controller, starting gains and tuned fields."""

    controller: str
    initial: str
    fields: tuple[str, ...]
    #: the controller its designs are evaluated and stored as (None: ``controller``): an
    #: ``lqr-design`` tuned on another nominal model is stored as the plain ``lqr`` of its ``K``
    evaluated: str | None = None

    @property
    def runs_as(self) -> str:
        return self.evaluated or self.controller


FAMILIES = {
    "smc": Family("smc", "paper", ("c", "eta")),
    "pid": Family("pid", "search", ("kp", "ki", "kd")),
    "lqr-design": Family("lqr-design", "nominal", ("q", "r")),  # LQRWeights(q, r): the design weights
    # the SMC started from the mean-tuned gains (results/tune_smc), not Table 2's: the front's
    # tracking end, where the robust tuning need only buy payload back
    "smc-from-tuned": Family("smc", str(ROOT / "results" / "tune_smc" / "tuned_gains.json"), ("c", "eta")),
    # the same start with every tunable SMC field: the output gains k_v, k_w and the boundary
    # layer eps beside c, eta (k_v scales the whole balance loop, eps the switching term's slope)
    "smc-full": Family("smc", str(ROOT / "results" / "tune_smc" / "tuned_gains.json"),
                       ("c", "eta", "k_v", "k_w", "eps")),
    # the LQR designed on a heavier nominal model (--model-masses, one a design) from Bryson's
    # weights, then tuned by them: a design is stored as the plain LQR of its K (K_gains.json)
    "lqr-model": Family("lqr-design", "nominal", ("q", "r"), evaluated="lqr"),
    # the plain LQR's K tuned entry by entry (signs and zeros kept) from the lqr-model design of
    # M = 33.5 kg (model 150 kg): past the weights, the gains Table 2's K is (no weights give it)
    "lqr-k": Family("lqr", str(ROOT / "results" / "robust_design" / "lqr-model" / "M33.5" / "K_gains.json"), ("K",)),
}



class Schedule(NamedTuple):
    """A mass-scheduled design (``smc-scheduled``, ``pid-scheduled``: docs/model.md §6.4): its
    controller, its light set, held up to the first anchor, and its heavy set, held from the
    second (gains files relative to the repository, or a named set: ``paper``, the PID's
    ``search``), the anchors [kg] and what it is."""

    controller: str
    light: str
    heavy: str
    anchors: tuple[float, float]
    text: str


TUNED = "results/tune_smc/tuned_gains.json"
SCHEDULES = {
    "tuned-paper": Schedule("smc", TUNED, "paper", (15.0, 30.0), "mean-tuned up to 15 kg, Table 2 from 30 kg"),
    "tuned-paper-low": Schedule("smc", TUNED, "paper", (10.0, 20.0), "mean-tuned up to 10 kg, Table 2 from 20 kg"),
    "search-m25": Schedule("pid", "search", "results/robust_design/pid/M25/tuned_gains.json", (10.0, 13.0),
                           "search set up to 10 kg, robust M=25 kg from 13 kg"),
}
#: the mass readings (factors on the true mass) each schedule's first fall and tracking are
#: recomputed at (``readings.csv``): how wrong a reading it stands
READINGS = (0.5, 0.7, 1.4, 2.0)


def schedule_scan(anchors) -> list[float]:
    """The masses a schedule's first fall scans before it bisects (``tj.first_fall(scan=)``): 16
    from half the first anchor to twice the second (the blend under readings 0.5-2), in
    geometric steps (15 % for anchors a factor 2 apart), within the mass axis. 8 were too few: on
    the nonlinear plant ``tuned-paper-low``'s light set falls at 10 kg, just below its blend, and
    the 8-mass scan (9.06, then 12.19 kg, where the blend stands) stepped over it."""
    import numpy as np

    lo, hi = 0.5 * anchors[0], min(2.0 * anchors[1], 100.0)
    return [round(float(m), 2) for m in np.geomspace(lo, hi, 16)]


FRONT_COLUMNS = ["family", "kind", "design", "M_kg", "tracking_m", "tracking_fallen", "worst_first_fall_kg",
                 "verified_first_fall_kg", "verified_nonlinear_first_fall_kg", "verified_tracking_m",
                 "peak_torque_Nm", "chattering_Nm_per_s", "saturated_fraction",
                 "converged", "rounds", "search_robustness", "gains_file", "source", "tuning_s", "first_fall_s",
                 "tracking_s", "verify_s", "wall_s", "model_Mp_kg"]
#: the reference rows: (report design, family, design text)
REFERENCES = [("smc_paper", "smc", "Table 2 (paper)"), ("lqr_paper", "lqr", "Table 2 (paper)"),
              ("pid_search", "pid", "search set"), ("lqr_nominal", "lqr", "nominal design"),
              ("smc_tuned", "smc", "mean-tuned (results/tune_smc)")]
REPORT = ROOT / "results" / "hardware_report" / "verdicts.csv"


def envelope():
    from hardware_worst import BIAS, NOISE

    import twsbr_jax as tj

    return tj.Hardware(torque_limit=5.0, delay_steps=1.0, noise=tj.Channels(**NOISE),
                       bias=tj.Channels(theta=BIAS), quantum=tj.Channels(s=0.0006, phi=0.004))


def design_plan(fam: Family, M: float, a, model_mp: float | None = None):
    """The robust tuning of ``fam``'s gains with every mass up to ``M`` on the hardware box, on the
    controllers' nominal model of body mass ``model_mp`` (None: Table 1's)."""
    from hardware_worst import MASS_RANGE, box_hardware

    import twsbr_jax as tj
    from twsbr_jax.study.axes import Uniform

    box = tj.Space(plant=tj.PlantParams(Mp=Uniform(*MASS_RANGE)), hardware=box_hardware())
    lo, hi = (3.0, max(M, 3.5)) if a.train_mass is None else (float(x) for x in a.train_mass.split(":"))
    train = tj.Space(plant=tj.PlantParams(Mp=Uniform(lo, hi)), hardware=envelope())
    robust = tj.Robust(box, mass=M, rounds=a.rounds, round_steps=a.round_steps, truncation=a.truncation,
                       fall_slope=a.fall_slope,
                       objective=tj.Objective(weights=tj.CostWeights(tracking=a.tracking_weight)),
                       search=tj.Search(method="cem", budget=a.budget, population=32, seed=a.search_seed))
    model = None if model_mp is None else tj.PlantParams(Mp=model_mp)
    return tj.plan_tuning(fam.controller, train, gains=tj.Tunable(initial=fam.initial, fields=fam.fields),
                          model=model, objective=robust, sim=tj.SimOptions(T=a.T), samples=a.samples,
                          evaluation=None)


def box_plan(controller: str, gains_file: str, a):
    """The sweep plan of the hardware box at 3 kg with the design's gains (the first fall's)."""
    from hardware_worst import NOMINAL_MASS, box_hardware, plan_at

    return plan_at(controller, gains_arg(gains_file), NOMINAL_MASS, box_hardware(), a.ff_T)


def design_first_fall(controller: str, gains_file: str, a, out: pathlib.Path | None, scan=()):
    """``tj.first_fall`` of the design on the box (module docstring), its record in ``out``
    (None: not written); ``scan``: masses tried first (a schedule's blend)."""
    from hardware_worst import MASS_RANGE

    import twsbr_jax as tj
    from twsbr_jax.analysis.first_fall import default_search

    search = dataclasses.replace(default_search(a.ff_budget, seed=a.ff_seed), realisations=a.ff_realisations)
    r = tj.first_fall(box_plan(controller, gains_file, a), MASS_RANGE, tol=a.mass_tol, search=search,
                      corners=a.corners, scan=scan)
    if out is not None:
        (out / "first_fall.json").write_text(json.dumps(r.to_json(), indent=1, default=float) + "\n")
    return r


def verified_first_fall(controller: str, gains_file: str, a, M: float | None, out: pathlib.Path, scan=()):
    """The design's first falling mass verified apart from its tuning (``tj.verify_design``:
    CEM and the gradient method at ``--verify-budget-factor`` x ``--ff-budget`` a mass, seeds
    1,000,000 + ``--ff-seed``, ``--verify-corners`` corners at each mass (default all 512), the
    median of ``--ff-realisations``; with ``--verify-nonlinear`` the same on the nonlinear plant,
    with ``--verify-tracking`` the tracking on fresh noise, seeds 1,000,000 + ``--ff-seed`` + r; a
    ``verify.json`` already in ``out`` is read back instead: remove it to verify again; with
    ``--verify-nonlinear`` the nonlinear plant's part is added to one that lacks it),
    stated against ``M``; its record in ``out``; ``scan``: masses each method tries first (a
    schedule's blend). None (an empty column) with ``--no-verify``."""
    import twsbr_jax as tj
    from twsbr_jax.analysis.first_fall import Valuation
    from twsbr_jax.analysis.verify import VERIFY_SEEDS

    if not a.verify:
        return None
    corners = a.verify_corners if a.verify_corners == "all" else int(a.verify_corners)
    opts = tj.VerifyOptions(budget=a.ff_budget, budget_factor=a.verify_budget_factor, corners=corners,
                            seed=a.ff_seed, valuation=Valuation(a.ff_realisations, 0.5), scan=tuple(scan))

    def progress(method, step):  # one line a mass: a verification at 4x runs for tens of minutes
        print(f"  verify {gains_file} {method} {step.Mp_kg:.4g} kg: {'falls' if step.falls else 'stands'} "
              f"({step.found_by} {step.robustness:.3g}; {step.simulations} simulations, {step.wall_s:.0f} s)",
              flush=True)

    plan = box_plan(controller, gains_file, a)
    if (out / "verify.json").exists():  # verified already (by a --fill run beside this one): read back
        rec = json.loads((out / "verify.json").read_text())
        if a.verify_nonlinear and not rec.get("nonlinear"):  # the nonlinear plant's part alone, added
            nl = dataclasses.replace(plan, sim=dataclasses.replace(plan.sim, plant="nonlinear"))
            rec["nonlinear"] = tj.verify_design(nl, tol=a.mass_tol, options=opts, stated_kg=M,
                                                progress=progress).to_json()
            rec["simulations"] += rec["nonlinear"]["simulations"]
            rec["wall_s"] += rec["nonlinear"]["wall_s"]  # as a verification with both plants at once
            (out / "verify.json").write_text(json.dumps(rec, indent=1, default=float) + "\n")
        return verification_columns(rec)
    fresh = None
    if a.verify_tracking:
        def fresh(_plan):  # the tracking on fresh noise: realisations of seeds 1,000,000 + --ff-seed + r
            return tj.envelope_tracking(controller, gains_arg(gains_file), realisations=a.tracking_realisations,
                                        seed=VERIFY_SEEDS + a.ff_seed, sim=tj.SimOptions(T=a.tracking_T)).to_json()
    v = tj.verify_design(plan, tol=a.mass_tol, options=opts, stated_kg=M, nonlinear=a.verify_nonlinear,
                         tracking=fresh, progress=progress)
    rec = v.to_json()
    (out / "verify.json").write_text(json.dumps(rec, indent=1, default=float) + "\n")
    return verification_columns(rec)


def verification_columns(rec: dict) -> dict:
    """The front's verification columns from a design's ``verify.json`` (``verify_s`` its wall
    time, the nonlinear plant's part included)."""
    nonlinear, tracking = rec.get("nonlinear"), rec.get("tracking")
    return dict(verified_first_fall_kg=rec["verified_first_fall_kg"], verify_s=rec["wall_s"],
                verified_nonlinear_first_fall_kg=None if not nonlinear else nonlinear["verified_first_fall_kg"],
                verified_tracking_m=None if not tracking else tracking["mean_m"])


def gains_arg(gains_file: str) -> str:
    """A front row's gains for the library: a gains file (relative to the repository) by its
    path, a controller's named set (a reference row's ``paper``, ``search``, ``nominal``) by name."""
    return str(ROOT / gains_file) if gains_file.endswith(".json") else gains_file


def verify_references(front: pd.DataFrame, a, save) -> pd.DataFrame:
    """``front`` with the reference rows named by ``--verify-references`` verified as the robust
    designs are (no stated mass), each into ``results/robust_design/references/NAME/verify.json``."""
    front = front.copy()
    names = set(a.verify_references.split(","))
    for i, row in front.iterrows():
        name = str(row["design"]).split(":")[0]
        if row["kind"] != "reference" or name not in names or not pd.isna(row["verified_first_fall_kg"]):
            continue
        out = ROOT / "results" / "robust_design" / "references" / name
        out.mkdir(parents=True, exist_ok=True)
        got = verified_first_fall(row["family"], row["gains_file"], a, None, out)
        for k, v in (got or {}).items():
            front.loc[i, k] = v
        save(front)
    return front


def fill_missing(front: pd.DataFrame, a, save) -> pd.DataFrame:
    """``front`` with a robust design's empty torque metrics computed, and with ``--verify`` its
    empty ``verified_first_fall_kg`` (rows written before those columns were filled); ``save``
    after each row. ``--verify-references``: those reference rows verified as well."""
    front = front.copy()
    if a.verify and a.verify_references:
        front = verify_references(front, a, save)
    only = None if a.only is None else {float(x) for x in a.only.split(",")}
    for i, row in front.iterrows():
        if row["kind"] not in ("robust", "scheduled") or a.verify_references:
            continue
        scheduled = row["kind"] == "scheduled"
        if scheduled and (a.schedules is None or schedule_name(row) not in a.schedules.split(",")):
            continue  # --fill --schedules: these schedules alone
        if not scheduled and (a.schedules is not None or (
                only is not None and (row["family"] != a.family or float(row["M_kg"]) not in only))):
            continue  # --fill --only: these designs of --family alone
        ctrl = row["family"] if scheduled else FAMILIES[row["family"]].runs_as
        M = None if scheduled else float(row["M_kg"])
        scan = schedule_scan(SCHEDULES[schedule_name(row)].anchors) if scheduled else ()
        if pd.isna(row["peak_torque_Nm"]):
            for k, v in torque_metrics(ctrl, row["gains_file"], a).items():
                front.loc[i, k] = v
        if a.verify and (pd.isna(row["verified_first_fall_kg"]) or
                         (a.verify_nonlinear and pd.isna(row["verified_nonlinear_first_fall_kg"]))):
            got = verified_first_fall(ctrl, row["gains_file"], a, M,
                                      ROOT / pathlib.Path(row["gains_file"]).parent, scan)
            for k, v in (got or {}).items():
                front.loc[i, k] = v
        record = ROOT / pathlib.Path(row["gains_file"]).parent / "verify.json"
        if record.exists():  # the verification's own wall time, not its read-back's
            front.loc[i, "verify_s"] = json.loads(record.read_text())["wall_s"]
        save(front)
    return front


def design_tracking(controller: str, gains_file: str, a, out: pathlib.Path | None):
    """``tj.envelope_tracking`` of the design (module docstring), its record in ``out`` (None:
    not written)."""
    import twsbr_jax as tj

    r = tj.envelope_tracking(controller, gains_arg(gains_file), realisations=a.tracking_realisations,
                             sim=tj.SimOptions(T=a.tracking_T))
    if out is not None:
        (out / "tracking.json").write_text(json.dumps(r.to_json(), indent=1) + "\n")
    return r


def torque_metrics(controller: str, gains: str, a) -> dict:
    """The tracking runs' peak torque (the largest), chattering and share of periods at the torque
    limit (means over the runs), from ``envelope_runs``: the runs ``envelope_tracking`` summarises."""
    import twsbr_jax as tj
    from twsbr_jax.analysis.tracking import envelope_runs

    g = str(ROOT / gains) if (ROOT / gains).is_file() else gains
    df = envelope_runs(controller, g, realisations=a.tracking_realisations, sim=tj.SimOptions(T=a.tracking_T))
    return dict(peak_torque_Nm=float(df["peak_torque_Nm"].max()),
                chattering_Nm_per_s=float(df["chattering_Nm_per_s"].mean()),
                saturated_fraction=float(df["saturated_fraction"].mean()))


def stored_gains(fam: Family, r, out: pathlib.Path, model_mp: float | None) -> pathlib.Path:
    """The file a design is evaluated by: the tuning's ``tuned_gains.json``, or for a family
    evaluated as the plain LQR (``lqr-model``) ``K_gains.json``, the ``K`` its tuned weights design
    on its nominal model (``lqr_weights.weights_gain``), loadable by ``--controller lqr --gains``."""
    import twsbr_jax as tj
    from twsbr_jax.control.gainsets import save_gains
    from twsbr_jax.control.lqr_weights import weights_gain

    if fam.evaluated is None:
        return out / "tuned_gains.json"
    model = tj.PlantParams() if model_mp is None else tj.PlantParams(Mp=model_mp)
    K = weights_gain(r.gains, "paper", model)
    save_gains(out / "K_gains.json", fam.evaluated, "tuned", K,
               note=f"the K of the robust-tuned weights of tuned_gains.json (lqr-design) on the nominal model of "
                    f"Mp = {float(model.Mp):g} kg: the same loop without the model", model_Mp_kg=float(model.Mp),
               weights={"q": [float(x) for x in r.gains.q], "r": [float(x) for x in r.gains.r]})
    return out / "K_gains.json"


def run_design(family: str, M: float, a, model_mp: float | None = None) -> dict:
    """One design: its robust tuning (resumed where it stopped), its first fall, its tracking."""
    import twsbr_jax as tj

    fam = FAMILIES[family]
    out = OUT / family / f"M{M:g}"
    r = tj.tune_robust(design_plan(fam, M, a, model_mp), out=out, progress=a.progress)
    t1 = time.perf_counter()
    gains = stored_gains(fam, r, out, model_mp)  # relative to the repository where it lies inside
    gains_file = str(gains.relative_to(ROOT) if gains.is_relative_to(ROOT) else gains)
    ctrl = fam.runs_as
    ff = design_first_fall(ctrl, gains_file, a, out)
    t2 = time.perf_counter()
    tr = design_tracking(ctrl, gains_file, a, out)
    t3 = time.perf_counter()
    verified = verified_first_fall(ctrl, gains_file, a, M, out) or {}
    t4 = time.perf_counter()
    verify_s = verified.pop("verify_s", t4 - t3)
    torque = torque_metrics(ctrl, gains_file, a)
    text = f"robust M={M:g} kg" + ("" if model_mp is None else f", model {model_mp:g} kg")
    return dict(family=family, kind="robust", design=text, M_kg=M, model_Mp_kg=model_mp, tracking_m=tr.mean_m,
                tracking_fallen=";".join(str(c) for c in tr.fallen), worst_first_fall_kg=ff.first_falling_mass_kg,
                **verified,
                converged=r.converged, rounds=int(r.rounds["round"].iloc[-1]),
                search_robustness=float(r.rounds["search_robustness"].iloc[-1]), gains_file=gains_file,
                source="this run", tuning_s=float(r.seconds), first_fall_s=t2 - t1, tracking_s=t3 - t2,
                verify_s=verify_s, wall_s=float(r.seconds) + t4 - t1, **torque)


def schedule_name(row) -> str:
    """The schedule of a ``kind == scheduled`` row (its design: ``scheduled NAME: text``)."""
    return str(row["design"]).split(":")[0].split()[1]


def write_schedule(name: str, out: pathlib.Path, reading: float = 1.0, file: str = "gains.json") -> str:
    """The schedule's gains file (``smc-scheduled``: its two sets stacked, its anchors, the mass
    reading's factor) in ``out``, as a front row names it (relative to the repository inside it)."""
    from twsbr_jax.control.gainsets import load_gains, named_gains, save_gains
    from twsbr_jax.control.schedule import from_sets

    sch = SCHEDULES[name]
    light, heavy = (load_gains(ROOT / f, sch.controller)[1] if f.endswith(".json") else named_gains(sch.controller, f)
                    for f in (sch.light, sch.heavy))
    out.mkdir(parents=True, exist_ok=True)
    save_gains(out / file, f"{sch.controller}-scheduled", name, from_sets(light, heavy, sch.anchors, reading),
               note=f"{sch.text}; a smoothstep in log mass between (docs/model.md §6.4)", light=sch.light,
               heavy=sch.heavy)
    path = out / file
    return str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)


def reading_rows(name: str, a, out: pathlib.Path) -> pd.DataFrame:
    """The schedule's first fall (the tuner's sizes, the scan) and tracking with the mass read
    wrong by each factor of ``READINGS`` (``readings.csv`` in ``out``, resumable reading by
    reading; the gains files ``reading*.json`` beside it)."""
    path = out / "readings.csv"
    done = pd.read_csv(path) if path.exists() else pd.DataFrame(columns=["reading"])
    rows = done.to_dict("records")
    scan = schedule_scan(SCHEDULES[name].anchors)
    ctrl = f"{SCHEDULES[name].controller}-scheduled"
    for r in READINGS:
        if float(r) in set(done["reading"].astype(float)):
            continue
        t0 = time.perf_counter()
        gains_file = write_schedule(name, out, r, f"reading{r:g}.json")
        ff = design_first_fall(ctrl, gains_file, a, None, scan)
        tr = design_tracking(ctrl, gains_file, a, None)
        rows.append(dict(schedule=name, reading=float(r), worst_first_fall_kg=ff.first_falling_mass_kg,
                         last_safe_kg=ff.last_safe_mass_kg, tracking_m=tr.mean_m,
                         tracking_fallen=";".join(str(c) for c in tr.fallen), gains_file=gains_file,
                         wall_s=time.perf_counter() - t0))
        pd.DataFrame(rows).to_csv(path, index=False)
        print(f"robust_design: schedule {name}, reading x{r:g}: first fall {ff.first_falling_mass_kg} kg, "
              f"tracking {tr.mean_m}", file=sys.stderr, flush=True)
    return pd.DataFrame(rows)


def run_schedule(name: str, a) -> dict:
    """One mass-scheduled design (``SCHEDULES``): its first fall with the blend scanned, its
    tracking, its verification (the scan too), its torque metrics, then its readings."""
    sch = SCHEDULES[name]
    ctrl = f"{sch.controller}-scheduled"
    out = OUT / ctrl / name
    t1 = time.perf_counter()
    gains_file = write_schedule(name, out)
    scan = schedule_scan(sch.anchors)
    ff = design_first_fall(ctrl, gains_file, a, out, scan)
    t2 = time.perf_counter()
    tr = design_tracking(ctrl, gains_file, a, out)
    t3 = time.perf_counter()
    verified = verified_first_fall(ctrl, gains_file, a, None, out, scan) or {}
    t4 = time.perf_counter()
    verify_s = verified.pop("verify_s", t4 - t3)
    torque = torque_metrics(ctrl, gains_file, a)
    reading_rows(name, a, out)
    return dict(family=ctrl, kind="scheduled", design=f"scheduled {name}: {sch.text}",
                tracking_m=tr.mean_m, tracking_fallen=";".join(str(c) for c in tr.fallen),
                worst_first_fall_kg=ff.first_falling_mass_kg, **verified, gains_file=gains_file,
                source="this run", first_fall_s=t2 - t1, tracking_s=t3 - t2, verify_s=verify_s,
                wall_s=time.perf_counter() - t1, **torque)


def reference_rows(a) -> list[dict]:
    """The reference designs' rows from the hardware report's verdicts, their torque metrics
    recomputed (module docstring)."""
    v = pd.read_csv(REPORT)
    rows = []
    for name, family, text in REFERENCES:
        d = v[v["design"] == name].set_index("verdict")
        if d.empty:
            continue
        gains = d["gains"].iloc[0]
        record = json.loads((REPORT.parent / d.loc["tracking", "record"]).read_text())
        rows.append(dict(family=family, kind="reference", design=f"{name}: {text}",
                         tracking_m=float(d.loc["tracking", "value"]),
                         tracking_fallen=";".join(str(c) for c in record["summary"]["fallen"]),
                         worst_first_fall_kg=float(d.loc["first_fall", "value"]),
                         gains_file=gains, source=str(REPORT.relative_to(ROOT)),
                         **torque_metrics(family, gains, a)))
    return rows


def front_figure(front: pd.DataFrame, path: pathlib.Path) -> None:
    """Tracking (log scale) against the worst-case first falling mass, one marker a design: the
    robust designs of each family joined in the order of ``M``, the reference designs marked
    apart, a verified mass below the searched one drawn as a line to it."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for family, d in front[front["kind"] == "robust"].groupby("family"):
        d = d.sort_values("M_kg")
        (line,) = ax.plot(d["worst_first_fall_kg"], d["tracking_m"], "o-", label=f"{family}: robust designs")
        for k, (_, r) in enumerate(d.iterrows()):
            ax.annotate(f"M={r['M_kg']:g}", (r["worst_first_fall_kg"], r["tracking_m"]), fontsize=7,
                        textcoords="offset points", xytext=(-8, 6 + 9 * (k % 3)))
            if pd.notna(r["verified_first_fall_kg"]) and r["verified_first_fall_kg"] < r["worst_first_fall_kg"]:
                ax.plot([r["verified_first_fall_kg"], r["worst_first_fall_kg"]], [r["tracking_m"]] * 2,
                        color=line.get_color(), lw=3, alpha=0.4)
    sched = front[front["kind"] == "scheduled"]
    for k, (_, r) in enumerate(sched.iterrows()):
        ax.plot(r["worst_first_fall_kg"], r["tracking_m"], "D", color="crimson", ms=7,
                label="mass-scheduled designs (smc-, pid-scheduled)" if k == 0 else None)
        ax.annotate(schedule_name(r), (r["worst_first_fall_kg"], r["tracking_m"]), fontsize=7,
                    textcoords="offset points", xytext=(-30, -12 - 9 * (k % 3)))
        if pd.notna(r["verified_first_fall_kg"]) and r["verified_first_fall_kg"] < r["worst_first_fall_kg"]:
            ax.plot([r["verified_first_fall_kg"], r["worst_first_fall_kg"]], [r["tracking_m"]] * 2,
                    color="crimson", lw=3, alpha=0.4)
    for _, r in front[front["kind"] == "reference"].iterrows():
        ax.plot(r["worst_first_fall_kg"], r["tracking_m"], "k*", ms=10)
        ax.annotate(str(r["design"]).split(":")[0], (r["worst_first_fall_kg"], r["tracking_m"]), fontsize=7,
                    textcoords="offset points", xytext=(4, -10))
    ax.set_yscale("log")
    ax.set_xlabel("worst-case first falling mass under the hardware box [kg]")
    ax.set_ylabel("RMS tracking, paper cases 1-4 at the envelope [m]")
    ax.set_title("Tracking against worst-case payload (stars: reference designs; bars: verified mass)",
                 fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_front(front: pd.DataFrame, path: pathlib.Path) -> None:
    """``front`` into ``path``, merged with what is there (runs of other families, or a ``--fill``
    beside this run, may have written it since it was read): a design (family, kind, design) in
    both keeps this run's values, filled where empty from the file's; the file's others are kept.
    Under a lock, replaced atomically."""
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        front = front.reindex(columns=FRONT_COLUMNS)
        if path.exists():
            disk = pd.read_csv(path, dtype={"tracking_fallen": str}).reindex(columns=FRONT_COLUMNS)
            key = ["family", "kind", "design"]
            mine, theirs = front.set_index(key), disk.set_index(key)
            both = mine.index.intersection(theirs.index)
            mine.loc[both] = mine.loc[both].combine_first(theirs.loc[both])
            front = pd.concat([mine, theirs.loc[theirs.index.difference(mine.index, sort=False)]]).reset_index()
            front = front.reindex(columns=FRONT_COLUMNS)
        tmp = path.with_suffix(".tmp")
        front.to_csv(tmp, index=False)
        tmp.replace(path)


def model_masses(p, a, masses: list[float]) -> dict[float, float]:
    """``--model-masses`` by design mass; a family whose designs need their model to run (all but
    those stored by their K) takes none: its gains file would not say which model it was tuned on."""
    if a.model_masses is None:
        return {}
    if FAMILIES[a.family].evaluated is None:
        p.error(f"--model-masses: the {a.family} designs are stored as gains that need their model; "
                "lqr-model's are stored by their K")
    try:
        values = [float(x) for x in a.model_masses.split(",")]
    except ValueError:
        p.error(f"--model-masses: {a.model_masses!r} is not a list of masses")
    if len(values) != len(masses) or min(values) <= 0:
        p.error(f"--model-masses: one positive mass for each of the {len(masses)} --masses")
    return dict(zip(masses, values))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--family", default="smc", choices=sorted(FAMILIES))
    p.add_argument("--masses", default="20,30,40,50,60,77.5", help="the required masses M [kg], >= 6")
    p.add_argument("--only", default=None, help="run only these of --masses now (resumable)")
    p.add_argument("--model-masses", default=None,
                   help="the controllers' nominal model's body mass [kg], one a design of --masses "
                        "(lqr-model, whose designs are stored by their K; default: Table 1's)")
    p.add_argument("--T", type=float, default=10.0, help="the tuning's horizon (constraint and tracking) [s]")
    p.add_argument("--samples", type=int, default=8)
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--round-steps", type=int, default=10)
    p.add_argument("--budget", type=int, default=256, help="the tuning's search, per round")
    p.add_argument("--search-seed", type=int, default=0)
    p.add_argument("--truncation", type=float, default=0.01, help="the set's truncated-gradient window [s]")
    p.add_argument("--tracking-weight", type=float, default=1.0,
                   help="the cost's weight of the mean squared tracking error (CostWeights.tracking)")
    p.add_argument("--train-mass", default=None, metavar="LO:HI",
                   help="the training plants' mass range [kg] (default 3:M); 3:10 is the paper cases' range")
    p.add_argument("--fall-slope", action="store_true",
                   help="Robust(fall_slope=True): a fallen set point's smooth value falls with the horizon it lost")
    p.add_argument("--ff-T", type=float, default=10.0)
    p.add_argument("--ff-budget", type=int, default=1024)
    p.add_argument("--ff-realisations", type=int, default=16)
    p.add_argument("--ff-seed", type=int, default=0)
    p.add_argument("--corners", type=int, default=16)
    p.add_argument("--mass-tol", type=float, default=0.5, help="kg")
    p.add_argument("--tracking-T", type=float, default=150.0)
    p.add_argument("--tracking-realisations", type=int, default=4)
    p.add_argument("--verify", action=argparse.BooleanOptionalAction, default=True,
                   help="verified_first_fall_kg by tj.verify_design (--no-verify: left empty)")
    p.add_argument("--verify-budget-factor", type=int, default=4)
    p.add_argument("--verify-nonlinear", action="store_true", help="verify on the nonlinear plant too")
    p.add_argument("--verify-tracking", action="store_true", help="the tracking on fresh noise realisations too")
    p.add_argument("--verify-corners", default="all", help="corners of the box at each verification mass "
                                                           "(all, or at most this many)")
    p.add_argument("--verify-references", default=None,
                   help="with --fill --verify: verify these reference rows instead (e.g. smc_paper,pid_search)")
    p.add_argument("--fill", action="store_true",
                   help="only compute the designs' empty torque metrics (and verified masses, with --verify)")
    p.add_argument("--schedules", default=None,
                   help=f"run these mass-scheduled designs instead ({', '.join(SCHEDULES)}; all: every one); "
                        "with --fill: fill these alone")
    p.add_argument("--progress", action="store_true")
    p.add_argument("--figure", action="store_true", help="only draw front.png from front.csv")
    p.add_argument("--out", default=None, help="the front's directory (default results/robust_design): "
                                               "another size of run goes to another directory")
    a = p.parse_args(argv)
    if a.out is not None:
        global OUT
        OUT = pathlib.Path(a.out).resolve()
    masses = [float(x) for x in a.masses.split(",")]
    if len(masses) < 6:
        p.error("--masses: a front needs at least 6 designs")
    now = masses if a.only is None else [float(x) for x in a.only.split(",")]
    models = model_masses(p, a, masses)
    jax.config.update("jax_enable_x64", True)
    OUT.mkdir(parents=True, exist_ok=True)
    front_file = OUT / "front.csv"
    front = (pd.read_csv(front_file, dtype={"tracking_fallen": str}) if front_file.exists()
             else pd.DataFrame(columns=FRONT_COLUMNS))
    refs = front[front["kind"] == "reference"]
    if refs.empty or refs["tracking_fallen"].isna().all() or refs["peak_torque_Nm"].isna().any():
        front = pd.concat([pd.DataFrame(reference_rows(a)), front[front["kind"] != "reference"]], ignore_index=True)
    if a.figure:
        front_figure(front, OUT / "front.png")
        return
    if a.schedules == "all":
        a.schedules = ",".join(SCHEDULES)
    unknown = [n for n in (a.schedules or "").split(",") if a.schedules and n not in SCHEDULES]
    if unknown:
        p.error(f"--schedules: unknown {', '.join(unknown)}; choose from {', '.join(SCHEDULES)} or all")
    if a.fill:
        front = fill_missing(front, a, lambda f: write_front(f, front_file))
        write_front(front, front_file)
        front_figure(front, OUT / "front.png")
        return
    for name in (a.schedules.split(",") if a.schedules else []):
        done = (front["kind"] == "scheduled") & front["design"].astype(str).str.startswith(f"scheduled {name}:")
        if not done.any():
            front = pd.concat([front, pd.DataFrame([run_schedule(name, a)])], ignore_index=True)
            write_front(front, front_file)
    if a.schedules:
        now = []  # the schedules alone
    for M in now:
        done = (front["family"] == a.family) & (front["kind"] == "robust") & (front["M_kg"] == M)
        if done.any():
            continue  # this design is done
        row = run_design(a.family, M, a, models.get(M))
        front = pd.concat([front, pd.DataFrame([row])], ignore_index=True)
        write_front(front, front_file)
        print(f"robust_design: {a.family} M={M:g} kg: converged={row['converged']}, {row['rounds']} rounds, "
              f"tracking {row['tracking_m']}, first fall {row['worst_first_fall_kg']} kg, "
              f"{row['wall_s']:.0f} s", file=sys.stderr, flush=True)
    write_front(front, front_file)
    front_figure(front, OUT / "front.png")


if __name__ == "__main__":
    import twsbr_jax as tj

    # an entry point: a host device per core and the XLA:CPU options (docs/performance.md), as
    # the twsbr command line sets them; without them a first fall ran 23 times slower here
    tj.configure_cpu()
    main()
