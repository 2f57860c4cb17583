"""Multi-start tuning (``tune(..., seeds=K)``, ``twsbr tune --seeds K``): K independent tunings,
one per task on an executor (or one after the other in this process), the best reported on a
common held-out set.

Tuning ``k`` (0..K-1) is the ordinary :func:`~twsbr_jax.tune` with training seed ``seed + k``:
its own draw of training plants (and noise), from the same initial gains. Every tuning is scored
on the same held-out plants, drawn from ``eval_seed`` (default ``seed + K``, beyond every training
seed; for K = 1 the usual ``seed + 1``). The best is the tuning whose tuned gains have the lowest
mean held-out cost (the training loss when the evaluation is skipped).

Output (``out``, held by one writer): ``seed-NNN/`` per tuning with its usual files and a
``result.npz`` written last (atomically) that marks it finished (data only, read without pickle:
:mod:`twsbr_jax.tuning.saved`), ``seeds.csv`` (one row per tuning), and the best tuning's
``tuned_gains.json``, ``tuning.csv``, ``tuning_eval.csv`` and ``tuning.png`` at the top. A rerun
with the same arguments loads the finished tunings and runs only the others (a damaged result
file is run again, with a warning; a ``result.pickle`` of an earlier version is refused, since
unpickling a file can run code); the driver writes every file, the workers only compute.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import pathlib
import pickle

import numpy as np

from twsbr_jax.core import validate
from twsbr_jax.core.types import Executor, StrPath
from twsbr_jax.io.store import guard_writes, output_lock
from twsbr_jax.study.chunks import run_on_executor
from twsbr_jax.tuning.loop import TuneResult, prepare_tuning, tune
from twsbr_jax.tuning.plan import TunePlan
from twsbr_jax.tuning.report import write_outputs
from twsbr_jax.tuning.saved import RESULT_FILE, DamagedResult, load_result, save_result

log = logging.getLogger(__name__)  # notes; the CLI prints them (cli/messages.py)


def _digest(plan) -> str:
    try:
        data = pickle.dumps(plan, protocol=4)
    except (pickle.PicklingError, AttributeError, TypeError):
        import cloudpickle

        data = cloudpickle.dumps(plan, protocol=4)
    return hashlib.sha256(data).hexdigest()


def finished(d: pathlib.Path, digest: str, template) -> TuneResult | None:
    """The tuning saved in ``d`` (``result.npz``) if it is the one of ``digest``, else None (none
    there, of other arguments, or damaged: then with a warning). ``ValueError`` (one line) for a
    ``result.pickle`` there: never unpickled, as unpickling a file can run code."""
    if (d / "result.pickle").exists():
        raise ValueError(f"{str(d / 'result.pickle')!r} is a pickled tuning result, which is not "
                         "read (unpickling a file can run code); delete it to run that tuning again")
    f = d / RESULT_FILE
    if not f.exists():
        return None
    try:
        saved_digest, result = load_result(f, template)
    except DamagedResult as e:
        log.warning("%s; running that tuning again", e)
        return None
    return result if saved_digest == digest else None


def tune_seed_task(plan):
    """One tuning (``tune(plan)``, in this process on its own devices), its arrays on the host."""
    import jax

    r = tune(plan)
    host = lambda t: jax.tree_util.tree_map(np.asarray, t)
    return r._replace(gains=host(r.gains), initial=host(r.initial))


def _score(r) -> float:
    if r.summary is not None:
        s = r.summary
        row = s[(s["split"] == "heldout") & (s["gains"] == "tuned")]
        if len(row):
            return float(row["mean_cost"].iloc[0])
    return float(r.meta["best_loss"])


def tune_seeds(plan, seeds: int, eval_seed: int, executor, out_dir, progress: bool):
    """The K tunings of ``plan`` from its seed on (see the module docstring), each evaluated on
    the held-out plants of ``eval_seed``; returns the best one's ``TuneResult``, its ``meta`` with
    the table of all of them."""
    import dataclasses

    import pandas as pd
    from tqdm.auto import tqdm

    seed = plan.seed
    evaluation = None if plan.evaluation is None else dataclasses.replace(plan.evaluation, seed=eval_seed)
    tasks = [dataclasses.replace(plan, seed=seed + k, evaluation=evaluation) for k in range(seeds)]
    digests = [_digest(t) for t in tasks]
    results: dict = {}
    todo = []
    for k in range(seeds):
        saved = None if out_dir is None else finished(out_dir / f"seed-{k:03d}", digests[k], plan.initial)
        if saved is None:
            todo.append(k)
        else:
            results[k] = saved
    if out_dir is not None and len(results):
        log.info("resuming %s: %d/%d tunings on disk", out_dir, len(results), seeds)
    bar = tqdm(total=seeds, initial=len(results), desc="tune seeds", unit="seed", disable=not progress)

    def save(k, r):
        if out_dir is not None:
            d = out_dir / f"seed-{k:03d}"
            with guard_writes(d):
                d.mkdir(exist_ok=True)
                write_outputs(r, d)
                if not save_result(d / RESULT_FILE, r, digests[k], plan.initial):
                    log.warning("%s: this tuning has no exact form on disk; a rerun runs it again", d)
        results[k] = r
        bar.update(1)

    if executor is None:
        for k in todo:
            save(k, tune_seed_task(tasks[k]))
    else:
        run_on_executor(executor, todo, lambda ex, k: ex.submit(tune_seed_task, tasks[k]), save,
                        max_in_flight=None)
    bar.close()
    held_out = all(r.summary is not None for r in results.values())
    table = pd.DataFrame([{"seed": seed + k, **({"heldout_mean_cost": _score(r)} if held_out else {}),
                           "initial_loss": r.meta["initial_loss"], "best_loss": r.meta["best_loss"],
                           "best_step": r.best_step, "seconds": r.seconds}
                          for k, r in sorted(results.items())])
    k_best = min(results, key=lambda k: (_score(results[k]), k))
    best = results[k_best]
    meta = dict(best.meta, seeds=seeds, best_seed=seed + k_best, eval_seed=eval_seed,
                multistart=table.drop(columns=["seconds"]).to_dict(orient="records"))
    best = best._replace(meta=meta)
    if out_dir is not None:
        with guard_writes(out_dir):
            table.to_csv(out_dir / "seeds.csv", index=False, float_format="%.10g")
        write_outputs(best, out_dir)
    return best


def tune_multistart(plan: TunePlan, *, seeds: int, executor: Executor | None = None,
                    out: StrPath | None = None, progress: bool = False,
                    invocation: dict | None = None) -> TuneResult:
    """``seeds`` independent tunings of ``plan`` (training seeds ``seed .. seed+K-1``) scored on
    one held-out set (its seed ``seed + K`` unless the plan's evaluation sets one), one task each on
    ``executor`` (anything with ``submit(fn, *args)``, e.g. a Dask ``client.get_executor()``) or
    one after the other here; returns the best on the held-out set, ``meta["multistart"]`` the
    table of all, and resumes the finished ones under ``out`` (this module)."""
    if not isinstance(plan, TunePlan):
        raise ValueError(f"tune_multistart takes a TunePlan (twsbr_jax.plan_tuning), got {type(plan).__name__}")
    seeds = validate.count("seeds", seeds)
    prep = prepare_tuning(plan, seeds=seeds)
    out_dir = None if out is None else validate.writable_dir(out)
    with output_lock(out_dir) if out_dir is not None else contextlib.nullcontext():
        return tune_seeds(plan, seeds, prep.eval_seed, executor, out_dir, progress)
