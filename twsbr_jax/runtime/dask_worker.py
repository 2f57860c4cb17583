"""Worker settings for Dask: ``dask worker --preload twsbr_jax.runtime.dask_worker ...``.

A preload runs in the worker process when the worker starts, before any task, so JAX's
settings are made from the worker's environment before JAX starts its backend (never from
inside a task, where they would come too late):

* ``TWSBR_WORKER_DEVICES``: JAX host devices of a CPU worker (default: one per core it may use);
  with the package's XLA:CPU options (``twsbr_jax.configure_cpu``; ``TWSBR_XLA_CPU_TUNING=0``
  turns them off). Settings already in ``XLA_FLAGS`` win.
* ``JAX_PLATFORMS`` (``cpu``, ``cuda``): read by JAX itself; on a GPU worker nothing else is set.
* ``JAX_ENABLE_X64`` (default ``1`` here, as the ``twsbr`` command line runs float64).
* ``TWSBR_PIN_CORES=1`` (``--scheduler local:N`` sets it): worker ``j`` (its Dask name) runs on
  its own ``TWSBR_WORKER_DEVICES`` cores of the machine (``sched_setaffinity``), so that N workers
  share the cores as N slices rather than by the scheduler of the OS.
* ``JAX_COMPILATION_CACHE_DIR``: JAX's persistent compilation cache, best on node-local disk, so
  a restarted worker loads the sweep's programs instead of compiling them again.

This module imports neither Dask nor, at import, JAX.
"""

from __future__ import annotations

import os
from typing import Any, cast

from twsbr_jax.runtime.config import configure_cpu


def configure_worker() -> None:
    """Apply the settings above to this process (idempotent; before its first computation)."""
    import jax

    x64 = os.environ.get("JAX_ENABLE_X64", "1").lower() not in ("0", "false", "")
    jax.config.update("jax_enable_x64", x64)
    platforms = os.environ.get("JAX_PLATFORMS", "")
    if platforms in ("", "cpu"):
        n: str | int | None = os.environ.get("TWSBR_WORKER_DEVICES")
        if n is None:
            n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        configure_cpu(int(cast("str | int", n)))  # os.cpu_count() is None only where it cannot tell


def pin_cores(index: int, count: int) -> list[int]:
    """Bind every thread of this process to the ``index``-th slice of ``count`` of its cores."""
    cores = sorted(os.sched_getaffinity(0))
    start = (index * count) % len(cores)
    mine = (cores + cores)[start:start + min(count, len(cores))]
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), mine)
        except OSError:  # a thread that has just ended
            pass
    return mine


def dask_setup(worker=None) -> None:  # the hook Dask calls for --preload
    name: Any = getattr(worker, "name", None)  # a worker's name: a number or a string
    if (os.environ.get("TWSBR_PIN_CORES") == "1" and hasattr(os, "sched_setaffinity")
            and str(name).isdigit()):
        pin_cores(int(name), int(os.environ.get("TWSBR_WORKER_DEVICES", "1")))
    configure_worker()
