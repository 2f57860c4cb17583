"""The typed library API of sweeps: a sample space made of the model's own pytrees, simulation
and execution options, and one plan that says everything a sweep computes.

::

    import twsbr_jax as tj
    from twsbr_jax.study.axes import Grid, Uniform, Values

    space = tj.Space(
        plant=tj.PlantParams(Mp=Grid(2.0, 10.0, 5), R=Uniform(0.09, 0.11)),
        scenario=tj.Scenario(disturbance=Values(0.0, 0.5)),
        hardware=tj.Hardware(torque_limit=5.0, noise=tj.Channels(theta=1e-3)),
        gains={"k_scale": Grid(0.5, 1.5, 3)},
    )
    plan = tj.plan_sweep(tj.LQR, space, gains="paper", samples=2, seed=0,
                         sim=tj.SimOptions(T=20.0))
    df = tj.sweep(plan)                                   # a pandas.DataFrame
    assert tj.SweepPlan.from_json(plan.to_json()) == plan

**Which leaves become columns.** Every leaf of the space is a number or an axis
(:mod:`twsbr_jax.study.axes`). The body mass (``Mp_kg``) and the disturbance amplitude
(``disturbance_Nm``) are always columns. Any other leaf that is an axis, or a number other than
its type's default, is a column of the result under its usual name (``R_m``, ``torque_limit_Nm``,
``noise_theta_rad``, ``bias_theta_rad``, ``theta0_rad``, ``ref_A_m``, the gain names ``c1``,
``k_scale``, ...), exactly as the command line's flags make them. The pulse's
``disturbance_start`` and ``disturbance_duration`` are columns (``disturbance_start_s``,
``disturbance_duration_s``) only where they are axes (a number there is no column). Leaves
without a column (``theta_fall``, ``divergence_bound``, the kinematic gains, the points of a
waypoint path, ``noise_key``) may be set to a number but not swept: an axis there is refused.
``scenario.disturbance_signal`` takes a :class:`~twsbr_jax.study.signals.SignalAxis`: each of its
coordinates a column (``ud1_Nm``, ...; docs/model.md §5.1).

**Samples.** The grid points of the deterministic axes form a product; when any axis is random,
or a sensor is noisy, each grid point is repeated ``samples`` times and every repetition is its own
draw (and noise realisation). A random axis's draw is a function of the seed, the axis's column and
the sample index (:func:`twsbr_jax.study.axes.draw`).

A plan serialises to JSON (:meth:`SweepPlan.to_json`) and back: a built-in controller by name,
a user's own by its name only, to be passed back to :meth:`SweepPlan.from_json`. The provenance of
every sweep output records its plan, from which ``twsbr replay`` recomputes a sample.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from typing import Any, NamedTuple, cast

import numpy as np

from twsbr_jax.control import Controller, builtin_name, get_controller
from twsbr_jax.control.gainsets import gains_to_dict, gains_with
from twsbr_jax.core import validate
from twsbr_jax.core.types import Executor, Leaf
from twsbr_jax.model import reference
from twsbr_jax.model.hardware import CHANNELS, Channels, Hardware
from twsbr_jax.model.kinematic import KinematicGains
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.plant import check_plant
from twsbr_jax.sim.rollout import Scenario
from twsbr_jax.sim.slots import Slots
from twsbr_jax.study.axes import AxisLike, axis_from_json, is_axis
from twsbr_jax.study.signals import SignalAxis, signal_from_json

__all__ = ["Space", "SimOptions", "Execution", "SweepPlan"]

#: JSON layout of a plan.
FORMAT = 1
#: The scenario's leaves that have a result column (and may be swept).
SCENARIO_AXES = ("disturbance", "theta0", "heading0", "offset_x", "offset_y")
#: The paper's pulse's timing: a column only where given as an axis (a number: none, as before).
PULSE_AXES = ("disturbance_start", "disturbance_duration")
#: The hardware's scalar leaves that have a result column.
HARDWARE_AXES = ("torque_limit", "slew_limit", "motor_tau", "delay_steps")
#: The built-in paths' fields that have a result column.
_NO_COLUMN = {"theta_fall", "divergence_bound", "kinematic", "noise_key"}


def differs(value, default) -> bool:
    """A leaf given: an axis, or a number other than the default."""
    if is_axis(value):
        return True
    try:
        return bool(np.any(np.asarray(value) != np.asarray(default)))
    except (TypeError, ValueError):
        return True


def _check_leaf(path: str, value, *, sweepable: bool) -> None:
    if is_axis(value):
        if not sweepable:
            raise ValueError(f"{path}: an axis is given where the result has no column; this leaf "
                             "can be set to one value but not swept")
        return
    if isinstance(value, (bool, str)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{path}: expected a number or an axis (twsbr_jax.study.axes), got {value!r}")
    if math.isnan(float(value)):
        raise ValueError(f"{path}: NaN is not a value")


def _check_tree(prefix: str, tree, sweepable) -> None:
    for field, value in tree._asdict().items():
        _check_leaf(f"{prefix}.{field}", value, sweepable=sweepable(field))


def _is_path(x) -> bool:
    return hasattr(x, "_fields")


@dataclasses.dataclass(frozen=True, eq=False)
class Space:
    """The samples of a sweep: the plant, the scenario (its hardware given here or on its own)
    and the gains, each leaf a number or an axis (module docstring). ``gains`` maps a gain name
    (``c1``, ``eta2``, ``kp3``, LQR's ``k_scale``: the controller's fields) to a number or an axis.
    Checked when built; the gain names are checked against the controller by :func:`plan_sweep`.
    """

    plant: PlantParams[Leaf] = PlantParams()
    scenario: Scenario[Leaf] = Scenario()
    hardware: Hardware[Leaf] | None = None
    gains: Mapping[str, AxisLike] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.plant, PlantParams):
            raise ValueError(f"Space: plant must be a PlantParams, got {type(self.plant).__name__}")
        if not isinstance(self.scenario, Scenario):
            raise ValueError(f"Space: scenario must be a Scenario, got {type(self.scenario).__name__}")
        if self.hardware is not None:
            if not isinstance(self.hardware, Hardware):
                raise ValueError(f"Space: hardware must be a Hardware, got {type(self.hardware).__name__}")
            if _hardware_given(self.scenario.hardware):
                raise ValueError("Space: the hardware is given twice (Space.hardware and "
                                 "Space.scenario.hardware); give it in one place")
        if not isinstance(self.gains, Mapping):
            raise ValueError("Space: gains must map gain names to numbers or axes")
        object.__setattr__(self, "gains", dict(self.gains))
        _check_tree("plant", self.plant, lambda f: True)
        scen = self.scenario
        # the leaves alone: each subtree replaced by a number (checked on its own below)
        sig = scen.disturbance_signal
        if sig is not None and not isinstance(sig, SignalAxis):
            raise ValueError("scenario.disturbance_signal: a sweep's signal is a tj.SignalAxis (its "
                             f"points axes, one column each), got {type(sig).__name__}; simulate and "
                             "simulate_batch take a DisturbanceSignal")
        _check_tree("scenario", cast(Any, scen)._replace(trajectory=0.0, kinematic=0.0, hardware=0.0,
                                                         disturbance_signal=0.0),
                    lambda f: f in SCENARIO_AXES or f in PULSE_AXES)
        _check_tree("scenario.kinematic", scen.kinematic, lambda f: False)
        traj = scen.trajectory
        if not _is_path(traj):
            raise ValueError(f"scenario.trajectory: expected a path of twsbr_jax.model.reference, got {traj!r}")
        if "t" not in traj._fields:  # a waypoint path's arrays are not leaves to sweep
            _check_tree("scenario.trajectory", traj, lambda f: True)
        hw = self.hardware_
        _check_tree("hardware", cast(Any, hw)._replace(noise=0.0, bias=0.0, quantum=0.0, noise_key=0.0),
                    lambda f: f in HARDWARE_AXES)
        for group in ("noise", "bias", "quantum"):
            _check_tree(f"hardware.{group}", getattr(hw, group), lambda f: True)
        if is_axis(hw.noise_key) or differs(hw.noise_key, Hardware().noise_key):
            raise ValueError("hardware.noise_key: each sample's noise key comes from the seed and "
                             "the sample index; it cannot be set or swept")
        for name, value in self.gains.items():
            _check_leaf(f"gains[{name!r}]", value, sweepable=True)

    @property
    def hardware_(self) -> Hardware[Leaf]:
        """The scenario's hardware, wherever it was given."""
        return self.hardware if self.hardware is not None else self.scenario.hardware

    def to_dict(self) -> dict:
        return {"plant": _encode(self.plant), "scenario": _encode(self.scenario),
                "hardware": None if self.hardware is None else _encode(self.hardware),
                "gains": {k: _encode(v) for k, v in self.gains.items()}}

    @classmethod
    def from_dict(cls, d: Mapping) -> Space:
        return cls(plant=_decode(d["plant"], PlantParams()),
                   scenario=_decode(d["scenario"], Scenario()),
                   hardware=None if d.get("hardware") is None else _decode(d["hardware"], Hardware()),
                   gains={k: _decode(v, 0.0) for k, v in d.get("gains", {}).items()})

    def __eq__(self, other) -> bool:
        return isinstance(other, Space) and _canonical(self.to_dict()) == _canonical(other.to_dict())

    def __hash__(self) -> int:
        return hash(_canonical(self.to_dict()))


