"""Worst cases and robustness margins: search a sweep's box for the candidate that violates its
requirements most (docs/model.md §13), and the largest scale of the box that still meets them.

**The box** is made of a :class:`~twsbr_jax.SweepPlan`'s axes: a grid or uniform axis spans
``[lo, hi]``, a log-uniform one the same in log space, a normal one ``mean ± 3 std``, a
truncated normal its truncation clipped to ``mean ± 3 std`` (where the two do not overlap, its
0.135 % to 99.865 % quantiles), a log-normal one those quantiles, ``median * exp(±3 sigma)``, in
log space; a ``Values`` axis of several values and an integer axis (``delay_steps``) are sets of values;
fixed values stay fixed. Every candidate is a point of the box in unit coordinates ``[0, 1]^d``.

**Noise**: a candidate's sensor-noise realisation is that of sample index 0 of the plan's seed
(the worst point's one-row sweep draws the same). With ``realisations = K`` and a ``quantile``
``q`` each candidate is run on ``K`` realisations and valued by the ``q``-quantile of its
robustness (a chance-constrained requirement). The spread over ``spread`` realisations at the
worst point is reported.

**Methods** (one batched program per generation, whatever its candidates; nothing recompiles
between generations):

* ``random``: uniform draws (log-uniform on log axes), ``population`` at a time;
* ``cem``: the cross-entropy method, a Gaussian in unit coordinates (clipped) refitted to the
  best tenth of each generation; the first generation is the box's corners, its centre and
  uniform draws;
* ``gradient``: multi-start projected Adam in unit coordinates with exact reverse-mode gradients
  of the smooth robustness through the closed loop (``temperature``; the scan with checkpointed
  blocks); the starts are the best of a first generation as ``cem``'s; set-valued axes are
  held at each start's values, which enumerate the sets' product where it fits;
* ``auto``: ``gradient`` where some axis is continuous and no quantile is asked, else ``cem``.

**Budget** counts forward simulations of one candidate (one realisation); a gradient step of
``n`` starts costs ``n`` (its backward passes are counted apart).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.core import validate
from twsbr_jax.model.hardware import delay_capacity
from twsbr_jax.sim.requirements import Requirements, parse_requirements
from twsbr_jax.sim.rollout import rollout, sample_axes
from twsbr_jax.sim.sharding import SAMPLE, SHARED, local_devices, sample_specs
from twsbr_jax.study.axes import Grid, LogNormal, LogUniform, Normal, TruncNormal, Uniform, Values
from twsbr_jax.study.batch import chunk_inputs, run_chunk
from twsbr_jax.study.plan import Space, SweepPlan
from twsbr_jax.study.sweep import parse_plan, prepare, sweep

METHODS = ("auto", "gradient", "cem", "random")


@dataclasses.dataclass(frozen=True)
class Search:
    """How a worst case is searched (module docstring). Checked when built."""

    method: str = "auto"
    budget: int = 1500  # forward simulations of one candidate
    population: int = 64  # candidates per generation (gradient: starts)
    temperature: float = 0.01  # of the smooth robustness the gradient follows
    lr: float = 0.05  # Adam's step in unit coordinates
    realisations: int = 1  # noise realisations per candidate
    quantile: float | None = None  # with realisations > 1: the chance-constrained value
    spread: int = 16  # realisations at the worst point (with sensor noise)
    seed: int = 0  # of the search's own draws
    stop_at_violation: bool = False
    checkpoint: int = 500  # steps per rematerialised block of the gradient

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        object.__setattr__(self, "budget", validate.count("budget", self.budget))
        object.__setattr__(self, "population", validate.count("population", self.population))
        object.__setattr__(self, "realisations", validate.count("realisations", self.realisations))
        object.__setattr__(self, "spread", validate.count("spread", self.spread))
        object.__setattr__(self, "seed", validate.integer("seed", self.seed, minimum=0))
        object.__setattr__(self, "checkpoint", validate.count("checkpoint", self.checkpoint))
        object.__setattr__(self, "temperature", validate.positive("temperature", self.temperature))
        object.__setattr__(self, "lr", validate.positive("lr", self.lr))
        if self.quantile is not None:
            q = validate.finite("quantile", self.quantile)
            if not 0.0 <= q <= 1.0:
                raise ValueError(f"quantile must be in [0, 1], got {self.quantile!r}")
            object.__setattr__(self, "quantile", q)


class Dim(NamedTuple):
    """One searched axis: ``kind`` ``lin``, ``log`` or ``set`` (``values``)."""

    column: str
    kind: str
    lo: float
    hi: float
    values: tuple = ()
    lower: float = -math.inf  # the physical domain: value > lower (strict) or >= lower
    strict: bool = False
    integer: bool = False

    def to_values(self, u, xp=np):
        if self.kind == "set":
            v = np.asarray(self.values, float)
            i = np.clip(np.floor(np.asarray(u) * len(v)), 0, len(v) - 1).astype(int)
            return v[i]
        if self.kind == "log":
            return xp.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)

    def centre(self) -> float:
        if self.kind == "log":
            return math.sqrt(self.lo * self.hi)
        if self.kind == "set":
            return 0.5 * (min(self.values) + max(self.values))
        return 0.5 * (self.lo + self.hi)

    def scaled(self, k: float) -> Dim:
        """The axis scaled by ``k`` about its centre, clipped to the physical domain."""
        c = self.centre()
        if self.kind == "log":
            lo, hi = c * (self.lo / c) ** k, c * (self.hi / c) ** k
            return self._replace(lo=self._clip(lo), hi=self._clip(hi))
        if self.kind == "set":
            vals = [self._clip(c + k * (v - c)) for v in self.values]
            if self.integer:
                vals = [float(round(v)) for v in vals]
            return self._replace(values=tuple(sorted(set(vals))))
        return self._replace(lo=self._clip(c - k * (c - self.lo)), hi=self._clip(c + k * (self.hi - c)))

    def _clip(self, x: float) -> float:
        if self.strict:
            return max(x, self.lower + 1e-9 * max(1.0, abs(self.lower)) if self.lower != 0 else 1e-9)
        return max(x, self.lower)

    def text(self) -> str:
        if self.kind == "set":
            return "{" + ", ".join(f"{v:g}" for v in self.values) + "}"
        return f"[{self.lo:g}, {self.hi:g}]" + (" (log)" if self.kind == "log" else "")


def box_of(plan) -> tuple[list[Dim], dict]:
    """The searched axes of ``plan`` and its fixed columns' values (``{column: value}``)."""
    p = parse_plan(plan)
    domain = {"Mp_kg": (0.0, True, False)}
    for spec, _ in p.axes:
        domain[spec.column] = (spec.lower, spec.strict, spec.integer)
    dims, fixed = [], {}
    for col, ax in p.columns.items():
        lower, strict, integer = domain.get(col, (-math.inf, False, False))
        kw: dict[str, Any] = dict(lower=lower, strict=strict, integer=integer)
        if ax.fixed:
            fixed[col] = float(ax.points()[0])
        elif isinstance(ax, Values) or (integer and isinstance(ax, Grid)):
            dims.append(Dim(col, "set", 0.0, 0.0, tuple(float(v) for v in np.unique(ax.points())), **kw))
        elif isinstance(ax, (Grid, Uniform)):
            dims.append(Dim(col, "lin", ax.lo, ax.hi, **kw))
        elif isinstance(ax, LogUniform):
            dims.append(Dim(col, "log", ax.lo, ax.hi, **kw))
        elif isinstance(ax, Normal):
            d = Dim(col, "lin", ax.mean - 3 * ax.std, ax.mean + 3 * ax.std, **kw)
            dims.append(d._replace(lo=d._clip(d.lo), hi=d._clip(d.hi)))
        elif isinstance(ax, TruncNormal):
            lo, hi = max(ax.lo, ax.mean - 3 * ax.std), min(ax.hi, ax.mean + 3 * ax.std)
            if not lo < hi:  # the truncation lies beyond 3 std of the mean
                lo, hi = ax.quantile(0.00135), ax.quantile(0.99865)
            d = Dim(col, "lin", lo, hi, **kw)
            dims.append(d._replace(lo=d._clip(d.lo), hi=d._clip(d.hi)))
        elif isinstance(ax, LogNormal):
            # the 0.135 % and 99.865 % quantiles (a normal's mean -/+ 3 std, in log space)
            dims.append(Dim(col, "log", ax.median * math.exp(-3 * ax.sigma),
                            ax.median * math.exp(3 * ax.sigma), **kw))
        else:  # pragma: no cover - every axis type is listed above
            raise ValueError(f"{col}: cannot search an axis {ax!r}")
    if not dims:
        raise ValueError("the box is empty: give at least one axis a range (a grid, a range or "
                         "several values) to search over")
    for d in dims:
        if d.kind != "set" and not d.lo < d.hi:
            raise ValueError(f"{d.column}: the box's range {d.text()} is empty or reversed")
    return dims, fixed


