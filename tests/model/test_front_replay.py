"""The robust fronts' designs replayed by the independent reference simulator
(``tests/hardware_reference.py``, written from docs/model.md §12 without the engine): for every
design of ``results/robust_design*/front.csv`` (rows ``kind == robust`` and ``scheduled``; the
reference rows are Table 2's and other known designs, checked elsewhere), its records' verdicts
are recomputed.

What is replayed, per design (its gains file's directory holds ``first_fall.json`` and, where it
was verified, ``verify.json``):

* **the worst point** of each record (``at_first``: the box point found at the first falling
  mass) **falls**: the valuation's quantile of its no-fall robustness over the record's
  realisations is negative;
* **the last safe point** (``last_safe``) of each record **does not fall** (quantile >= 0);
* **the corners** each record tried at its last safe mass (``corners_tried`` of the box's
  ``corners_total``: 16 of 2^9 = 512 in the tuner's runs, all 512 in a verification, drawn with
  the record's seed: first_fall's search seed 0, the verification's 1,000,000;
  :func:`twsbr_jax.analysis.first_fall.corner_points` lists them, and a test below checks that
  every corner a record names is among them) **do not fall**: the subset, deterministic, that
  the engine's verdicts rest on. By default 4 a record (``CORNERS``): every fourth of the 16
  its seed draws first (``DRAWN``, sorted by their codes), so each is one the record tried;
  ``TWSBR_REPLAY_CORNERS=N`` replays N (the first ``max(N, 16)`` drawn, spread). All 512
  corners of ten designs are 82k simulations of 10 s, far beyond this file's budget.
  ``TWSBR_REPLAY_CORNERS=all`` replays instead all 512 at the last safe mass of the design's
  *stated* first fall: the verified one (``verify.json``) where it
  exists, else first_fall's (40-100 s a design on the shared cores).

The point replays and the tried corners check what the engine computed: they pass (30 points,
240 corners). The corners beyond the 16 tried are the issue's stronger check, and it does not
hold everywhere (``TWSBR_REPLAY_CORNERS=all`` on the committed designs): at first_fall's
(unverified) last safe masses 16-40 of the 512 corners fall for every design, so an unverified
``worst_first_fall_kg`` overstates the box's first fall (by 0.8-1.2 kg where a verification
exists); at the verified last safe masses no corner falls for M = 20, 40, 60 and 77.5 kg, but
8 fall for M = 30 kg (44.81 kg; the worst's median -7e-4, 10 of 16 realisations fallen), below
its verified first fall of 45.20 kg: the verification tried 16 corners, not all 512. The
engine agrees on those corners (M = 30 kg's worst at 44.81 kg: median -7.32e-4 in the engine,
-7.33e-4 here): the gap is the bisection's corner subset, not the simulators.

**The valuation** is the engine's (``analysis/first_fall.py``): a candidate's value is the
``quantile`` (0.5) of its robustness over ``realisations`` (16) noise realisations, the samples
``0 .. R-1`` of the plan's seed (``experiments/hardware_worst.plan_at``: seed 0), the no-fall
robustness ``(theta_fall - max|theta|) / theta_fall`` (docs/model.md §13.1; -1 for a non-finite
state). **The plan** is ``hardware_worst.plan_at`` on ``box_hardware()``, the box both records
were searched on: T = 10 s (``experiments/robust_design.py``'s ``--ff-T``, as
``results/robust_design*/README.md`` state: the records do not store it), dt = 1 ms, the
point's box columns (torque limit, delay, six noise stds, tilt bias), the box's fixed columns
(encoder quantisation of ``s`` and ``phi``), no initial tilt or offset, the SMC's internal model
at Table 1. The sweep's ``seed`` and ``sample`` name each realisation's §12.2 noise key, so the
reference draws the very noise the engine drew: the engine's sweep of the robust SMC design
``M = 20 kg`` at its worst point (16 realisations) matched the reference with the same ``fell``
and ``fell_at_s`` on every realisation and the robustness to 3e-6 (2e-5 at its last safe point:
the SMC rides its torque limit and amplifies the float32 draws' round-off,
``tests/model/test_reference_gains.py``); an ``lqr-design`` file's sweep matched to 1e-8.

**Gains.** A design's gains file is read by the reference itself (``load_gains_file``); an
``lqr-design`` file holds the LQR's weights ``q, r``, not ``K``, so the reference designs ``K``
by its own CARE (SciPy's ``solve_continuous_are``) on eq. 5 linearised at Table 1 (the nominal
model the engine's ``lqr-design`` designs on), checked here against the engine's design.

**Cost.** All replays of a controller family are one reference ``simulate`` call (gains,
mass and hardware per sample), made once for the module. By default the replays are those of
the current front, ``results/robust_design/`` (32 designs, 3 of them mass-scheduled, each
verified: 2 points and 4 corners a record, 12 points of 16 realisations a design, about 6,000
samples, about 20 s; all 16
drawn corners a record, ``TWSBR_REPLAY_CORNERS=16``, took 57 s with 23 designs); the older
fronts (``robust_design_first``, ``robust_design_long``: 10 designs, twice the points where
verified, 4,320 samples more) replay only with ``TWSBR_REPLAY_FRONTS=all`` (the replay tests are
parametrised over them only then). Their
cheap checks (records present, the recorded corners among ``corner_points``) run for every front.
A verification that tried all 512 corners at its last safe mass replays 4 of the 16 its seed
draws by default (8,192 samples a verified design for all of them, about 30 s here), all with
``TWSBR_REPLAY_CORNERS=all``.

Covers: twsbr_jax.analysis.first_fall, twsbr_jax.control.design, twsbr_jax.control.lqr_weights
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import pathlib
import sys
from typing import NamedTuple

import hardware_reference as hr
import numpy as np
import pytest

from twsbr_jax.analysis.first_fall import corner_points
from twsbr_jax.control.design import nominal_gains
from twsbr_jax.control.lqr_weights import default_gains as lqr_design_defaults

ROOT = pathlib.Path(__file__).resolve().parents[2]
T = 10.0  # robust_design.py's --ff-T (module docstring)
NOMINAL_MASS = 3.0  # the plan's mass, replaced by each record's
VALUE_ATOL = 0.01  # the reference's quantile against the record's: at most 3e-4 seen (a fallen pair)
_CORNERS_ENV = os.environ.get("TWSBR_REPLAY_CORNERS", "")
ALL_CORNERS = _CORNERS_ENV == "all"
DRAWN = 16  # a record's corners are drawn from the first DRAWN its seed draws (what first_fall tried)
#: corners replayed a record (module docstring): a spread subset of the DRAWN, or N of them
CORNERS = int(_CORNERS_ENV) if _CORNERS_ENV.isdigit() else 4
#: the front whose designs are replayed by default; ``TWSBR_REPLAY_FRONTS=all``: every front
CURRENT_FRONT = "results/robust_design/front.csv"
ALL_FRONTS = os.environ.get("TWSBR_REPLAY_FRONTS", "") == "all"


def load_hardware_worst():
    """``experiments/hardware_worst.py``, the module that defines the box and the plan the
    records were computed on (experiments are scripts, not a package)."""
    spec = importlib.util.spec_from_file_location("hardware_worst", ROOT / "experiments" / "hardware_worst.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    path = list(sys.path)
    try:
        spec.loader.exec_module(mod)
    finally:
        sys.path[:] = path  # the script puts experiments/ first on the path: not for the session
    return mod


HW = load_hardware_worst()


class Design(NamedTuple):
    front: str  # the front.csv it is a row of
    name: str  # its design column
    gains_file: pathlib.Path

    @property
    def dir(self) -> pathlib.Path:
        return self.gains_file.parent

    @property
    def id(self) -> str:
        return str(self.dir.relative_to(ROOT / "results"))

    @property
    def controller(self) -> str:
        return json.loads(self.gains_file.read_text())["controller"]


def robust_designs() -> list[Design]:
    """Every ``kind == robust`` row of every ``results/robust_design*/front.csv``, and every
    mass-scheduled design (``kind == scheduled``, ``smc-scheduled``: the reference blends its
    gains by the sample's mass itself, docs/model.md §6.4)."""
    out = []
    for front in sorted((ROOT / "results").glob("robust_design*/front.csv")):
        with front.open(newline="") as f:
            for row in csv.DictReader(f):
                if row["kind"] in ("robust", "scheduled"):
                    out.append(Design(str(front.relative_to(ROOT)), row["design"], ROOT / row["gains_file"]))
    return out


DESIGNS = robust_designs()
#: the controllers the reference simulates (lqr-design through its own K, module docstring)
REPLAYABLE = ("lqr", "lqr-design", "smc", "pid", "smc-scheduled", "pid-scheduled")


def replayed_by_default(d: Design) -> bool:
    """Whether the module replays ``d``: a design of the current front, or any with
    ``TWSBR_REPLAY_FRONTS=all`` (module docstring)."""
    return ALL_FRONTS or d.front == CURRENT_FRONT


#: the designs the replay tests are parametrised over (module docstring)
REPLAYED = [d for d in DESIGNS if replayed_by_default(d)]


def replayable(d: Design) -> None:
    """Skip, saying why, a design of a controller the reference does not simulate (smc-sign, a
    user's own)."""
    if d.controller not in REPLAYABLE:
        pytest.skip(f"{d.id}: the reference simulates {', '.join(REPLAYABLE)}, not {d.controller}")


class Case(NamedTuple):
    """One point to replay: its design, where it comes from and the record's verdict."""

    design: str  # Design.id
    record: str  # first_fall or verify
    what: str  # at_first, last_safe, or "corner N" (N: its index in corner_points)
    mass: float
    point: dict  # the box's columns
    falls: bool  # the record's verdict
    robustness: float | None  # the record's value (None for a corner: not recorded alone)
    realisations: int
    quantile: float


def records(d: Design) -> dict[str, dict]:
    """The design's records replayed on the paper plant: ``first_fall`` and, where verified on
    it, ``verify``."""
    out = {"first_fall": json.loads((d.dir / "first_fall.json").read_text())}
    v = d.dir / "verify.json"
    if v.exists():
        rec = json.loads(v.read_text())
        if rec.get("plant", "paper") == "paper":
            out["verify"] = rec
    return out


def valuation(rec: dict) -> tuple[int, float]:
    val = rec.get("valuation") or {"realisations": rec["realisations"], "quantile": rec["quantile"]}
    assert val["quantile"] is not None, "a one-realisation record: nothing to take a quantile of"
    return int(val["realisations"]), float(val["quantile"])


def plan_of(d: Design):
    """The engine's plan of the design's first-fall records (module docstring)."""
    return HW.plan_at(d.controller, str(d.gains_file), NOMINAL_MASS, HW.box_hardware(), T)


def record_seed(name: str, rec: dict) -> int:
    """The seed a record's corners were drawn with: first_fall's search seed (0, robust_design's
    ``--ff-seed``, not stored), a verification's methods' seed (1,000,000 + it, stored)."""
    if name == "first_fall":
        return 0
    seeds = {int(m["seed"]) for m in rec["methods"]}
    assert len(seeds) == 1, seeds
    return seeds.pop()


def corner_cases(d: Design, recs: dict[str, dict]) -> list[Case]:
    """The corners replayed at a last safe mass: those each record tried, at its own; with
    ``TWSBR_REPLAY_CORNERS=all`` all ``2^d`` at the last safe mass of the design's stated first
    fall: the verified one where ``verify`` exists, else first_fall's."""
    if ALL_CORNERS:
        recs = {k: v for k, v in recs.items() if k == ("verify" if "verify" in recs else "first_fall")}
    out = []
    for name, rec in recs.items():
        if rec.get("last_safe") is None:
            continue
        R, q = valuation(rec)
        tried = rec.get("corners_tried") or rec["corners"]
        limit = rec["corners_total"] if ALL_CORNERS else min(max(CORNERS, DRAWN), tried)
        pts = list(enumerate(corner_points(plan_of(d), int(limit), record_seed(name, rec))[0]))
        if not ALL_CORNERS and len(pts) > CORNERS:  # every k-th: spread over the box's sorted codes
            pts = pts[::len(pts) // CORNERS][:CORNERS]
        m = float(rec["last_safe"]["Mp_kg"])
        out += [Case(d.id, name, f"corner {i}", m, pt, False, None, R, q) for i, pt in pts]
    return out


def cases_of(d: Design) -> list[Case]:
    """Every point of the design replayed: each record's two, then the corners."""
    out, recs = [], records(d)
    for name, rec in recs.items():
        R, q = valuation(rec)
        for what in ("at_first", "last_safe"):
            st = rec.get(what)
            if st is not None:
                out.append(Case(d.id, name, what, float(st["Mp_kg"]), dict(st["point"]), bool(st["falls"]),
                                float(st["robustness"]), R, q))
    return out + corner_cases(d, recs)


class Replayed(NamedTuple):
    value: float  # the quantile of the reference's robustness
    fell_share: float  # the share of realisations that fell


def reference_robustness(out: dict) -> np.ndarray:
    """No-fall robustness of the reference's metrics (docs/model.md §13.1): -1 where a sample
    fell with a finite tilt inside the threshold (a non-finite or out-of-bound step)."""
    theta = np.radians(np.asarray(out["max_abs_theta_deg"], float))
    rho = (math.pi / 2 - theta) / (math.pi / 2)
    return np.where(np.asarray(out["fell"], bool) & (rho >= 0), -1.0, rho)


def replay_family(controller: str, gains: list[dict], cases: list[Case], seed: int, quantum: dict) -> list[Replayed]:
    """Every case of one controller family in ONE reference ``simulate`` call: case ``i``'s
    realisations ``0 .. R-1`` are consecutive samples with its gains, mass and hardware."""
    reps = np.asarray([c.realisations for c in cases])
    col = lambda key: np.repeat(np.asarray([c.point[key] for c in cases], float), reps)  # noqa: E731
    full = [hr.gains_of(controller, g, 1) for g in gains]  # every field, Table 2's where left out
    batch = {k: np.concatenate([np.repeat(g[k], r, axis=0) for g, r in zip(full, reps)]) for k in full[0]}
    noise = {ch: col(hr.channel_column("noise", ch)) for ch in hr.CHANNELS
             if hr.channel_column("noise", ch) in cases[0].point}
    out = hr.simulate(controller, gains=batch, Mp=np.repeat([c.mass for c in cases], reps), T=T,
                      torque_limit=col("torque_limit_Nm"), delay=np.rint(col("delay_steps")).astype(np.int64),
                      noise=noise, bias={"theta": col("bias_theta_rad")}, quantum=quantum, seed=seed,
                      sample=np.concatenate([np.arange(r) for r in reps]))
    rho, fell = reference_robustness(out), np.asarray(out["fell"], bool)
    ends = np.cumsum(reps)
    return [Replayed(float(np.quantile(rho[e - r:e], c.quantile)), float(fell[e - r:e].mean()))
            for c, e, r in zip(cases, ends, reps)]


def box_fixed() -> dict:
    """The box's fixed hardware columns the reference needs (the quantisation), and a check
    that it fixes nothing else the records leave out."""
    hw = HW.box_hardware()
    assert math.isinf(float(hw.slew_limit)) and float(hw.motor_tau) == 0.0
    assert all(float(getattr(hw.bias, ch)) == 0.0 for ch in hr.CHANNELS if ch != "theta")
    return {ch: float(getattr(hw.quantum, ch)) for ch in hr.CHANNELS}


@pytest.fixture(scope="module")
def replayed() -> list[tuple[Case, Replayed]]:
    by_family: dict[str, tuple[list, list]] = {}
    for d in (d for d in DESIGNS if d.controller in REPLAYABLE and replayed_by_default(d)):
        controller, gains = hr.load_gains_file(d.gains_file)
        cs = cases_of(d)
        fam = by_family.setdefault(controller, ([], []))
        fam[0].extend([gains] * len(cs))
        fam[1].extend(cs)
    seed, quantum = plan_of(DESIGNS[0]).seed, box_fixed()
    out = []
    for controller, (gains, cs) in by_family.items():
        out += zip(cs, replay_family(controller, gains, cs, seed, quantum))
    return out


def of_design(replayed, d: Design, what: str) -> list[tuple[Case, Replayed]]:
    return [(c, r) for c, r in replayed if c.design == d.id and c.what.startswith(what)]


def show(c: Case, r: Replayed) -> str:
    return (f"{c.design} {c.record} {c.what} at {c.mass:.6g} kg {c.point}: reference quantile "
            f"{r.value:.6g} (fell {r.fell_share:.3g} of {c.realisations}), record {c.robustness}")


def test_the_fronts_hold_robust_designs_with_records():
    """The parametrisation is not silently empty, and every design has its first-fall record
    (a quantile over realisations, the valuation replayed)."""
    assert DESIGNS, "no kind == robust row in results/robust_design*/front.csv"
    assert any(d.front == CURRENT_FRONT for d in DESIGNS), f"no kind == robust row in {CURRENT_FRONT}"
    for d in DESIGNS:
        assert d.gains_file.exists(), d
        assert (d.dir / "first_fall.json").exists(), d
        for rec in records(d).values():
            valuation(rec)


@pytest.mark.parametrize("d", DESIGNS, ids=lambda d: d.id)
def test_recorded_corners_are_the_corners_replayed(d):
    """Every point a record says a corner found, at any mass, is one of the corners
    :func:`corner_points` lists for the record's seed (first_fall: 0; verify: its methods' seed):
    the replayed corners are the ones the search tried, and the box's axes and ends are the
    record's."""
    recs = records(d)
    groups = [(recs["first_fall"], record_seed("first_fall", recs["first_fall"]), recs["first_fall"]["steps"])]
    if "verify" in recs:
        for m in recs["verify"]["methods"]:
            groups.append((m["first_fall"], int(m["seed"]), m["first_fall"]["steps"]))
    for rec, seed, steps in groups:
        tried = corner_points(plan_of(d), int(rec["corners_tried"]), seed)[0]
        for pt in [s["point"] for s in steps if s["found_by"] == "corner"]:
            assert pt in tried, (d.id, seed, pt)


def test_some_record_names_a_corner():
    """The check above has something to check: some step of the committed records was found
    by a corner."""
    assert any(s["found_by"] == "corner" for d in DESIGNS for s in records(d)["first_fall"]["steps"])


@pytest.mark.parametrize("d", REPLAYED, ids=lambda d: d.id)
def test_worst_point_falls_in_the_reference(replayed, d):
    """Each record's worst point at its first falling mass falls (quantile < 0), near the
    record's value."""
    replayable(d)
    got = of_design(replayed, d, "at_first")
    if not got:
        pytest.skip(f"{d.id}: nothing falls up to the mass range's top in its records")
    for c, r in got:
        assert c.falls
        assert r.value < 0, "the worst point does not fall in the reference: " + show(c, r)
        assert abs(r.value - c.robustness) <= VALUE_ATOL, show(c, r)


@pytest.mark.parametrize("d", REPLAYED, ids=lambda d: d.id)
def test_last_safe_point_stands_in_the_reference(replayed, d):
    """Each record's worst point at its last safe mass does not fall (quantile >= 0)."""
    replayable(d)
    got = of_design(replayed, d, "last_safe")
    if not got:
        pytest.skip(f"{d.id}: the mass range's bottom already falls in its records")
    for c, r in got:
        assert not c.falls
        assert r.value >= 0, "the last safe point falls in the reference: " + show(c, r)
        assert abs(r.value - c.robustness) <= VALUE_ATOL, show(c, r)


@pytest.mark.parametrize("d", REPLAYED, ids=lambda d: d.id)
def test_corners_at_last_safe_mass_stand_in_the_reference(replayed, d):
    """The corners first_fall tried (module docstring) at its last safe mass do not fall."""
    replayable(d)
    got = of_design(replayed, d, "corner")
    if not got:
        pytest.skip(f"{d.id}: no last safe mass in its records")
    fallen = [show(c, r) for c, r in got if r.value < 0]
    assert not fallen, f"{len(fallen)} of {len(got)} corners fall at the last safe mass:\n" + "\n".join(fallen)


def test_reference_lqr_design_is_the_engines():
    """The reference's own design of ``K`` from weights (SciPy's CARE on eq. 5 at Table 1)
    equals the engine's ``nominal`` design, whose weights are lqr-design's defaults (Bryson's):
    an ``lqr-design`` gains file replays with the engine's ``K`` to round-off."""
    w = lqr_design_defaults()
    K = hr.lqr_from_weights(np.asarray(w.q), np.asarray(w.r))
    np.testing.assert_allclose(K, np.asarray(nominal_gains("paper").K), rtol=1e-9, atol=1e-9)


def test_a_design_stored_by_its_k_is_the_references_design_of_its_weights():
    """A design tuned by its LQR weights on another nominal model (``lqr-model``) is stored as
    the plain LQR's ``K`` beside its weights and model mass: the reference's own design (SciPy's
    CARE at that model) of those weights gives that ``K``. Relative to max |K|: both solvers are
    backward stable, the tuned weights span four decades (test_lqr_weights' _RTOL_SCIPY)."""
    stored = [d for d in REPLAYED if "model_Mp_kg" in json.loads(d.gains_file.read_text())]
    assert stored, "the current front has no design stored by its K"
    for d in stored:
        doc = json.loads(d.gains_file.read_text())
        K = np.asarray(doc["gains"]["K"])
        ref = hr.lqr_from_weights(doc["weights"]["q"], doc["weights"]["r"], {"Mp": doc["model_Mp_kg"]})
        np.testing.assert_allclose(ref, K, rtol=0, atol=1e-8 * np.abs(K).max(), err_msg=d.id)
