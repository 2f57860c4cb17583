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
* ``gradient``: multi-start projected Adam in unit coordinates with exact gradients of the
  smooth robustness through the closed loop (``temperature``; forward mode for a box of at most
  ``evaluator.FORWARD_DIMS`` continuous dims, else reverse mode through the scan with
  checkpointed blocks: ``evaluator.gradient_mode``); the starts are the best of a first
  generation as ``cem``'s; set-valued axes are held at each start's values, which enumerate the
  sets' product where it fits;
* ``auto``: ``gradient`` where some axis is continuous and no quantile is asked, else ``cem``.

**Budget** counts forward simulations of one candidate (one realisation) and bounds them:
``simulations <= budget`` for every method. A gradient step of ``n`` starts costs ``n`` (its
backward passes are counted apart); the gradient's last simulation re-runs the worst point on the
forward program (its steps leave it; :func:`first_size`). The ``spread``'s realisations at the
worst point (a noisy plan) are a report on the point the search chose, run after it and outside
the budget: ``spread["realisations"]`` says how many.
"""

from __future__ import annotations

import logging
import time
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from twsbr_jax.analysis.evaluator import Evaluator, plan_requirements
from twsbr_jax.analysis.inputs import fixed_plan, plan_inputs
from twsbr_jax.analysis.search import History, Objective, Search, run_search
from twsbr_jax.analysis.searches.cem import CrossEntropySearch
from twsbr_jax.analysis.searches.gradient import GradientSearch
from twsbr_jax.analysis.searches.random import RandomSearch
from twsbr_jax.study import uncertainty
from twsbr_jax.study.box import Dim
from twsbr_jax.study.plan import SweepPlan
from twsbr_jax.study.sweep import parse_plan, sweep
from twsbr_jax.viz.analysis import convergence_figure

log = logging.getLogger(__name__)  # notes; the CLI prints them (cli/messages.py)
#: How long past a signal's window a worst case should run [s]: a fall the signal starts may come
#: seconds later (the start-up transient's falls come before 6.2 s).
SETTLE_S = 5.0


def note_short_horizon(plan: SweepPlan) -> None:
    """A warning where a signal axis's window ends less than :data:`SETTLE_S` before the horizon."""
    signal = uncertainty.signal_of(parse_plan(plan).axes)
    if signal is not None and plan.sim.T < signal.t1 + SETTLE_S:
        log.warning("the horizon T = %g s ends %g s after the signal's window [%g, %g] s; a fall it "
                    "starts may come later: a worst case over a signal wants T >= %g s",
                    plan.sim.T, plan.sim.T - signal.t1, signal.t0, signal.t1, signal.t1 + SETTLE_S)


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


def _strategy(method: str, dims: list[Dim], search: Search, devices, rng):
    if method == "random":
        return RandomSearch(len(dims), search.population, rng)
    if method == "cem":
        return CrossEntropySearch(len(dims), search.population, rng)
    k = max(1, len(devices))
    n = -(-search.population // k) * k  # the starts: a whole number a device
    return GradientSearch(dims, n, first_size(n, search.budget), search.lr, rng)


def first_size(n: int, budget: int) -> int:
    """The gradient's first generation for ``n`` starts: ``min(4 n, max(n, budget // 4))``
    candidates, at most ``budget - 1`` and one fewer where that buys its steps (of ``n``, each
    leaving one simulation) the last one: the budget's last simulation re-runs the worst point.
    A budget of 1 is the box's centre alone (no step, no re-run)."""
    f = max(1, min(4 * n, max(n, budget // 4), budget - 1))
    if f > 1 and budget - f >= n and (budget - f) % n == 0:
        f -= 1
    return f


def worst_case(plan: SweepPlan, search: Search | None = None, *, dims: list[Dim] | None = None,
               progress: bool = False) -> WorstCase:
    """The worst case of the plan's requirements (``plan.requirements``, texts of
    :mod:`twsbr_jax.sim.requirements`; their conjunction, no-fall always included; ``no-fall``
    where it has none) over the box of ``plan``'s axes (``dims``: a box of
    :class:`~twsbr_jax.study.box.Dim` instead, e.g. a scaled one), searched as ``search`` says.
    Everything is checked before anything is compiled."""
    from tqdm.auto import tqdm

    search = Search() if search is None else search
    plan, _ = plan_requirements(plan)
    inputs = plan_inputs(plan)
    box = inputs.box()
    dims = box if dims is None else dims
    method = search.method
    if method == "auto":
        method = "gradient" if any(d.kind != "set" for d in dims) and search.quantile is None else "cem"
    if method == "gradient" and search.quantile is not None:
        raise ValueError("the gradient method follows one noise realisation; a quantile over "
                         "realisations needs --method cem or random")
    ob = Objective(Evaluator(plan, inputs.fixed, dims), dims, search)
    history = History(ob, method)
    t0 = time.perf_counter()
    bar = tqdm(total=search.budget, unit="sim", desc=f"worst case ({method})", disable=not progress)

    def tick() -> None:
        bar.update(min(ob.simulations, search.budget) - bar.n)
        bar.set_postfix(best=f"{history.best[0]:.4g}")

    run_search(_strategy(method, dims, search, ob.ev.devices, np.random.default_rng(search.seed)), ob,
               history, tick)
    bar.close()
    best_u = history.best[1]
    if best_u is None:  # every method evaluates some points first
        raise RuntimeError("the worst-case search evaluated no point")
    # the gradient's values come from its own program: the worst point is re-run on the forward
    # one, with the simulation its steps left (none left: no step ran, its value is a forward one)
    rerun = method == "gradient" and ob.simulations < search.budget
    value = float(ob.evaluate(best_u[None, :])[0]) if rerun else history.best[0]
    spread = ob.spread(best_u) if ob.ev.noisy else None
    wall = time.perf_counter() - t0
    return WorstCase(bool(value < 0), value, ob.point(best_u), ob.simulations, history.first, ob.backward,
                     wall, method, pd.DataFrame(history.rows), best_u, spread,
                     _statement(value, method, history, ob.simulations))


def _statement(value: float, method: str, history: History, n: int) -> str:
    """What a search shows, in words."""
    if value < 0:
        return (f"violated: robustness {value:.4g} at the worst point found, first violation "
                f"after {history.first} of {n} simulations")
    if method == "random":
        return (f"no violation found in {n} uniform simulations: the violating share of the "
                f"box is below {3 / n:.3g} at 95 % confidence (rule of three)")
    m = sum(1 for r in history.rows if r["stage"] == "first")
    return (f"no violation found in {n} simulations ({method}, a local search: no "
            f"probability bound; its first generation of {m} points bounds nothing "
            f"beyond them)")


def save(result: WorstCase, plan, out, *, baseline: WorstCase | None = None,
         invocation: dict | None = None) -> dict:
    """Write the worst case into directory ``out``: ``worst_point.csv`` (a one-row sweep with its
    provenance, replayable by ``twsbr replay``), ``history.csv`` (every candidate, the random
    baseline's too), ``convergence.png`` and ``worst_case.json``. Returns the JSON record, its
    ``robustness`` that of the one-row sweep."""
    import json
    import pathlib

    _, requirements = plan_requirements(plan)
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
