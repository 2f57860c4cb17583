"""Tracking at the hardware envelope's point (docs/hardware.md): the paper's cases 1-4 (3, 3 with
the 0.5 N m pulse, 6 and 10 kg) under one hardware setting, over several sensor-noise
realisations, summed up as the mean RMS tracking error of the cases that stand.

**The setting** is :data:`HARDWARE_ENVELOPE` by default (the hardware study's envelope: +0.5 deg
of tilt bias, one control period of delay, 5 N m per wheel, a MEMS IMU's and 1,000-count
encoders' noise and quanta), over the paper's horizon T = 150 s.

**The seed rule.** Realisation ``r`` (``0 .. R-1``) of case ``i`` (``0 .. 3``) draws its sensor
noise from ``noise_keys(seed + r, i)``: realisation ``r`` is exactly ``twsbr paper --seed
SEED+r`` with the same hardware flags (its rows of cases 1-4), and realisation 0 at seed 0 is the
draw of ``results/hardware/paper_cases.csv``. Seeds ``s`` and ``s + 1`` therefore share ``R - 1``
realisations: to draw fresh ones, step the seed by ``R``.

**A fall is marked, not averaged**: a case falls when any of its realisations falls; the
headline :attr:`EnvelopeTracking.mean_m` is the mean, over the cases that stand, of each case's
mean RMS over its realisations (``None`` when every case falls), and
:attr:`EnvelopeTracking.fallen` names the cases that fall.
"""

from __future__ import annotations

import pathlib
import time
from typing import Any, NamedTuple

import jax
import numpy as np

from twsbr_jax.control import Controller, resolve_controller
from twsbr_jax.control.gainsets import read_gains
from twsbr_jax.core import validate
from twsbr_jax.model.hardware import Channels, Hardware, noise_keys
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.rollout import Scenario
from twsbr_jax.study.cases import PAPER_CASES, run_cases
from twsbr_jax.study.plan import SimOptions

__all__ = ["HARDWARE_ENVELOPE", "TRACKING_CASES", "EnvelopeTracking", "envelope_runs", "envelope_tracking",
           "fixed_tree"]

#: the hardware study's envelope (``experiments/hardware_study.py``'s ``ENVELOPE``)
HARDWARE_ENVELOPE = Hardware(
    torque_limit=5.0, delay_steps=1.0,
    noise=Channels(theta=0.001, theta_dot=0.004, v=0.01, phi_dot=0.004, X=0.002, Y=0.002),
    bias=Channels(theta=0.0087),
    quantum=Channels(s=0.0006, phi=0.004),
)

#: the paper's cases 1-4 (case 5's 50 kg is a payload, not a tracking case)
TRACKING_CASES = PAPER_CASES[:4]


class EnvelopeTracking(NamedTuple):
    """The result of :func:`envelope_tracking`: per case (in :attr:`cases`' order) the mean and
    the largest RMS tracking error over the realisations and whether any realisation fell."""

    cases: tuple[int, ...]  # the paper's case numbers
    mean_rms_m: tuple[float, ...]  # per case, the mean over the realisations [m]
    max_rms_m: tuple[float, ...]  # per case, the largest over the realisations [m]
    fell: tuple[bool, ...]  # per case, whether any realisation fell
    mean_m: float | None  # the mean of mean_rms_m over the cases that stand (None: all fall)
    realisations: int
    seed: int
    T: float
    simulations: int
    wall_s: float

    @property
    def fallen(self) -> tuple[int, ...]:
        """The case numbers that fall."""
        return tuple(c for c, f in zip(self.cases, self.fell) if f)

    def to_json(self) -> dict:
        """The result as JSON-ready values."""
        return {**self._asdict(), "fallen": list(self.fallen)}


