"""A front of tracking against worst-case payload, one robust tuning per design
(docs/robust-tuning.md): for a controller family, the required mass ``M`` swept over at least six
values, each design the robust tuning of the family's gains against the hardware box
(``hardware_worst.box_hardware``: tilt bias +-0.5 deg, each noise std 0.5-2x, 0-2 periods of
delay, 4-6 N m per wheel) with every mass up to ``M`` (``Robust.mass``), the tracking cost on
the envelope's point (``ENVELOPE``: bias +0.5 deg, the envelope's noise, 1 period, 5 N m) over
training masses in [3, M] kg.

Writes ``results/robust_design/``: ``front.csv`` (one row a design: ``family``, ``design``,
``M_kg``, ``tracking_m``, ``worst_first_fall_kg``, ``verified_first_fall_kg``, ``converged``,
``rounds``, ``gains_file``, ``wall_s``) and, per design, ``FAMILY/M.../`` (the tuning's
``tuned_gains.json``, loadable by ``--gains``, its ``rounds.csv``, ``rounds.png`` and state).
Resumable design by design: a design whose row is in ``front.csv`` is not run again, and a
design interrupted mid-tuning continues from its last finished round.

The columns ``tracking_m``, ``worst_first_fall_kg`` and ``verified_first_fall_kg`` come from
the functions named in ``COLUMNS`` (the tracking at the envelope's point, the first falling mass
by the tuner's own search, its verification apart from the tuning), resolved by name from
``twsbr_jax`` when they exist there; where one does not (yet) exist the column is left empty.

Families are the small table ``FAMILIES`` (the SMC first; the PID and the LQR by its design
weights slot in by a row each). Run: ``python experiments/robust_design.py [--family smc]
[--masses 20,30,40,50,60,77.5] [--T 20] [--rounds 6] [--budget 256]``. The full front is long
(hours on two cores); nothing here runs it by default in the tests.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
from typing import Any, NamedTuple

import jax
import pandas as pd

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
OUT = ROOT / "results" / "robust_design"


class Family(NamedTuple):
    """A controller family of the front: its controller, starting gains and tuned fields."""

    controller: str
    initial: str
    fields: tuple[str, ...]


FAMILIES = {
    "smc": Family("smc", "paper", ("c", "eta")),
    "pid": Family("pid", "search", ("kp", "ki", "kd")),
    # "lqr-weights": the LQR tuned by its design weights Q, R (a controller of its own, to come)
}

#: front.csv column -> the twsbr_jax function that computes it from (family, gains_file, M),
#: wired when it exists (the verification and tracking helpers of the front).
COLUMNS = {"tracking_m": "envelope_tracking", "worst_first_fall_kg": "design_first_fall",
           "verified_first_fall_kg": "verify_design"}
FRONT_COLUMNS = ["family", "design", "M_kg", "tracking_m", "worst_first_fall_kg", "verified_first_fall_kg",
                 "converged", "rounds", "gains_file", "wall_s"]


def envelope():
    from hardware_worst import BIAS, NOISE

    import twsbr_jax as tj

    return tj.Hardware(torque_limit=5.0, delay_steps=1.0, noise=tj.Channels(**NOISE),
                       bias=tj.Channels(theta=BIAS), quantum=tj.Channels(s=0.0006, phi=0.004))


def design_plan(fam: Family, M: float, a):
    """The robust tuning of ``fam``'s gains with every mass up to ``M`` on the hardware box."""
    from hardware_worst import MASS_RANGE, box_hardware

    import twsbr_jax as tj
    from twsbr_jax.study.axes import Uniform

    box = tj.Space(plant=tj.PlantParams(Mp=Uniform(*MASS_RANGE)), hardware=box_hardware())
    train = tj.Space(plant=tj.PlantParams(Mp=Uniform(3.0, max(M, 3.5))), hardware=envelope())
    robust = tj.Robust(box, mass=M, rounds=a.rounds, round_steps=a.round_steps,
                       search=tj.Search(method="cem", budget=a.budget, population=32,
                                        seed=a.search_seed))
    return tj.plan_tuning(fam.controller, train, gains=tj.Tunable(initial=fam.initial, fields=fam.fields),
                          objective=robust, sim=tj.SimOptions(T=a.T), samples=a.samples, evaluation=None)


def column(name: str, fam: str, gains_file: str, M: float) -> Any:
    """A front column from the function ``COLUMNS[name]`` of ``twsbr_jax``, empty where it does not exist."""
    import twsbr_jax as tj

    fn = getattr(tj, COLUMNS[name], None)
    return None if fn is None else fn(fam, gains_file, M)


def run_design(family: str, M: float, a) -> dict:
    """One design: its robust tuning (resumed where it stopped) and its row of the front."""
    import twsbr_jax as tj

    fam = FAMILIES[family]
    out = OUT / family / f"M{M:g}"
    t0 = time.perf_counter()
    r = tj.tune_robust(design_plan(fam, M, a), out=out, progress=True)
    gains_file = str((out / "tuned_gains.json").relative_to(ROOT))
    row = dict(family=family, design=f"robust M={M:g} kg", M_kg=M, converged=r.converged,
               rounds=int(r.rounds["round"].iloc[-1]), gains_file=gains_file,
               wall_s=float(r.seconds) if r.seconds else time.perf_counter() - t0)
    for name in COLUMNS:
        row[name] = column(name, family, gains_file, M)
    return row


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--family", default="smc", choices=sorted(FAMILIES))
    p.add_argument("--masses", default="20,30,40,50,60,77.5", help="the required masses M [kg], >= 6")
    p.add_argument("--T", type=float, default=20.0)
    p.add_argument("--samples", type=int, default=8)
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--round-steps", type=int, default=15)
    p.add_argument("--budget", type=int, default=256)
    p.add_argument("--search-seed", type=int, default=0)
    a = p.parse_args(argv)
    masses = [float(x) for x in a.masses.split(",")]
    if len(masses) < 6:
        p.error("--masses: a front needs at least 6 designs")
    jax.config.update("jax_enable_x64", True)
    OUT.mkdir(parents=True, exist_ok=True)
    front_file = OUT / "front.csv"
    front = pd.read_csv(front_file) if front_file.exists() else pd.DataFrame(columns=FRONT_COLUMNS)
    for M in masses:
        if ((front["family"] == a.family) & (front["M_kg"] == M)).any():
            continue  # this design is done
        row = run_design(a.family, M, a)
        front = pd.concat([front, pd.DataFrame([row])[FRONT_COLUMNS]], ignore_index=True)
        front.to_csv(front_file, index=False)
        print(f"robust_design: {a.family} M={M:g} kg: converged={row['converged']}, "
              f"{row['rounds']} rounds, {row['wall_s']:.0f} s", file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