def _hardware_given(hw: Hardware) -> bool:
    default = Hardware()
    return any(differs(getattr(hw, f), getattr(default, f)) for f in Hardware._fields
               if f not in ("noise", "bias", "quantum")) or any(
        differs(getattr(getattr(hw, g), ch), 0.0) for g in ("noise", "bias", "quantum") for ch in CHANNELS)


@dataclasses.dataclass(frozen=True)
class SimOptions:
    """What a simulation is: horizon ``T`` [s], period ``dt`` [s], ``dtype`` (``"float64"`` or
    ``"float32"``) and ``plant`` (``"paper"``, eqs. 4-7, or ``"nonlinear"``). Checked when built;
    numbers may be given as their text."""

    T: float = 150.0
    dt: float = 1e-3
    dtype: str = "float64"
    plant: str = "paper"

    def __post_init__(self) -> None:
        T, dt = validate.horizon(self.T, self.dt)
        dtype = self.dtype if isinstance(self.dtype, str) else validate.dtype_name(validate.dtype(self.dtype))
        if dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype!r}")
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "dtype", dtype)
        object.__setattr__(self, "plant", check_plant(self.plant))


@dataclasses.dataclass(frozen=True)
class Execution:
    """How a sweep runs, not what it computes: ``chunk`` samples per compiled chunk, ``devices``
    local devices to shard each chunk over (default all; on an executor, per worker),
    ``executor`` anything with ``submit(fn, *args) -> Future`` (a Dask
    ``client.get_executor()``, a ``concurrent.futures`` pool: each chunk one task), at most
    ``max_in_flight`` chunks at once (default twice the workers' threads); ``slots`` the lanes per
    device and the steps between refills of the simulation (:class:`~twsbr_jax.sim.slots.Slots`: a
    fallen sample's lane takes the next sample; a sample's result does not depend on any of
    these). Checked when built."""

    chunk: int = 1024
    devices: int | None = None
    executor: Executor | None = None
    max_in_flight: int | None = None
    slots: Slots = Slots()

    def __post_init__(self) -> None:
        object.__setattr__(self, "chunk", validate.count("chunk", self.chunk))
        if not isinstance(self.slots, Slots):
            raise ValueError(f"slots must be a twsbr_jax.Slots, got {type(self.slots).__name__}")
        object.__setattr__(self, "slots", Slots(validate.count("slots", self.slots.slots),
                                                validate.count("block", self.slots.block)))
        if self.devices is not None:
            object.__setattr__(self, "devices", validate.count("devices", self.devices))
        if self.max_in_flight is not None:
            object.__setattr__(self, "max_in_flight", validate.count("max_in_flight", self.max_in_flight))


