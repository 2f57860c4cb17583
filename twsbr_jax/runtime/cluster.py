"""Dask distributed executors for sweeps and tunings (the ``dask`` extra), imported lazily.

:func:`open_executor` turns the command line's ``--scheduler`` / ``--scheduler-file`` into an
executor for ``sweep(..., executor=...)`` and ``tune(..., executor=...)``:

* ``local:N``: a ``LocalCluster`` of N worker processes on this machine, one thread each, bound
  to 127.0.0.1, no dashboard; each worker gets ``cores // N`` JAX host devices (at least 1; or
  ``TWSBR_WORKER_DEVICES`` of the driver's environment, when set) and, where its slice fits,
  its own slice of the cores, through its environment (``XLA_FLAGS``, ``JAX_PLATFORMS=cpu``,
  ``JAX_ENABLE_X64``, ``TWSBR_PIN_CORES``) and the preload :mod:`twsbr_jax.runtime.dask_worker`;
* ``tcp://HOST:PORT`` (or ``tls://``, ``HOST:PORT``): a running scheduler; its workers are
  configured where they are started (docs/scaling-out.md);
* a scheduler file (``dask scheduler --scheduler-file FILE``): the same, its address read there.

Bad input (``local:0``, a file that does not exist, an unreachable scheduler, Dask not
installed) is a ``ValueError`` raised before anything is computed.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pathlib
import re

from twsbr_jax.core import validate
from twsbr_jax.runtime.config import xla_flags_with_options

#: seconds to wait for a scheduler to answer before giving up
CONNECT_TIMEOUT_S = 10

_DEVICE_FLAG = re.compile(r"--xla_force_host_platform_device_count=\S*")


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ValueError("--scheduler needs Dask distributed, the dask extra: "
                         "pip install 'twsbr_jax[dask]'") from None
    return distributed


def parse_scheduler(scheduler: str | None = None, scheduler_file=None):
    """``("local", N)``, ``("address", ADDR)``, ``("file", PATH)`` or None; checks the text
    (and that Dask is installed) without starting or reaching anything."""
    if scheduler is not None and scheduler_file is not None:
        raise ValueError("give --scheduler or --scheduler-file, not both")
    if scheduler is None and scheduler_file is None:
        return None
    if scheduler_file is not None:
        path = pathlib.Path(scheduler_file)
        if not path.is_file():
            raise ValueError(f"scheduler file {str(path)!r} does not exist")
        _distributed()
        return ("file", str(path))
    text = str(scheduler).strip()
    if text.startswith("local:"):
        n = text[len("local:"):]
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"--scheduler local:N needs a whole number N >= 1 of worker processes, "
                             f"got {text!r}")
        _distributed()
        return ("local", int(n))
    m = re.fullmatch(r"(?:(tcp|tls)://)?([^\s:/]+|\[[0-9a-fA-F:]+\]):(\d{1,5})", text)
    if not m or not 0 < int(m.group(3)) < 65536:
        raise ValueError(f"--scheduler must be local:N, tcp://HOST:PORT or tls://HOST:PORT, got {text!r}")
    _distributed()
    return ("address", text if m.group(1) else f"tcp://{text}")


def worker_env(n_workers: int) -> dict:
    """The environment of each of ``n_workers`` local CPU workers (see the module docstring)."""

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    devices = max(cores // n_workers, 1)
    given = os.environ.get("TWSBR_WORKER_DEVICES")
    if given is not None:  # e.g. one-device workers on a bigger machine (tests/runtime/test_cluster.py)
        if not given.strip().isdigit() or int(given) < 1:
            raise ValueError(f"TWSBR_WORKER_DEVICES must be a whole number >= 1, got {given!r}")
        devices = int(given)
    flags = _DEVICE_FLAG.sub("", os.environ.get("XLA_FLAGS", "")).strip()
    return {"XLA_FLAGS": xla_flags_with_options(flags, devices=devices),
            "TWSBR_WORKER_DEVICES": str(devices), "JAX_PLATFORMS": "cpu",
            "JAX_ENABLE_X64": "1" if validate.x64_enabled() else "0",
            "OMP_NUM_THREADS": "1", "TWSBR_PIN_CORES": "1" if cores >= n_workers * devices else "0"}


@contextlib.contextmanager
def open_executor(scheduler: str | None = None, scheduler_file=None):
    """An executor (``client.get_executor()``) for the given scheduler, closed (and a local
    cluster shut down) on exit; None when neither is given (in-process)."""
    spec = parse_scheduler(scheduler, scheduler_file)
    if spec is None:
        yield None
        return
    distributed = _distributed()
    kind, value = spec
    with contextlib.ExitStack() as stack:
        # failures reach the caller as exceptions (one line on the command line), not as
        # Dask's logged tracebacks
        log = logging.getLogger("distributed")
        stack.callback(log.setLevel, log.level)
        log.setLevel(logging.CRITICAL)
        if kind == "local":
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=value, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, worker_dashboard_address=None, scheduler_port=0,
                silence_logs=logging.ERROR, env=worker_env(value),
                preload=["twsbr_jax.runtime.dask_worker"]))
            client = stack.enter_context(distributed.Client(cluster, set_as_default=False))
        else:
            where = {"address": value} if kind == "address" else {"scheduler_file": value}
            try:
                client = distributed.Client(**where, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            except (OSError, TimeoutError) as e:
                name = value if kind == "address" else f"the scheduler of {value}"
                why = " ".join(f"{type(e).__name__}: {e}".split())  # one line
                raise ValueError(f"cannot reach the Dask scheduler at {name} ({why})") from None
            stack.enter_context(client)
        yield client.get_executor()
