"""The typed options of a tuning and its plan (:func:`plan_tuning`).

::

    import optax
    import twsbr_jax as tj
    from twsbr_jax.study.axes import Uniform

    space = tj.Space(plant=tj.PlantParams(Mp=Uniform(3.0, 50.0)))
    plan = tj.plan_tuning(tj.SMC, space, gains=tj.Tunable(fields=("c", "eta")),
                          optimizer=tj.Adam(lr=0.1), steps=50, objective=tj.Objective("cvar", 0.2),
                          evaluation=tj.Evaluation(samples=64), sim=tj.SimOptions(T=20.0),
                          samples=32, seed=0)
    result = tj.tune(plan, out="tuned/")                      # a TuneResult
    best = tj.tune_multistart(plan, seeds=4)                  # K tunings, the best on held-out plants

``optimizer`` is :class:`Adam` (the default: clipped Adam, recorded with its settings in the
outputs) or any ``optax.GradientTransformation`` (recorded as such). The training plants are the
space's samples (its axes as a sweep's, drawn by the tuning's own sampling, ``samples.py``); a
tuning's space has no gain axes: the gains are what it tunes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

from twsbr_jax.analysis.search import Search
from twsbr_jax.control import Controller
from twsbr_jax.core import validate
from twsbr_jax.model.params import PlantParams
from twsbr_jax.sim.requirements import parse_requirements
from twsbr_jax.study.axes import Uniform
from twsbr_jax.study.plan import SimOptions, Space
from twsbr_jax.tuning.cost import CostWeights

if TYPE_CHECKING:
    import optax

GRAD_MODES = ("forward", "reverse")
SCHEDULES = ("constant", "cosine")
#: Starting gains when none are given: Table 2's, except the PID's, which do not stabilise
#: the loop (docs/model-choices.md), so the ``search`` set.
DEFAULT_INITIAL: dict[str | None, str] = {"pid": "search", "lqr-design": "nominal"}
#: The training distribution when no space is given: Mp ~ U(3, 50) kg.
DEFAULT_SPACE = Space(plant=PlantParams(Mp=Uniform(3.0, 50.0)))


@dataclasses.dataclass(frozen=True)
class Tunable:
    """Which gains are tuned and from where: ``initial`` a gain-set name, a gains file or a gains
    pytree of the controller's type (default Table 2's, the ``search`` set for the PID);
    ``fields`` the gain fields tuned (default ``c, eta`` for the SMC, ``kp, ki, kd`` for the PID,
    every field for a user's controller)."""

    initial: Any = None
    fields: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        f = self.fields
        if isinstance(f, str):
            f = [x.strip() for x in f.split(",")]
        if f is not None:
            object.__setattr__(self, "fields", tuple(x for x in f if x))


@dataclasses.dataclass(frozen=True)
class Adam:
    """``optax.chain(clip_by_global_norm(clip), adam(lr))``, the rate held (``"constant"``) or
    decayed by a cosine to ``lr / 100`` over the steps (``"cosine"``)."""

    lr: float = 0.1
    schedule: str = "constant"
    clip: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "lr", validate.positive("lr", self.lr))
        object.__setattr__(self, "clip", validate.positive("clip", self.clip))
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {', '.join(SCHEDULES)}, got {self.schedule!r}")

    def transform(self, steps: int) -> optax.GradientTransformation:
        import optax

        rate = self.lr if self.schedule == "constant" else optax.cosine_decay_schedule(self.lr, steps, alpha=0.01)
        return optax.chain(optax.clip_by_global_norm(self.clip), optax.adam(rate))


@dataclasses.dataclass(frozen=True)
class Objective:
    """The batch loss: the ``"mean"`` of the per-sample costs, or their ``"cvar"`` at ``alpha``
    (the mean of the worst ``alpha`` share); ``weights`` of the per-sample cost (``cost.py``)."""

    statistic: str = "mean"
    alpha: float = 1.0
    weights: CostWeights = CostWeights()

    def __post_init__(self) -> None:
        if self.statistic == "mean":
            object.__setattr__(self, "alpha", 1.0)
        elif self.statistic == "cvar":
            a = float(self.alpha)
            if not (math.isfinite(a) and 0.0 < a <= 1.0):
                raise ValueError(f"objective: cvar's alpha must be a number in (0, 1], got {self.alpha!r}")
            object.__setattr__(self, "alpha", a)
        else:
            raise ValueError(f"objective must be 'mean' or 'cvar', got {self.statistic!r}")
        if not isinstance(self.weights, CostWeights):
            raise ValueError("objective: weights must be a CostWeights")

    @property
    def pair(self) -> tuple[str, float]:
        return self.statistic, self.alpha


#: The search a robust tuning runs after each round when none is given: a small CEM.
ROBUST_SEARCH = Search(method="cem", budget=256, population=32)