class Evaluator:
    """Forward evaluations of candidates on the sweep's slot program: one compiled program of
    ``population x realisations`` rows, reused by every generation."""

    def __init__(self, plan, reqs, dims, fixed, search: Search, devices=None):
        import jax.numpy as jnp

        self.prep = prep = prepare(plan)
        self.dims, self.fixed, self.search, self.reqs = dims, fixed, search, reqs
        self.devices = local_devices() if devices is None else devices
        delay = max([fixed.get("delay_steps", 0.0)] + [max(d.values) if d.kind == "set" else d.hi
                                                      for d in dims if d.column == "delay_steps"])
        cfg = prep.config._replace(requirements=reqs)
        if prep.config.hardware:
            cfg = cfg._replace(max_delay=delay_capacity(int(delay)))
        self.config = cfg
        self.columns = list(prep.rows(0, 1).columns)
        self.dtype = prep.dtype
        self.jnp = jnp
        self.simulations = 0
        self.backward = 0

    def rows(self, U: np.ndarray, sample: int | np.ndarray = 0) -> pd.DataFrame:
        n = len(U)
        data: dict[str, Any] = {}
        for c in self.columns:
            if c == "sample":
                data[c] = np.broadcast_to(np.asarray(sample), (n,))
            elif c == "seed":
                data[c] = self.prep.seed
            elif c == "controller":
                data[c] = self.prep.ctrl.name
            elif c == "gains":
                data[c] = self.prep.layout.gains
            elif c in self.fixed:
                data[c] = np.full(n, self.fixed[c])
        for j, d in enumerate(self.dims):
            data[d.column] = np.asarray(d.to_values(U[:, j]), float)
        return pd.DataFrame({c: data[c] for c in self.columns})

    def point(self, u: np.ndarray) -> dict:
        row = self.rows(u[None, :]).iloc[0]
        return {c: float(row[c]) for c in [d.column for d in self.dims]}

    def _run(self, rows: pd.DataFrame) -> pd.DataFrame:
        p = self.prep
        size = self.search.population * self.search.realisations
        out = []
        for i in range(0, len(rows), size):
            out.append(run_chunk(p.job._replace(config=self.config), rows.iloc[i:i + size], chunk=size,
                                 devices=self.devices, with_linear=False))
        return pd.concat(out, ignore_index=True)

    def evaluate(self, U: np.ndarray) -> np.ndarray:
        """Each candidate's value: its robustness on realisation 0, or the ``quantile`` over
        ``realisations`` (each counted as a simulation)."""
        K, q = self.search.realisations, self.search.quantile
        if K == 1 or q is None:
            df = self._run(self.rows(U))
            self.simulations += len(U)
            return df["robustness"].to_numpy()
        rows = pd.concat([self.rows(U, k) for k in range(K)], ignore_index=True)
        df = self._run(rows)
        self.simulations += len(rows)
        r = df["robustness"].to_numpy().reshape(K, len(U))
        return np.quantile(r, q, axis=0)

    def spread(self, u: np.ndarray) -> dict:
        K = self.search.spread
        rows = self.rows(np.repeat(u[None, :], K, axis=0), np.arange(K))
        r = self._run(rows)["robustness"].to_numpy()
        return dict(realisations=K, min=float(r.min()), q10=float(np.quantile(r, 0.1)),
                    median=float(np.median(r)), max=float(r.max()),
                    violated_share=float(np.mean(r < 0)))

    def bounds(self):
        """The continuous axes' ``(lo, hi)`` as the gradient program takes them (log axes'
        logarithms)."""
        lo = [math.log(d.lo) if d.kind == "log" else d.lo for d in self.dims if d.kind != "set"]
        hi = [math.log(d.hi) if d.kind == "log" else d.hi for d in self.dims if d.kind != "set"]
        return np.asarray(lo, float), np.asarray(hi, float)

    def gradient_program(self, n: int):
        """``f(U, sets, lo, hi) -> ((sum of smooth robustness, exact robustness), dU)`` for ``n``
        candidates in unit coordinates: ``jit(value_and_grad)`` through the scan, checkpointed.
        The continuous axes' bounds and the set axes' values are arguments, so one program
        serves every scaled box of a margin and every seed (cached per plan and box shape)."""
        import json

        key = (self.prep.ctrl, json.dumps(self.prep.fingerprint, sort_keys=True, default=str),
               tuple((d.column, d.kind) for d in self.dims), n,
               self.config, self.search.temperature, self.search.checkpoint, tuple(self.devices))
        if key not in _GRADIENT_PROGRAMS:
            _GRADIENT_PROGRAMS[key] = self._gradient_program(n)
        return _GRADIENT_PROGRAMS[key]

    def _gradient_program(self, n: int):
        import jax
        import jax.numpy as jnp

        p, s = self.prep, self.search
        cfg = self.config._replace(temperature=s.temperature, checkpoint_every=s.checkpoint)
        base = self.rows(np.full((n, len(self.dims)), 0.5))
        const = {c: base[c].to_numpy() for c in base.columns if c not in ("seed", "controller", "gains")}
        cont = [(j, d.column, d.kind) for j, d in enumerate(self.dims) if d.kind != "set"]

        def one(g, pp, m, sc):
            return rollout(p.ctrl, cfg, g, pp, m, sc)[0].robustness

        def sim(g, pp, m, sc):  # a waypoint path unbatched, whole on every device (is_shared)
            f = jax.vmap(one, in_axes=(0, 0, None, sample_axes(sc)))
            if len(self.devices) > 1:
                from jax.sharding import Mesh

                mesh = Mesh(np.asarray(self.devices), ("sample",))
                f = jax.shard_map(f, mesh=mesh, in_specs=(SAMPLE, SAMPLE, SHARED, sample_specs(sc)),
                                  out_specs=SAMPLE, check_vma=False)
            return f(g, pp, m, sc)

        def total(U, sets, lo, hi):
            cols = dict(const)
            for i, (j, col, kind) in enumerate(cont):
                x = lo[i] + U[:, j] * (hi[i] - lo[i])
                cols[col] = jnp.exp(x) if kind == "log" else x
            for c, v in sets.items():
                cols[c] = v
            g, pp, sc, m = chunk_inputs(p.job._replace(config=cfg), _Columns(n, cols), size=n)
            rob = sim(g, pp, m, sc)
            return jnp.sum(rob.soft), rob.value

        return jax.jit(jax.value_and_grad(total, has_aux=True))