def check_samples(samples) -> int:
    """A plan's Monte-Carlo ``samples`` per grid point (a positive integer, or its text)."""
    return validate.count("samples", samples)


def check_seed(seed) -> int:
    """A plan's ``seed`` (an integer >= 0, or its text)."""
    return validate.integer("seed", seed, minimum=0)


class GainSet(NamedTuple):
    """A plan's gains: a named set (``values`` None: ``paper``, ``search``, LQR's ``nominal`` or
    ``scheduled``, designed when the sweep runs) or given values under a name."""

    name: str
    values: Any = None


@dataclasses.dataclass(frozen=True, eq=False)
class SweepPlan:
    """Everything a sweep computes (not how it runs: :class:`Execution`). Built by
    :func:`~twsbr_jax.plan_sweep`; equal plans compute the same rows."""

    controller: Controller
    space: Space
    gains: GainSet
    model: PlantParams
    samples: int
    seed: int
    sim: SimOptions
    requirements: tuple[str, ...] = ()  # requirement texts (twsbr_jax.sim.requirements): robustness columns
    metrics: tuple[str, ...] | None = None  # the metric columns kept (None: all; ``fell`` always)
    linear: bool = True  # the linear-stability columns (twsbr_jax.control.linear)
    #: the plan lowered (:class:`~twsbr_jax.study.lowering.LoweredPlan`): set once, by
    #: :func:`~twsbr_jax.plan_sweep` or on the first :func:`~twsbr_jax.study.lowering.parse_plan`;
    #: not a part of the plan (not compared, not serialised, not copied by ``dataclasses.replace``)
    lowered: Any = dataclasses.field(default=None, init=False, repr=False, compare=False)

    def keep_lowered(self, lowered) -> None:
        """Keep the plan's lowered form (once: a plan is lowered at most once)."""
        if self.lowered is not None:
            raise ValueError("this plan is lowered already")
        object.__setattr__(self, "lowered", lowered)

    def to_dict(self) -> dict:
        name = builtin_name(self.controller)
        d = {
            "format": FORMAT,
            "controller": name if name is not None else self.controller.name,
            "builtin": name is not None,
            "gains": {"name": self.gains.name,
                      "values": None if self.gains.values is None else gains_to_dict(self.gains.values)},
            "space": self.space.to_dict(), "model": _encode(self.model),
            "samples": self.samples, "seed": self.seed, "sim": dataclasses.asdict(self.sim),
        }
        if self.requirements:  # only where given: a plan without records what it did before
            d["requirements"] = list(self.requirements)
        if self.metrics is not None:
            d["metrics"] = list(self.metrics)
        if not self.linear:
            d["linear"] = False
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, allow_nan=False)

    @classmethod
    def from_dict(cls, d: Mapping, controller: Controller | None = None) -> SweepPlan:
        """The plan of :meth:`to_dict`. A user's own controller is recorded by name only: pass it
        back as ``controller``."""
        if d.get("format") != FORMAT:
            raise ValueError(f"a sweep plan of format {d.get('format')!r}; this twsbr reads {FORMAT}")
        if controller is None:
            if not d.get("builtin", False):
                raise ValueError(f"the plan ran a user's own Controller object ({d['controller']!r}), "
                                 "which cannot be rebuilt from a file: pass it as controller=")
            controller = get_controller(d["controller"])
        g = d["gains"]
        values = None if g["values"] is None else gains_with(controller, g["values"], source="plan")
        return cls(controller=controller, space=Space.from_dict(d["space"]),
                   gains=GainSet(g["name"], values), model=_decode(d["model"], PlantParams()),
                   samples=int(d["samples"]), seed=int(d["seed"]), sim=SimOptions(**d["sim"]),
                   requirements=tuple(d.get("requirements", ())),
                   metrics=None if d.get("metrics") is None else tuple(d["metrics"]),
                   linear=bool(d.get("linear", True)))

    @classmethod
    def from_json(cls, text: str, controller: Controller | None = None) -> SweepPlan:
        return cls.from_dict(json.loads(text), controller)

    def __eq__(self, other) -> bool:
        if not isinstance(other, SweepPlan):
            return NotImplemented
        return self.controller is other.controller and self.to_json() == other.to_json()

    def __hash__(self) -> int:
        return hash(self.to_json())