def fixed_tree(tree: Any) -> Any:
    """``tree`` (a :class:`Hardware`, :class:`PlantParams`, ...) with each fixed axis (a single
    value, as ``plan_from_text`` makes of ``"5"``) replaced by its number; an axis of several
    values or a distribution is a ``ValueError``."""
    def one(x):
        if not hasattr(x, "points"):
            return x
        if not x.fixed:
            raise ValueError(f"tracking at a point needs one value per input, not {x.text()!r}")
        return float(x.points()[0])
    return jax.tree_util.tree_map(one, tree, is_leaf=lambda x: hasattr(x, "points"))


def _gains(ctrl: Controller, gains) -> tuple[str, dict]:
    """(the gains' name for ``run_cases``, its extra gains): a built-in set's name, a gains
    file's path or the controller's gains themselves."""
    if isinstance(gains, (str, pathlib.Path)):
        if pathlib.Path(gains).is_file():
            name, g = read_gains(gains, ctrl)
            return name, {(ctrl.name, name): g}
        return str(gains), {}
    return "given", {(ctrl.name, "given"): gains}


def envelope_runs(controller: str | Controller, gains: Any = "paper", hardware: Hardware = HARDWARE_ENVELOPE,
                  *, realisations: int = 4, seed: int = 0, sim: SimOptions | None = None,
                  plant_params: PlantParams | None = None, model: PlantParams | None = None):
    """The runs :func:`envelope_tracking` summarises, one row a run (realisation-major: the four
    cases of realisation 0, then of 1, ...), with every metric column (peak torque, chattering,
    the share of periods at the torque limit, ...); the arguments are its."""
    ctrl = resolve_controller(controller)
    R = validate.integer("realisations", realisations, minimum=1)
    seed = validate.integer("seed", seed, minimum=0)
    sim = SimOptions() if sim is None else sim
    name, extra = _gains(ctrl, gains)
    n = len(TRACKING_CASES)
    keys = np.concatenate([noise_keys(seed + r, np.arange(n)) for r in range(R)])
    df, _ = run_cases([(ctrl, name)], TRACKING_CASES * R, sim=sim, record_every=0,
                      scenario=Scenario(hardware=hardware), extra_gains=extra, plant_params=plant_params,
                      model=model, noise=keys)
    return df


def envelope_tracking(controller: str | Controller, gains: Any = "paper", hardware: Hardware = HARDWARE_ENVELOPE,
                      *, realisations: int = 4, seed: int = 0, sim: SimOptions | None = None,
                      plant_params: PlantParams | None = None,
                      model: PlantParams | None = None) -> EnvelopeTracking:
    """The RMS tracking error of the paper's cases 1-4 under ``hardware`` (module docstring:
    the seed rule, falls). ``gains``: a built-in set's name (LQR's ``nominal``, ``scheduled``
    included), a gains file or the controller's gains; ``sim``: the horizon (default
    ``SimOptions()``: T = 150 s, dt = 1 ms, float64); ``plant_params``: the true plants' values
    other than the cases' body mass; ``model``: the controllers' nominal model. One batch of
    ``4 R`` simulations (:func:`envelope_runs` gives its rows)."""
    t0 = time.perf_counter()
    sim = SimOptions() if sim is None else sim
    df = envelope_runs(controller, gains, hardware, realisations=realisations, seed=seed, sim=sim,
                       plant_params=plant_params, model=model)
    R, n = validate.integer("realisations", realisations, minimum=1), len(TRACKING_CASES)
    seed = validate.integer("seed", seed, minimum=0)
    rms = df["rms_tracking_error_m"].to_numpy(np.float64).reshape(R, n)
    fell = df["fell"].to_numpy(bool).reshape(R, n).any(axis=0)
    means = rms.mean(axis=0)
    standing = means[~fell]
    return EnvelopeTracking(
        cases=tuple(c.number for c in TRACKING_CASES), mean_rms_m=tuple(float(x) for x in means),
        max_rms_m=tuple(float(x) for x in rms.max(axis=0)), fell=tuple(bool(f) for f in fell),
        mean_m=float(standing.mean()) if standing.size else None, realisations=R, seed=seed,
        T=float(sim.T), simulations=R * n, wall_s=time.perf_counter() - t0)