_GRADIENT_PROGRAMS: dict = {}


class _Columns(dict):
    """A mapping of columns with ``n`` rows (``len`` is the rows', as a DataFrame's)."""

    def __init__(self, n: int, data: dict):
        super().__init__(data)
        self.n = n

    def __len__(self) -> int:
        return self.n


class WorstCase(NamedTuple):
    """The result of :func:`worst_case`."""

    violated: bool
    robustness: float  # of the worst point, on the sweep's forward program
    point: dict  # {column: value} of the searched axes
    simulations: int
    first_violation_at: int | None  # simulations spent when the first violation was found
    backward: int  # backward passes (gradient)
    wall_s: float
    method: str
    history: pd.DataFrame  # one row per candidate
    unit: Any  # the worst point in unit coordinates
    spread: dict | None  # over noise realisations at the worst point
    statement: str  # what the search shows, in words

    def to_json(self) -> dict:
        return {"violated": self.violated, "robustness": self.robustness, "point": self.point,
                "simulations": self.simulations, "first_violation_at": self.first_violation_at,
                "backward_passes": self.backward, "wall_s": self.wall_s, "method": self.method,
                "spread": self.spread, "statement": self.statement}


def _corners(dims, rng, limit: int) -> np.ndarray:
    d = len(dims)
    lo_hi = [(0.0, 1.0 - 1e-12) for _ in dims]
    if 2 ** d <= limit:
        pts = np.asarray(list(itertools.product(*lo_hi)), float)
    else:
        pts = rng.integers(0, 2, size=(limit, d)).astype(float) * (1.0 - 1e-12)
    return np.vstack([np.full((1, d), 0.5), pts])