# -- JSON of the pytrees, their leaves numbers or axes ----------------------------------------


def _encode(x):
    if is_axis(x) or isinstance(x, SignalAxis):
        return x.to_json()
    if _is_path(x):
        # a scenario without a disturbance signal encodes as it did before signals existed
        d = {k: _encode(v) for k, v in x._asdict().items() if not (k == "disturbance_signal" and v is None)}
        if type(x).__module__.endswith("reference"):
            d = {"type": type(x).__name__, **d}
        return d
    if isinstance(x, (np.ndarray,)) or hasattr(x, "__array__"):
        a = np.asarray(x)
        return a.tolist() if a.dtype.kind in "iu" else [_number(v) for v in a.ravel()] if a.ndim == 1 \
            else [_encode(r) for r in a]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    return _number(x)


def _number(v):
    v = float(v)
    return v if math.isfinite(v) else repr(v)


def _decode(d, template):
    if isinstance(d, dict) and "axis" in d:
        return axis_from_json(d)
    if isinstance(d, dict) and "signal" in d:
        return signal_from_json(d)
    if isinstance(d, dict) and "type" in d:
        cls = getattr(reference, d["type"], None)
        if cls is None or not _is_path(cls):
            raise ValueError(f"unknown reference path {d['type']!r}")
        fields = {k: v for k, v in d.items() if k != "type"}
        if "t" in cls._fields:
            return cls(**{k: np.asarray(_floats(v), np.float64) for k, v in fields.items()})
        return cls(**{k: _decode(v, getattr(cls(), k)) for k, v in fields.items()})
    if _is_path(template) and isinstance(d, dict):
        return type(template)(**{k: _decode(v, getattr(template, k)) for k, v in d.items()})
    if isinstance(template, np.ndarray):
        return np.asarray(d, template.dtype)
    if isinstance(d, str):
        return float(d)
    return d


def _floats(v):
    if isinstance(v, list):
        return [_floats(x) for x in v]
    return float(v)


def _canonical(d) -> str:
    return json.dumps(d, sort_keys=True, allow_nan=False)


#: Re-exported for the typed space's users.
__all__ += ["Channels", "Hardware", "KinematicGains", "GainSet"]
