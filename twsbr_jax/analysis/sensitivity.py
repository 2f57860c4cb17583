"""Global sensitivity of a sweep's output to its random axes: Sobol' first-order and total
indices with bootstrap 95 % intervals (SALib), and derivative-based indices (DGSM) from exact
gradients through the closed loop (docs/sensitivity.md).

**Inputs.** Every random axis of the plan (``Uniform``, ``LogUniform``, ``Normal``; a result
column each, ``Mp_kg``, ``R_m``, ``noise_theta_rad``, ...) is one input; a fixed value stays
fixed; a grid or a set of several values is refused (run one analysis per grid point). A point
of the unit cube ``q`` is mapped to each axis by its own quantile function (``axis.ppf``,
``twsbr_jax.study.axes``; a normal's unit sample clipped to ``[Q_CLIP, 1 - Q_CLIP]``, about
``+-6.4`` standard deviations): an axis type with a ``ppf(q)`` method is the extension point
for further distributions.

**Design and estimator.** Saltelli's scheme on a scrambled Sobol' sequence (SALib's
``sample.sobol``) without second-order indices: ``N (D + 2)`` simulations for ``N`` base samples
and ``D`` inputs; SALib's ``analyze.sobol``: Saltelli et al. (2010)'s first-order and Jansen's
total-order estimators, each with a bootstrap over the base samples whose standard deviation
times 1.96 is the reported ``*_conf`` (the 95 % interval is ``S +- conf``, a normal
approximation).

**Outputs.** Any metric column of :data:`~twsbr_jax.sim.metrics.METRIC_NAMES`, ``fell`` (the
fall indicator: its indices are those of the fall probability) or ``robustness`` (the
conjunction of requirements). A fallen sample's metrics cover a truncated run, so a metric other
than ``fell`` and ``alive_s`` is refused as soon as a sample falls (the message says how to ask
instead: ``fell``, or a requirement's robustness).

**Sensor noise** (``noise``): ``"averaged"`` (default) runs each point on ``realisations`` noise
realisations, the ``sample`` indices ``0 .. R-1``, the same for every point (common random
numbers: the output is then a deterministic function of the parameters, the mean over those
realisations); ``"grouped"``: the noise key is one more input, ``noise_key``, its ``sample``
index drawn from the unit sample (``floor(q 2**31)``), so its indices are the noise's share.

**DGSM** (``dgsm=True``, the robustness output only): at the ``N`` base points, the exact
gradient of the smooth robustness (soft minima at ``temperature``; docs/model.md §13) by reverse
mode through the scan (:meth:`~twsbr_jax.analysis.evaluator.Evaluator.gradient_program`, realisation
0), ``nu_i = E[(df/dx_i)^2]`` in the axis's unit, and the Poincare bound on the total index
``ST_i <= C_i nu_i / Var f``: ``C_i = (b - a)^2 / pi^2`` for a uniform axis, the same in log
coordinates for a log-uniform one (``nu`` taken in ``log x``), ``sigma^2`` for a normal one.

**HSIC** (``hsic=True``): :func:`hsic_indices` of each input on the ``A`` and ``B`` points; of
``robustness`` the target version (the indicator of a violated requirement).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time
from collections.abc import Callable, Mapping
from typing import NamedTuple, cast

import numpy as np
import pandas as pd

from twsbr_jax.analysis.evaluator import Evaluator, box_bounds, plan_requirements
from twsbr_jax.analysis.inputs import Input, plan_inputs
from twsbr_jax.core import validate
from twsbr_jax.io.files import atomic_write
from twsbr_jax.sim.metrics import METRIC_NAMES
from twsbr_jax.study.axes import Q_CLIP
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.viz.analysis import sensitivity_figure

__all__ = ["Sobol", "SobolResult", "Input", "sensitivity", "sensitivity_inputs", "sobol_pipeline",
           "sobol_estimate", "saltelli_sample", "hsic_indices", "check_output", "save", "OUTPUTS",
           "FALL_SAFE", "Q_CLIP", "NOISE_INPUT", "NOISE_MODES"]

#: The outputs: every metric column, and ``robustness`` (the requirements' conjunction).
OUTPUTS: tuple[str, ...] = (*METRIC_NAMES, "robustness")
#: Metrics that stay meaningful when a sample falls (the others are refused then).
FALL_SAFE = ("fell", "alive_s", "robustness")
#: The column of the grouped noise input.
NOISE_INPUT = "noise_key"
NOISE_MODES = ("averaged", "grouped")


@dataclasses.dataclass(frozen=True)
class Sobol:
    """How a sensitivity analysis is run (module docstring). Checked when built.

    ``samples``: ``N`` base samples, a power of two >= 8 (the Sobol' sequence's balance);
    ``resamples``: bootstrap resamples of the intervals; ``seed``: of the sequence's scrambling
    and of the bootstrap; ``batch``: simulations per compiled program (every batch the same
    program); ``realisations`` and ``noise``: sensor noise; ``dgsm``: the derivative-based
    indices too, with the smooth robustness's ``temperature`` and ``checkpoint`` steps per
    rematerialised block of the gradient; ``hsic``: HSIC indices too (:func:`hsic_indices`) on
    the first ``hsic_points`` of the ``A`` and ``B`` points, with ``permutations`` for their
    p-values."""

    samples: int = 1024
    resamples: int = 1000
    seed: int = 0
    batch: int = 1024
    realisations: int = 1
    noise: str = "averaged"
    dgsm: bool = False
    temperature: float = 0.01
    checkpoint: int = 500
    hsic: bool = False
    hsic_points: int = 1024
    permutations: int = 200

    def __post_init__(self) -> None:
        n = validate.count("samples", self.samples)
        if n < 8 or n & (n - 1):
            raise ValueError(f"samples (N base samples) must be a power of two >= 8 for the Sobol' "
                             f"sequence and the bootstrap, got {self.samples!r}")
        object.__setattr__(self, "samples", n)
        r = validate.count("resamples", self.resamples)
        if r < 10:
            raise ValueError(f"resamples must be at least 10 for a bootstrap interval, got {self.resamples!r}")
        object.__setattr__(self, "resamples", r)
        object.__setattr__(self, "seed", validate.integer("seed", self.seed, minimum=0))
        object.__setattr__(self, "batch", validate.count("batch", self.batch))
        object.__setattr__(self, "realisations", validate.count("realisations", self.realisations))
        if self.noise not in NOISE_MODES:
            raise ValueError(f"noise must be one of {', '.join(NOISE_MODES)}, got {self.noise!r}")
        if self.noise == "grouped" and self.realisations != 1:
            raise ValueError("noise='grouped' draws one noise key per point: realisations must be 1")
        object.__setattr__(self, "temperature", validate.positive("temperature", self.temperature))
        object.__setattr__(self, "checkpoint", validate.count("checkpoint", self.checkpoint))
        object.__setattr__(self, "hsic_points", validate.count("hsic_points", self.hsic_points))
        object.__setattr__(self, "permutations", validate.count("permutations", self.permutations))


def sensitivity_inputs(plan) -> tuple[list[Input], dict]:
    """The inputs of ``plan`` (its random axes, in the table's column order) and its fixed
    columns' values; a grid or a set of several values is a ``ValueError``, and so is a plan
    without a random axis."""
    p = plan_inputs(plan, random_only="a sensitivity analysis")
    if not p.inputs:
        raise ValueError("no random axis: give at least one axis a distribution (uniform:LO:HI, "
                         "loguniform:LO:HI, normal:MEAN:STD) to analyse")
    return list(p.inputs), p.fixed


def check_output(output: str) -> str:
    """``output`` if it is a metric column or ``robustness``, else a ``ValueError``."""
    if output == "fell_at_s":
        raise ValueError("fell_at_s is not a number for a sample that does not fall: ask for alive_s "
                         "(the time alive) or fell")
    if output not in OUTPUTS:
        raise ValueError(f"unknown output {output!r}; choose a metric ({', '.join(METRIC_NAMES)}) "
                         "or robustness")
    return output


def saltelli_sample(d: int, samples: int, seed: int = 0) -> np.ndarray:
    """Saltelli's ``(N (d + 2), d)`` matrix of unit samples without second-order indices
    (SALib's ``sample.sobol``, scrambled Sobol' sequence): for each base sample its ``A`` row,
    the ``d`` rows ``AB_i`` (``A`` with column ``i`` from ``B``) and its ``B`` row."""
    sample, _ = _salib()
    problem = {"num_vars": d, "names": [f"x{i}" for i in range(d)], "bounds": [[0.0, 1.0]] * d}
    return np.asarray(sample.sample(problem, samples, calc_second_order=False, scramble=True,
                                    seed=seed), np.float64)


def sobol_estimate(names: list[str], Y: np.ndarray, resamples: int = 1000, seed: int = 0) -> dict:
    """SALib's first-order and total indices of outputs ``Y`` of :func:`saltelli_sample`'s
    matrix, with the half-widths of their bootstrap 95 % intervals: ``{"S1", "ST", "S1_conf",
    "ST_conf"}``, each ``{name: value}``. A constant output has no indices: a ``ValueError``."""
    _, analyze = _salib()
    Y = np.asarray(Y, np.float64)
    if not np.all(np.isfinite(Y)):
        raise ValueError(f"{int(np.sum(~np.isfinite(Y)))} output value(s) are not finite")
    if np.ptp(Y) == 0:
        raise ValueError(f"the output is the same ({Y[0]:.6g}) at every one of the {len(Y)} points: "
                         "it has no variance to apportion (for fell: nothing fell, or everything did)")
    problem = {"num_vars": len(names), "names": list(names), "bounds": [[0.0, 1.0]] * len(names)}
    # SALib reads seed 0 as "no seed"
    s = analyze.analyze(problem, Y, calc_second_order=False, num_resamples=resamples, conf_level=0.95,
                        seed=seed + 1)
    return {k: {n: float(v) for n, v in zip(names, s[k])} for k in ("S1", "ST", "S1_conf", "ST_conf")}


def _salib():
    try:
        from SALib.analyze import sobol as analyze
        from SALib.sample import sobol as sample
    except ImportError:
        raise ValueError("sensitivity analysis needs SALib: pip install 'twsbr_jax[sensitivity]' "
                         "(or pip install SALib)") from None
    return sample, analyze


#: A model of the pipeline: ``{column: values}`` of the points -> the output at each.
Model = Callable[[Mapping[str, np.ndarray]], np.ndarray]


class SobolResult(NamedTuple):
    """The result of :func:`sensitivity` (and :func:`sobol_pipeline`)."""

    output: str
    inputs: tuple  # the input columns, in order
    S1: dict  # {column: first-order index}
    ST: dict  # {column: total index}
    S1_conf: dict  # {column: half-width of the bootstrap 95 % interval}
    ST_conf: dict
    samples: int  # N base samples
    evaluations: int  # points evaluated, N (D + 2)
    simulations: int  # forward simulations (points x realisations); 0 for a plain model
    mean: float  # of the output over the points
    variance: float
    wall_s: float
    noise: str | None = None  # "averaged" (with realisations), "grouped", or None without noise
    realisations: int = 1
    fell_share: float | None = None  # share of the simulations that fell (a simulator)
    dgsm: dict | None = None  # {"nu", "bound", "points", "excluded", "temperature", "variance"}
    hsic: dict | None = None  # {"HSIC", "R2HSIC", "p_value", "target", "points"} (hsic_indices)
    points: pd.DataFrame | None = None  # each point: the unit samples, the values, the output
    also: dict | None = None  # {output: {"S1", "ST", "S1_conf", "ST_conf", "mean", "variance"} or its "error"}

    def to_json(self) -> dict:
        """The result as JSON-ready values (``points`` left out)."""
        d = self._asdict()
        d.pop("points")
        d["inputs"] = list(self.inputs)
        return d


def sobol_pipeline(inputs: list[Input], model: Model, options: Sobol | None = None) -> SobolResult:
    """Sobol' indices of ``model`` over ``inputs``: Saltelli's matrix (:func:`saltelli_sample`),
    each unit column mapped by its input (:meth:`Input.values`, the inverse CDF), ``model`` on
    every point, the estimator (:func:`sobol_estimate`). The simulator is one such model
    (:func:`sensitivity`); so is a closed form."""
    options = Sobol() if options is None else options
    t0 = time.perf_counter()
    names = [i.column for i in inputs]
    Q = saltelli_sample(len(inputs), options.samples, options.seed)
    values = {i.column: i.values(Q[:, j]) for j, i in enumerate(inputs)}
    Y = np.asarray(model(values), np.float64)
    if Y.shape != (len(Q),):
        raise ValueError(f"the model returned shape {Y.shape}, expected ({len(Q)},)")
    est = sobol_estimate(names, Y, options.resamples, options.seed)
    points = pd.DataFrame({**{f"q_{n}": Q[:, j] for j, n in enumerate(names)}, **values, "output": Y})
    return SobolResult("output", tuple(names), est["S1"], est["ST"], est["S1_conf"], est["ST_conf"],
                       options.samples, len(Q), 0, float(Y.mean()), float(Y.var()),
                       time.perf_counter() - t0, points=points)


class Simulator:
    """The sweep's simulator as a :data:`Model`: the points as rows of the plan's table, run in
    batches of ``options.batch`` (one compiled program), the ``output`` column of each (the
    mean over the noise realisations). ``plan``'s requirements give the robustness."""

    def __init__(self, plan: SweepPlan, output: str, inputs: list[Input], fixed: dict, options: Sobol,
                 progress: bool = False, also: tuple[str, ...] = ()):
        self.output, self.options, self.inputs, self.progress = output, options, inputs, progress
        self.outputs = (output, *[a for a in also if a != output])
        self.values: dict[str, np.ndarray] = {}  # each output at the points of the last call
        plan1 = dataclasses.replace(plan, samples=1, requirements=plan.requirements
                                    if "robustness" in self.outputs else ())
        self.dims = [d for i in inputs if i.axis is not None for d in i.gradient_dims()]
        self.ev = Evaluator(plan1, fixed, self.dims)
        self.simulations = 0
        self.fell = 0

    def rows(self, values: Mapping[str, np.ndarray], sample) -> pd.DataFrame:
        """The table rows of the points ``values`` (``{column: values}``) on noise ``sample``."""
        n = len(next(iter(values.values())))
        return self.ev.rows(n, {c: v for c, v in values.items() if c != NOISE_INPUT}, sample)

    def check(self, values: Mapping[str, np.ndarray]) -> None:
        """Every value inside its axis's physical domain (a normal axis's tails), before any run."""
        for i in self.inputs:
            if i.axis is None:
                continue
            v = np.asarray(values[i.column])
            bad = i.domain.outside(v)
            if np.any(bad):
                raise ValueError(f"{i.column}: {i.axis.text()!r} maps {int(np.sum(bad))} of the {len(v)} "
                                 f"points to values not {i.domain.relation} {i.domain.lower:g} (its tails "
                                 f"reach {v.min():.4g}); use a narrower or a positive distribution")

    def __call__(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        from tqdm.auto import tqdm

        self.check(values)
        o = self.options
        n = len(next(iter(values.values())))
        if NOISE_INPUT in values:
            frames = [self.rows(values, np.asarray(values[NOISE_INPUT]))]
        else:
            frames = [self.rows(values, k) for k in range(o.realisations)]
        rows = pd.concat(frames, ignore_index=True)
        unsafe = [k for k in self.outputs if k not in FALL_SAFE]
        bar = tqdm(total=len(rows), unit="sim", desc=f"sensitivity ({self.output})", disable=not self.progress)

        def counted(df: pd.DataFrame, start: int) -> None:
            self.fell += int(df["fell"].to_numpy().sum())
            if self.fell and unsafe:
                raise ValueError(f"{self.fell} of the first {start + len(df)} simulations fell: their "
                                 f"{unsafe[0]} covers a truncated run; ask for the fall indicator "
                                 "(--metric fell) or a requirement's robustness (--require "
                                 f"'{unsafe[0]}<=VALUE') instead")
            self.simulations += len(df)
            bar.update(len(df))

        df = self.ev.run(rows, o.batch, counted)
        bar.close()
        self.values = {k: df[k].to_numpy(np.float64).reshape(len(frames), n).mean(axis=0) for k in self.outputs}
        return self.values[self.output]

    def dgsm(self, values: Mapping[str, np.ndarray]) -> dict:
        """The derivative-based indices at the points ``values`` (module docstring)."""
        o = self.options
        G, F = self._gradients(np.column_stack([d.to_unit(np.asarray(values[d.column])) for d in self.dims]))
        ok = np.all(np.isfinite(G), axis=1) & np.isfinite(F)
        G, F = G[ok], F[ok]
        var = float(F.var())
        nu, bound = {}, {}
        axes = [i for i in self.inputs if i.axis is not None]
        for j, (d, inp) in enumerate(zip(self.dims, axes)):
            gq = G[:, j]  # d f / d U, U the box coordinate (log x for a log axis)
            nu[d.column] = float(np.mean((gq / d.span) ** 2))  # in x, or in log x
            c_nu = inp.axis.poincare_term(gq, d)
            bound[d.column] = c_nu / var if var > 0 else None
        return dict(nu=nu, bound=bound, points=int(ok.sum()), excluded=int((~ok).sum()),
                    temperature=o.temperature, variance=var)

    def _gradients(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The gradient and the exact robustness at the points ``U`` (box coordinates), in
        batches of one program (the last padded with copies of its last point)."""
        import jax.numpy as jnp
        from tqdm.auto import tqdm

        o, n = self.options, len(U)
        k = max(1, len(self.ev.devices))
        size = -(-min(o.batch, n) // k) * k
        program = self.ev.gradient_program(self.dims, size, o.temperature, o.checkpoint)
        lo, hi = box_bounds(self.dims)
        grads, exact = [], []
        bar = tqdm(total=n, unit="gradient", desc="sensitivity (DGSM)", disable=not self.progress)
        for i in range(0, n, size):
            u = U[i:i + size]
            m = len(u)
            if m < size:  # the one program: the last batch padded with copies of its last point
                u = np.vstack([u, np.repeat(u[-1:], size - m, axis=0)])
            (_, ex), g = program(jnp.asarray(u), {}, jnp.asarray(lo), jnp.asarray(hi))
            grads.append(np.asarray(g)[:m])
            exact.append(np.asarray(ex)[:m])
            bar.update(m)
        bar.close()
        return np.vstack(grads), np.concatenate(exact)


def _checked(plan, output: str, options: Sobol, also: tuple[str, ...]) -> None:
    check_output(output)
    for a in also:
        check_output(a)
    if not isinstance(plan, SweepPlan):
        raise ValueError(f"sensitivity takes a SweepPlan (twsbr_jax.plan_sweep), got {type(plan).__name__}")
    if options.dgsm and output != "robustness":
        raise ValueError("DGSM follows the gradient of the requirements' robustness: the output must be "
                         "robustness (--require REQ)")


def sensitivity(plan: SweepPlan, output: str = "rms_tracking_error_m", options: Sobol | None = None, *,
                also: tuple[str, ...] = (), progress: bool = False) -> SobolResult:
    """Sobol' indices (and with ``options.dgsm`` the DGSM) of ``output`` over the random axes of
    ``plan`` (:func:`~twsbr_jax.plan_sweep` of a :class:`~twsbr_jax.Space`; its ``samples`` are
    not used: ``options.samples`` are the base samples). ``output``: a metric column, ``fell``
    or ``robustness``, the conjunction of the plan's requirements (``plan.requirements``, texts of
    :mod:`twsbr_jax.sim.requirements`; ``no-fall`` where it has none). Everything is checked
    before anything is compiled (module docstring). ``also``: further outputs whose indices are
    estimated from the same simulations (:attr:`SobolResult.also`; e.g. ``fell`` beside
    ``robustness``; an output without variance is recorded with its reason)."""
    options = Sobol() if options is None else options
    _checked(plan, output, options, also)
    plan, _ = plan_requirements(plan)
    inputs, fixed = sensitivity_inputs(plan)
    other = [i.column for i in inputs if not getattr(i.axis, "poincare", False)]
    if options.dgsm and other:
        raise ValueError(f"DGSM knows the Poincare constants of uniform, log-uniform and normal axes, "
                         f"not of {', '.join(other)}'s distribution")
    noisy = plan_inputs(plan).noisy
    if not noisy and (options.realisations > 1 or options.noise == "grouped"):
        raise ValueError("realisations and grouped noise need sensor noise (--sensor-noise CHANNEL=AXIS)")
    if options.noise == "grouped" and noisy:
        inputs = [*inputs, Input(NOISE_INPUT, None)]
    sim = Simulator(plan, output, inputs, fixed, options, progress, tuple(also))
    t0 = time.perf_counter()
    r = sobol_pipeline(inputs, sim, options)
    points = cast(pd.DataFrame, r.points)
    dg = None
    if options.dgsm:
        base = points.iloc[::len(inputs) + 2]  # the A rows of Saltelli's matrix
        dg = sim.dgsm({i.column: base[i.column].to_numpy() for i in inputs if i.axis is not None})
    others: dict[str, dict] = {}
    for a in sim.outputs[1:]:
        y = sim.values[a]
        points[a] = y
        try:
            others[a] = sobol_estimate(list(r.inputs), y, options.resamples, options.seed)
        except ValueError as e:  # a constant output (nothing fell): its reason instead
            others[a] = {"error": str(e)}
        others[a].update(mean=float(y.mean()), variance=float(y.var()))
    hs = _hsic(points, inputs, output, options) if options.hsic else None
    noise = (options.noise if noisy else None)
    return r._replace(hsic=hs, output=output, simulations=sim.simulations, wall_s=time.perf_counter() - t0,
                      noise=noise, realisations=options.realisations if noise == "averaged" else 1,
                      fell_share=sim.fell / max(sim.simulations, 1), dgsm=dg, also=others or None)


def _hsic(pts: pd.DataFrame, inputs: list[Input], output: str, options: Sobol) -> dict:
    """:func:`hsic_indices` on the ``A`` and ``B`` points (of robustness and fell: the target version)."""
    d = len(inputs) + 2
    ab = pts[(np.arange(len(pts)) % d == 0) | (np.arange(len(pts)) % d == d - 1)].iloc[:options.hsic_points]
    y = ab["output"].to_numpy()
    target, what = None, output
    if output == "robustness":
        target, what = y < 0, "robustness < 0 (a requirement violated)"
    elif output == "fell":
        what = "fell (the fall indicator)"
    try:
        hs = hsic_indices({i.column: ab[i.column].to_numpy(np.float64) for i in inputs}, y,
                          target=target, permutations=options.permutations, seed=options.seed)
    except ValueError as e:  # nothing in the target region: its reason instead
        hs = {"error": str(e)}
    hs.update(target=what, points=len(ab))
    return hs


def hsic_indices(values: Mapping[str, np.ndarray], y: np.ndarray, *, target: np.ndarray | None = None,
                 permutations: int = 200, seed: int = 0) -> dict:
    """Hilbert-Schmidt independence criteria of each input with the output ``y`` (Gretton et
    al. 2005; Da Veiga 2015) in the usual setting of OpenTURNS's HSIC estimators: Gaussian
    kernels whose length scale is each variable's standard deviation, the biased (V-statistic) estimator
    ``HSIC = tr(K H L H) / n^2`` (``H`` the centring matrix), ``R2HSIC = HSIC(X, Y) /
    sqrt(HSIC(X, X) HSIC(Y, Y))`` in [0, 1], and a permutation p-value of independence (``1 +``
    the permutations at least as large, over ``1 + permutations``). ``target``: the target
    version, the output replaced by the indicator of the region of interest (a fall, a violated
    requirement): which input the falls depend on. Returns ``{"HSIC", "R2HSIC", "p_value"}``,
    each ``{input: value}``."""
    permutations = validate.count("permutations", permutations)
    out = np.asarray(y, np.float64) if target is None else np.asarray(target, np.float64)
    n = len(out)
    if np.ptp(out) == 0:
        raise ValueError("the (target) output is the same at every point: it has no dependence to measure")
    L = _centred_gram(out)
    l_norm = float(np.sum(L * L)) / n ** 2
    grams = {col: _centred_gram(np.asarray(x, np.float64)) for col, x in values.items()}
    res: dict[str, dict] = {"HSIC": {}, "R2HSIC": {}, "p_value": {}}
    for col, K in grams.items():
        h = float(np.sum(K * L)) / n ** 2
        k_norm = float(np.sum(K * K)) / n ** 2
        res["HSIC"][col] = h
        res["R2HSIC"][col] = h / math.sqrt(k_norm * l_norm) if k_norm > 0 else 0.0
    # the HSIC of a permuted output: its centred matrix with rows and columns permuted (H is
    # invariant under a permutation), each permutation's matrix shared by every input
    above = dict.fromkeys(grams, 0)
    rng = np.random.default_rng(seed)
    for _ in range(permutations):
        p = rng.permutation(n)
        Lp = L[np.ix_(p, p)]
        for col, K in grams.items():
            above[col] += int(np.sum(K * Lp) / n ** 2 >= res["HSIC"][col])
    res["p_value"] = {col: (1 + k) / (1 + permutations) for col, k in above.items()}
    return res


def _centred_gram(v: np.ndarray) -> np.ndarray:
    """``H K H`` of the Gaussian kernel ``exp(-(v_i - v_j)^2 / (2 s^2))``, ``s`` the std of ``v``."""
    s = float(np.std(v))
    K = np.exp(-0.5 * ((v[:, None] - v[None, :]) / s) ** 2) if s > 0 else np.ones((len(v), len(v)))
    return K - K.mean(axis=0, keepdims=True) - K.mean(axis=1, keepdims=True) + K.mean()


def save(result: SobolResult, out, *, title: str = "", extra: dict | None = None) -> list:
    """Write ``sensitivity.json`` (the result and ``extra``), ``sensitivity.csv`` (a row per
    input), ``points.csv`` (every point: unit samples, values, output) and ``sensitivity.png``
    into directory ``out``; returns the paths."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rec = dict(result.to_json(), **(extra or {}))
    table = pd.DataFrame({"input": list(result.inputs),
                          **{k: [getattr(result, k)[n] for n in result.inputs]
                             for k in ("S1", "S1_conf", "ST", "ST_conf")}})
    if result.dgsm is not None:
        table["dgsm_nu"] = [result.dgsm["nu"].get(n, np.nan) for n in result.inputs]
        table["dgsm_bound"] = [result.dgsm["bound"].get(n, np.nan) for n in result.inputs]
    files = [out / "sensitivity.json", out / "sensitivity.csv", out / "points.csv", out / "sensitivity.png"]
    atomic_write(files[0], (json.dumps(rec, indent=1, allow_nan=False) + "\n").encode())
    atomic_write(files[1], table.to_csv(index=False).encode())
    if result.points is not None:
        atomic_write(files[2], result.points.to_csv(index=False).encode())
    title = title or f"{result.output}: N = {result.samples}, {result.evaluations} points"
    sensitivity_figure(list(result.inputs), result.S1, result.ST, result.S1_conf, result.ST_conf,
                       None if result.dgsm is None else result.dgsm["bound"], title).savefig(files[3], dpi=120)
    return [str(f) for f in files]