class _Trace:
    def __init__(self, ev: Evaluator, method: str):
        self.ev, self.method = ev, method
        self.rows: list[dict] = []
        self.best: tuple[float, np.ndarray | None] = (math.inf, None)  # value and point
        self.first: int | None = None  # simulations up to the first violation
        self.generation = 0

    def add(self, U, values, kind: str):
        s = self.ev.search
        per = s.realisations if s.quantile is not None else 1
        start = self.ev.simulations - per * len(U)  # before this generation
        for i, (u, v) in enumerate(zip(U, values)):
            v = float(v)
            if v < self.best[0] or self.best[1] is None:
                self.best = (v, np.array(u))
            if v < 0 and self.first is None:  # counted in the generation's order, one at a time
                self.first = start + per * (i + 1)
            self.rows.append(dict(method=self.method, stage=kind, generation=self.generation,
                                  simulations=self.ev.simulations, robustness=v,
                                  best=self.best[0], **self.ev.point(np.asarray(u))))
        self.generation += 1

    def done(self) -> bool:
        return self.ev.simulations >= self.ev.search.budget or (
            self.ev.search.stop_at_violation and self.best[0] < 0)


def _room(ev: Evaluator, n: int) -> int:
    per = ev.search.realisations if ev.search.quantile is not None else 1
    return max(0, min(n, (ev.search.budget - ev.simulations) // per))


def _random(ev: Evaluator, tr: _Trace, rng):
    d = len(ev.dims)
    while not tr.done():
        m = _room(ev, ev.search.population)
        if m == 0:
            break
        U = rng.uniform(size=(m, d))
        tr.add(U, ev.evaluate(U), "random")


def _first_generation(ev: Evaluator, tr: _Trace, rng, size: int) -> tuple[np.ndarray, np.ndarray]:
    d = len(ev.dims)
    size = _room(ev, size)
    C = _corners(ev.dims, rng, max(size // 2, 1))[:size]
    U = np.vstack([C, rng.uniform(size=(max(size - len(C), 0), d))])
    v = ev.evaluate(U)
    tr.add(U, v, "first")
    return U, v


def _cem(ev: Evaluator, tr: _Trace, rng):
    pop = ev.search.population
    U, v = _first_generation(ev, tr, rng, pop)
    d = len(ev.dims)
    mu, sd = np.full(d, 0.5), np.full(d, 0.3)
    n_elite = max(2, pop // 10)
    while not tr.done():
        elite = U[np.argsort(v)[:n_elite]]
        mu = 0.3 * mu + 0.7 * elite.mean(axis=0)
        sd = np.maximum(0.3 * sd + 0.7 * elite.std(axis=0), 0.02)
        m = _room(ev, pop)
        if m == 0:
            break
        U = np.clip(rng.normal(mu, sd, size=(m, d)), 0.0, 1.0 - 1e-12)
        v = ev.evaluate(U)
        tr.add(U, v, "cem")


def _gradient(ev: Evaluator, tr: _Trace, rng):
    import jax.numpy as jnp
    import optax

    pop = ev.search.population
    k = max(1, len(ev.devices))
    n = -(-pop // k) * k
    U0, v0 = _first_generation(ev, tr, rng, min(4 * n, max(n, ev.search.budget // 4)))
    starts = U0[np.argsort(v0)[:n]]
    if len(starts) < n:
        starts = np.vstack([starts, rng.uniform(size=(n - len(starts), len(ev.dims)))])
    set_dims = [j for j, d in enumerate(ev.dims) if d.kind == "set"]
    if set_dims:  # enumerate the sets' product over the starts where it fits
        combos = list(itertools.product(*[range(len(ev.dims[j].values)) for j in set_dims]))
        if len(combos) <= n:
            for i in range(n):
                for j, c in zip(set_dims, combos[i % len(combos)]):
                    starts[i, j] = (c + 0.5) / len(ev.dims[j].values)
    program = ev.gradient_program(n)
    lo, hi = (jnp.asarray(b) for b in ev.bounds())
    opt = optax.adam(ev.search.lr)
    U = jnp.asarray(starts)
    state = opt.init(U)
    sets = {ev.dims[j].column: jnp.asarray(ev.dims[j].to_values(np.asarray(U[:, j]))) for j in set_dims}
    while not tr.done() and _room(ev, n) >= n:
        (_, exact), grad = program(U, sets, lo, hi)
        ev.simulations += n
        ev.backward += n
        tr.add(np.asarray(U), np.asarray(exact), "gradient")
        grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
        upd, state = opt.update(grad, state)
        U = jnp.clip(U + upd, 0.0, 1.0 - 1e-12)


def worst_case(plan: SweepPlan, requirements: Requirements = ("no-fall",), search: Search | None = None,
               *, dims: list[Dim] | None = None, progress: bool = False) -> WorstCase:
    """The worst case of ``requirements`` (texts of :mod:`twsbr_jax.sim.requirements`; their
    conjunction, no-fall always included) over the box of ``plan``'s axes (``dims``: a box of
    :class:`Dim` instead, e.g. a scaled one), searched as ``search`` says. Everything is checked
    before anything is compiled."""
    from tqdm.auto import tqdm

    search = Search() if search is None else search
    reqs = parse_requirements(requirements or ("no-fall",), plan.sim.T)
    box, fixed = box_of(plan)
    dims = box if dims is None else dims
    method = search.method
    if method == "auto":
        method = "gradient" if any(d.kind != "set" for d in dims) and search.quantile is None else "cem"
    if method == "gradient" and search.quantile is not None:
        raise ValueError("the gradient method follows one noise realisation; a quantile over "
                         "realisations needs --method cem or random")
    ev = Evaluator(plan, reqs, dims, fixed, search)
    rng = np.random.default_rng(search.seed)
    tr = _Trace(ev, method)
    t0 = time.perf_counter()
    bar = tqdm(total=search.budget, unit="sim", desc=f"worst case ({method})", disable=not progress)
    add = tr.add

    def add_and_tick(U, values, kind):
        before = bar.n
        add(U, values, kind)
        bar.update(min(ev.simulations, search.budget) - before)
        bar.set_postfix(best=f"{tr.best[0]:.4g}")

    tr.add = add_and_tick  # type: ignore[method-assign]  # this run's progress bar ticks on each add
    {"random": _random, "cem": _cem, "gradient": _gradient}[method](ev, tr, rng)
    bar.close()
    best_u = tr.best[1]
    if best_u is None:  # every method evaluates some points first
        raise RuntimeError("the worst-case search evaluated no point")
    value = float(ev.evaluate(best_u[None, :])[0]) if method == "gradient" else tr.best[0]
    has_noise = any(spec.target[0] == "noise" for spec, _ in ev.prep.axes)
    spread = ev.spread(best_u) if has_noise else None
    wall = time.perf_counter() - t0
    n = ev.simulations
    if value < 0:
        statement = (f"violated: robustness {value:.4g} at the worst point found, first violation "
                     f"after {tr.first} of {n} simulations")
    elif method == "random":
        statement = (f"no violation found in {n} uniform simulations: the violating share of the "
                     f"box is below {3 / n:.3g} at 95 % confidence (rule of three)")
    else:
        m = sum(1 for r in tr.rows if r["stage"] == "first")
        statement = (f"no violation found in {n} simulations ({method}, a local search: no "
                     f"probability bound; its first generation of {m} points bounds nothing "
                     f"beyond them)")
    return WorstCase(bool(value < 0), value, ev.point(best_u), n, tr.first, ev.backward, wall,
                     method, pd.DataFrame(tr.rows), best_u, spread, statement)


class Margin(NamedTuple):
    """The result of :func:`margin`."""

    margin: float  # k*: the largest scale of the box whose worst case found meets the requirements
    bounded: bool  # False: no violation up to k_max (the margin is at least k_max)
    point: dict  # the worst point at the smallest violating scale found (None if unbounded)
    per_axis: dict  # {column: k*} with only that axis scaled
    simulations: int
    steps: list  # [(k, robustness)] of the bisection

    def to_json(self) -> dict:
        return {"margin": self.margin, "bounded": self.bounded, "point": self.point,
                "per_axis": self.per_axis, "simulations": self.simulations,
                "steps": [[k, r] for k, r in self.steps]}


def _centre_only(dims) -> list[Dim]:
    out = []
    for d in dims:
        c = d.centre()
        if d.kind == "set":
            vals = np.asarray(d.values)
            out.append(d._replace(values=(float(vals[np.argmin(np.abs(vals - c))]),)))
        else:
            out.append(d._replace(lo=c, hi=c))
    return out


def _bisect(plan, reqs, search, dims, which, k_max, tol, known=None) -> dict:
    """k* over the axes ``which`` (the others at their centres): doubling from 1, then bisection.
    ``known``: ``(k, point)``, a violation already found at scale ``k`` (a one-axis box's, which
    the joint box holds): the search goes no higher. Returns ``k`` (the largest scale found to
    meet), ``hi`` (the smallest found to violate, None if none), ``point``, ``sims``, ``steps``."""
    sims, steps = 0, []
    centre = _centre_only(dims)

    def scaled(k):
        return [d.scaled(k) if i in which else centre[i] for i, d in enumerate(dims)]

    def worst(k):
        nonlocal sims
        r = worst_case(plan, reqs, search, dims=scaled(k))
        sims += r.simulations
        steps.append((float(k), r.robustness))
        return r

    top = k_max if known is None else min(k_max, known[0])
    lo, hi, point = 0.0, None, None
    k = 1.0
    while hi is None:
        k = min(k, top)
        if known is not None and k >= known[0]:
            hi, point = known
            break
        r = worst(k)
        if r.violated:
            hi, point = k, r.point
            break
        lo = k
        if k >= top:
            return dict(k=k_max, hi=None, point=None, sims=sims, steps=steps)
        k *= 2.0
    while (hi - lo) > tol * hi:
        mid = 0.5 * (lo + hi)
        r = worst(mid)
        if r.violated:
            hi, point = mid, r.point
        else:
            lo = mid
    return dict(k=lo, hi=hi, point=point, sims=sims, steps=steps)


def margin(plan: SweepPlan, requirements: Requirements = ("no-fall",), search: Search | None = None, *,
           k_max: float = 100.0, tol: float = 1e-3, per_axis: bool = True) -> Margin:
    """The robustness margin of ``plan``'s box: each axis's range about its centre scaled by
    ``k`` (log axes in log space, a normal axis's std; clipped to the physical domain), ``k*``
    the largest whose worst case found (:func:`worst_case` with ``search``, stopping at the first
    violation) meets ``requirements``, by doubling from ``k = 1`` up to ``k_max`` and bisection
    to ``tol`` relative. ``per_axis``: the same with only one axis scaled (the others at their
    centres), computed first: the joint box at ``k`` holds each one-axis box at ``k``, so the
    joint search starts below the smallest scale a one-axis search found violated (and k* never
    exceeds a per-axis margin). A nominal point (every axis at its centre) that already violates is a
    ``ValueError`` after its run."""
    search = dataclasses.replace(Search() if search is None else search, stop_at_violation=True)
    k_max = validate.positive("k_max", k_max)
    if k_max < 1:
        raise ValueError(f"k_max must be at least 1, got {k_max!r}")
    tol = validate.positive("tol", tol)
    reqs = parse_requirements(requirements or ("no-fall",), plan.sim.T)
    dims, _ = box_of(plan)
    nominal = worst_case(plan, reqs, dataclasses.replace(search, method="random", budget=1),
                         dims=_centre_only(dims))
    if nominal.violated:
        raise ValueError(f"the nominal point {nominal.point} already violates the requirements "
                         f"(robustness {nominal.robustness:.4g}): there is no margin")
    sims = nominal.simulations
    axes, known = {}, None
    if per_axis and len(dims) > 1:  # first: the joint box holds every one-axis box
        for i, d in enumerate(dims):
            r = _bisect(plan, reqs, search, dims, {i}, k_max, tol)
            axes[d.column] = r["k"]
            sims += r["sims"]
            if r["hi"] is not None and (known is None or r["hi"] < known[0]):
                known = (r["hi"], r["point"])
    r = _bisect(plan, reqs, search, dims, set(range(len(dims))), k_max, tol, known)
    sims += r["sims"]
    k, bounded, point, steps = r["k"], r["hi"] is not None, r["point"], r["steps"]
    if per_axis and len(dims) == 1:
        axes[dims[0].column] = k
    return Margin(k, bounded, point, axes, sims, steps)


def fixed_plan(plan, point: dict, requirements=()):
    """``plan`` with each searched axis held at ``point``'s value (a one-value axis, so its
    column stays), one sample, and ``requirements``: the worst point as a sweep, replayable."""
    space = plan.space
    plant, scen = space.plant, space.scenario
    hw = space.hardware_
    gains = dict(space.gains)
    targets = {spec.column: spec.target for spec, _ in parse_plan(plan).axes}
    for col, v in point.items():
        ax = Values(float(v))
        if col == "Mp_kg":
            plant = plant._replace(Mp=ax)
        elif col == "disturbance_Nm":
            scen = scen._replace(disturbance=ax)
        elif col in targets:
            kind, field = targets[col]
            if kind == "params":
                plant = plant._replace(**{field: ax})
            elif kind == "scenario":
                scen = scen._replace(**{field: ax})
            elif kind == "trajectory":
                scen = scen._replace(trajectory=scen.trajectory._replace(**{field: ax}))
            elif kind == "hardware":
                hw = hw._replace(**{field: ax})
            else:
                hw = hw._replace(**{kind: getattr(hw, kind)._replace(**{field: ax})})
        else:
            gains[col] = ax

    if space.hardware is not None:
        new = Space(plant=plant, scenario=scen, hardware=hw, gains=gains)
    else:
        new = Space(plant=plant, scenario=scen._replace(hardware=hw), gains=gains)
    return dataclasses.replace(plan, space=new, samples=1,
                               requirements=tuple(r.text if hasattr(r, "text") else r for r in requirements))


def convergence_figure(curves: dict, path, title: str = ""):
    """Best robustness found against simulations, one line per method (``{label: history}``)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, h in curves.items():
        if len(h):
            ax.step(h["simulations"], h["best"], where="post", label=label)
    ax.axhline(0.0, color="k", lw=0.8, ls=":")
    ax.set_xlabel("simulations")
    ax.set_ylabel("worst robustness found")
    ax.set_title(title, fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def save(result: WorstCase, plan, requirements, out, *, baseline: WorstCase | None = None,
         invocation: dict | None = None) -> dict:
    """Write the worst case into directory ``out``: ``worst_point.csv`` (a one-row sweep with its
    provenance, replayable by ``twsbr replay``), ``history.csv`` (every candidate, the random
    baseline's too), ``convergence.png`` and ``worst_case.json``. Returns the JSON record, its
    ``robustness`` that of the one-row sweep."""
    import json
    import pathlib

    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    row = sweep(fixed_plan(plan, result.point, requirements), out=out / "worst_point.csv", fresh=True,
                invocation=invocation)
    hist = result.history
    if baseline is not None:
        hist = pd.concat([hist, baseline.history.assign(method="random (baseline)")], ignore_index=True)
    hist.to_csv(out / "history.csv", index=False)
    curves = {result.method: result.history}
    if baseline is not None:
        curves["random (baseline)"] = baseline.history
    convergence_figure(curves, out / "convergence.png",
                       f"{plan.controller.name}: {' and '.join(str(r) for r in requirements)}")
    rec = result.to_json()
    rec["robustness_search"] = rec["robustness"]
    rec["robustness"] = float(row["robustness"].iloc[0])
    rec["violated"] = bool(rec["robustness"] < 0)
    rec["requirements"] = [str(r) for r in requirements]
    rec["noise"] = {"seed": plan.seed, "sample": 0}  # the realisation every candidate ran with
    if baseline is not None:
        rec["baseline"] = {k: baseline.to_json()[k] for k in ("robustness", "simulations",
                                                               "first_violation_at", "wall_s")}
    rec["files"] = [str(out / f) for f in ("worst_point.csv", "history.csv", "convergence.png")]
    (out / "worst_case.json").write_text(json.dumps(rec, indent=1, allow_nan=False) + "\n")
    return rec
