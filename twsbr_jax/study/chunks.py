"""Sweep chunks as independent tasks on an executor (``sweep(..., executor=...)``).

An *executor* is anything with ``submit(fn, *args) -> concurrent.futures.Future``: a
``concurrent.futures`` pool, or a Dask cluster's ``client.get_executor()`` (``twsbr_jax.runtime.cluster``
makes one from ``--scheduler``). Nothing here imports Dask.

**One chunk = one task**: :func:`sweep_chunk_task`, a module-level function, gets the chunk's
sample rows and the sweep's *plan* (controller, configuration, gains, scenario, axes: everything
but the rows) as pickled bytes with their digest. A worker unpickles a plan once and keeps it
(:data:`_PLANS`), so every later chunk of the sweep reuses the same objects and therefore the
program compiled for them (``twsbr_jax.sim.programs``' cache); jitted functions are never sent. Devices are
the worker's own (``jax.local_devices()``, resolved inside the task): ``jax.Device`` objects do
not pickle, and a worker's JAX settings come from its environment (``twsbr_jax.runtime.dask_worker``).

**The driver owns the store** (:func:`run_on_executor`): it submits only the chunks that are not
complete, keeps at most ``max_in_flight`` of them in flight, saves each result as it arrives
(atomically, checksummed, ``ChunkStore.save``) and drops it. A chunk that runs twice (a worker
lost mid-task and its task rerun by the scheduler) gives the same rows, written once. Each chunk
records the backend and versions it was computed with (:func:`chunk_meta`); the store refuses a
sweep that mixes backends.

**Who computed what** is told by the task itself, not guessed by the driver: each task returns,
beside its rows, the record of the worker that ran it (:func:`worker_record`: its Dask address
and name, and ``_provenance.devices_record`` of the devices it used: JAX platform, device kind
and count, CPU model, host). The chunk's file header gains ``worker=ADDRESS``, and the sweep's
provenance a ``workers`` list (``_provenance.workers_section``); neither changes the CSV's
bytes (the headers are not part of the output).
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import hashlib
import pickle
import sys
from typing import NamedTuple

from twsbr_jax.core import validate
from twsbr_jax.core.version import __version__
from twsbr_jax.io.provenance import devices_record, workers_section
from twsbr_jax.io.store import part_bytes, to_csv_bytes
from twsbr_jax.sim.sharding import local_devices
from twsbr_jax.study.batch import ChunkJob, run_chunk

_PLANS: collections.OrderedDict = collections.OrderedDict()  # digest -> TaskPlan, per process
_MAX_PLANS = 8


class ClusterError(RuntimeError):
    """A task failed on the executor for a reason other than bad input (a worker lost more
    times than the scheduler retries, the scheduler gone); the chunks saved are kept."""


class TaskPlan(NamedTuple):
    """What every chunk of one sweep shares (the arguments of ``twsbr_jax.study.batch.run_chunk`` but rows)."""

    job: ChunkJob  # its dtype None: the worker's own, from ``dtype``
    dtype: str  # "float32" or "float64"
    devices: int | None  # devices per worker (None: all of the worker's)
    kw: dict  # chunk, slots


def pack(plan: TaskPlan) -> tuple[str, bytes]:
    """``(digest, payload)`` of a plan: plain pickle where it can (built-in controllers pickle by
    reference), else cloudpickle (a user's controller defined in a script or notebook)."""
    try:
        payload = pickle.dumps(plan, protocol=pickle.HIGHEST_PROTOCOL)
    except (pickle.PicklingError, AttributeError, TypeError):
        import cloudpickle

        payload = cloudpickle.dumps(plan, protocol=pickle.HIGHEST_PROTOCOL)
    return hashlib.sha256(payload).hexdigest(), payload


def _plan(digest: str, payload: bytes) -> TaskPlan:
    plan = _PLANS.get(digest)
    if plan is None:
        plan = _PLANS[digest] = pickle.loads(payload)
        while len(_PLANS) > _MAX_PLANS:
            _PLANS.popitem(last=False)
    _PLANS.move_to_end(digest)
    return plan


def chunk_meta(devices) -> dict:
    """The backend and versions a chunk is computed with, as its file header records them."""
    import jax

    return {"backend": devices[0].platform, "jax": jax.__version__, "twsbr": __version__}


def _this_worker() -> tuple[str | None, str | None]:
    """``(address, name)`` of the Dask worker running the current task, ``(None, None)``
    elsewhere (a thread pool, in-process). Imports nothing: Dask is loaded on a worker."""
    distributed = sys.modules.get("distributed")
    if distributed is None:
        return None, None
    try:
        w = distributed.get_worker()
    except (ValueError, AttributeError):  # not inside a Dask task
        return None, None
    name = getattr(w, "name", None)
    return str(w.address), None if name is None else str(name)


def worker_record(devices) -> dict:
    """The worker that computes a chunk, as it sees itself: its Dask ``address`` and ``name``
    (None outside Dask) and ``_provenance.devices_record(devices)``."""
    address, name = _this_worker()
    return {"address": address, "name": name, **devices_record(devices)}


def sweep_chunk_task(digest: str, payload: bytes, i: int, rows, form: str | None = None):
    """Compute chunk ``i`` (its sample ``rows``) of the sweep ``payload`` on this process's
    devices; returns ``(rows with every metric, chunk_meta, worker_record)``, the rows as the
    store's file body with ``form`` (``"csv"``: a CSV chunk's, ``"parquet"``: a dataset's part;
    formatted here, not by the driver: formatting is the largest part of a chunk's cost to the
    driver). ``chunk_meta`` holds ``worker=ADDRESS`` (no
    whitespace: it goes in the chunk file's header) when a Dask worker ran it."""
    plan = _plan(digest, payload)
    try:
        dtype = validate.dtype(plan.dtype)
        devices = local_devices(plan.devices)
    except ValueError as e:
        raise ValueError(f"on a worker: {e} (start workers with --preload twsbr_jax.runtime.dask_worker, "
                         "docs/scaling-out.md)") from None
    df = run_chunk(plan.job._replace(dtype=dtype), rows, devices=devices, **plan.kw)
    if form == "csv":
        df = to_csv_bytes(df)
    elif form == "parquet":
        df = part_bytes(df)
    who = worker_record(devices)
    meta = chunk_meta(devices)
    if who["address"] is not None:
        meta["worker"] = "".join(who["address"].split())
    return df, meta, who


def run_sweep_tasks(executor, plan: TaskPlan, todo, rows_of, save, form: str | None,
                    max_in_flight: int | None = None) -> list[dict]:
    """Chunks ``todo`` of a sweep as :func:`sweep_chunk_task` tasks on ``executor`` (rows
    ``rows_of(i)``), each result handed to ``save(i, rows, meta)`` as it arrives; returns the
    ``workers`` of the provenance (``_provenance.workers_section``) for the chunks computed."""
    digest, payload = pack(plan)
    seen = []

    def submit(ex, i):
        return ex.submit(sweep_chunk_task, digest, payload, i, rows_of(i), form)

    def on_result(i, result):
        rows, meta, who = result
        save(i, rows, meta)
        seen.append(who)

    run_on_executor(executor, todo, submit, on_result, max_in_flight)
    return workers_section(seen)


def default_in_flight(executor) -> int:
    """Twice the executor's worker threads (Dask: asked of the scheduler, so workers that join
    later count), at least 2."""
    client = getattr(executor, "_client", None)
    n = None
    if client is not None and hasattr(client, "nthreads"):
        try:
            n = sum(client.nthreads().values())
        except Exception:  # the scheduler is gone: the futures will say so
            n = None
    if n is None:
        n = getattr(executor, "_max_workers", None) or 2
    return max(2 * int(n), 2)


def run_on_executor(executor, todo, submit, on_result, max_in_flight: int | None = None) -> None:
    """Submit ``submit(executor, i)`` for each ``i`` of ``todo``, at most ``max_in_flight``
    (default :func:`default_in_flight`, re-read as workers come and go) at once, and hand each
    result to ``on_result(i, result)`` as it arrives, in completion order. A task's
    ``ValueError`` (bad input, a backend mix) is raised as it is; another failure becomes
    :class:`ClusterError`. Tasks still in flight are cancelled when this returns or raises."""
    pending = iter(todo)
    running: dict = {}
    exhausted = False
    try:
        while True:
            limit = max_in_flight or default_in_flight(executor)
            while not exhausted and len(running) < limit:
                i = next(pending, None)
                if i is None:
                    exhausted = True
                    break
                running[submit(executor, i)] = i
            if not running:
                return
            done, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
            for f in sorted(done, key=running.__getitem__):  # every finished future is running
                i = running.pop(f)
                try:
                    result = f.result()
                except ValueError:
                    raise
                except (Exception, cf.CancelledError) as e:
                    why = " ".join(f"{type(e).__name__}: {e}".split())  # one line
                    if isinstance(e, cf.CancelledError):
                        why = "cancelled: the scheduler is gone, or it cancelled the task"
                    raise ClusterError(f"chunk {i} failed on the cluster ({why}); the chunks saved "
                                       "are kept, rerun the same command to resume") from e
                on_result(i, result)
                del result, f
    finally:
        for f in running:
            f.cancel()