@dataclasses.dataclass(frozen=True)
class Robust:
    """A robust tuning (docs/robust-tuning.md): the tracking cost on the tuning's own plants,
    subject to ``requirements`` holding on every point of the uncertainty ``box`` (a
    :class:`~twsbr_jax.Space` whose axes are ranges, as :func:`~twsbr_jax.worst_case` searches
    them; the body mass one of them). ``mass``: ``M``, the box's ``Mp`` axis cut to ``[lo, M]``
    ("every mass up to M"; ``M`` must lie in the axis). The constraint enters by an exact
    penalty on the smooth robustness (``temperature``) of a scenario set that grows by search:
    ``rounds`` rounds of ``round_steps`` optimiser steps, after each the ``search`` at the
    current gains, its ``top`` worst points (each on ``realisations`` noise realisations)
    joining the set; the loop stops when the search finds no violation and nothing worse than
    the set's worst by ``tolerance``. ``penalty`` weighs ``softplus((margin - r) / tau) tau``
    of the set's soft worst robustness ``r``, multiplied by ``growth`` after a round whose set
    is still violated. ``truncation``: > 0, the set's gradient by truncated backpropagation over
    windows of this many seconds (not the exact gradient; for loops whose sensitivity blows up,
    docs/robust-tuning.md); 0, the exact gradient. ``fall_slope``: a fallen set point's smooth
    no-fall value also falls with the share of the horizon it lost (``sim/requirements.py``),
    so the penalty keeps a slope past the fall (without it a fallen point's value is about
    zero whatever the gains)."""

    box: Space
    objective: Objective = Objective()  # the tracking part: its statistic and weights
    requirements: tuple[str, ...] = ("no-fall",)
    mass: float | None = None
    rounds: int = 6
    round_steps: int = 15
    search: Search = ROBUST_SEARCH
    top: int = 2
    realisations: int = 1
    tolerance: float = 0.01
    penalty: float = 10.0
    margin: float = 0.02
    temperature: float = 0.01
    growth: float = 2.0
    truncation: float = 0.0
    fall_slope: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.box, Space):
            raise ValueError(f"robust: the box must be a twsbr_jax.Space, got {type(self.box).__name__}")
        reqs = (self.requirements,) if isinstance(self.requirements, str) else tuple(self.requirements)
        object.__setattr__(self, "requirements", tuple(str(r).strip() for r in reqs) or ("no-fall",))
        parse_requirements(self.requirements)
        if not isinstance(self.objective, Objective):
            raise ValueError("robust: objective must be a twsbr_jax.Objective (the tracking part)")
        if not isinstance(self.search, Search):
            raise ValueError("robust: search must be a twsbr_jax.Search")
        if self.mass is not None:
            object.__setattr__(self, "mass", validate.positive("mass", self.mass))
        for name in ("rounds", "round_steps", "top", "realisations"):
            object.__setattr__(self, name, validate.count(name, getattr(self, name)))
        for name in ("tolerance", "margin"):
            object.__setattr__(self, name, validate.non_negative(name, getattr(self, name)))
        for name in ("penalty", "temperature"):
            object.__setattr__(self, name, validate.positive(name, getattr(self, name)))
        object.__setattr__(self, "growth", validate.positive("growth", self.growth))
        object.__setattr__(self, "truncation", validate.non_negative("truncation", self.truncation))
        object.__setattr__(self, "fall_slope", bool(self.fall_slope))
        if self.growth < 1:
            raise ValueError(f"growth must be at least 1, got {self.growth!r}")

    def to_dict(self) -> dict:
        """The settings as JSON-able data (the box as :meth:`Space.to_dict` writes it)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name not in ("box", "search", "objective")
             and not (f.name in ("truncation", "fall_slope") and not getattr(self, f.name))}
        return dict(d, requirements=list(self.requirements), box=self.box.to_dict(),
                    search=dataclasses.asdict(self.search),
                    objective=dict(pair=list(self.objective.pair), weights=self.objective.weights._asdict()))


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """The held-out evaluation: ``samples`` fresh plants (default: the tuning's), drawn from
    ``seed`` (default: the training seed + 1, or + K for K tunings), at horizon ``T`` (default the
    tuning's); and the paper's five cases."""

    samples: int | None = None
    seed: int | None = None
    T: float | None = None

    def __post_init__(self) -> None:
        if self.samples is not None:
            object.__setattr__(self, "samples", validate.count("eval_samples", self.samples))
        if self.seed is not None:
            object.__setattr__(self, "seed", validate.integer("eval_seed", self.seed, minimum=0))
        if self.T is not None:
            object.__setattr__(self, "T", validate.positive("eval_T", self.T))


@dataclasses.dataclass(frozen=True)
class Gradient:
    """``mode``: forward (``jacfwd``: fastest for a few gains) or reverse (``value_and_grad``,
    the carries rematerialised in blocks of ``checkpoint_every`` steps; default ~sqrt(n))."""

    mode: str = "forward"
    checkpoint_every: int | None = None

    def __post_init__(self) -> None:
        if self.mode not in GRAD_MODES:
            raise ValueError(f"grad must be forward or reverse, got {self.mode!r}")
        if self.checkpoint_every is not None:
            object.__setattr__(self, "checkpoint_every",
                               validate.integer("checkpoint_every", self.checkpoint_every, minimum=0))


@dataclasses.dataclass(frozen=True, eq=False)
class TunePlan:
    """Everything a tuning computes, checked (:func:`plan_tuning`)."""

    controller: Controller
    space: Space
    initial_name: str
    initial: Any  # the starting gains
    fields: tuple[str, ...]
    model: PlantParams
    optimizer: Adam | optax.GradientTransformation
    steps: int
    objective: Objective
    evaluation: Evaluation | None
    sim: SimOptions
    gradient: Gradient
    samples: int
    seed: int
    robust: Robust | None = None  # a robust tuning (:class:`Robust`), else a mean or CVaR one
