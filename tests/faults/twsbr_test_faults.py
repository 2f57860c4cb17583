"""The tests' fault points, put into the library from outside it: the library has no fault
hooks, and this module wraps its functions to kill, fail or stall a process at a chosen point.

A fault is a text ``POINT:ARG``:

* ``mid_write:<chunk>``: half of that chunk's temporary file is written and flushed, then the
  process is killed (SIGKILL);
* ``enospc:<chunk>``: half of it is written and flushed, then the write fails with ``ENOSPC``
  (a full disk);
* ``before_rename:<chunk>``: the temporary file is whole, the process is killed before it is
  renamed;
* ``after_save:<chunk>``: the process is killed once the chunk is saved;
* ``hold_after_lock:<seconds>[:<file>]``: the process sleeps just after taking an output lock
  (until ``<file>`` exists, if given), holding it;
* ``worker_kill:<chunk>:<marker>``: the process computing that chunk as a task (a Dask worker)
  kills itself once its rows are computed, the first time only (it creates ``<marker>``), so
  that the task's rerun completes.

Where: :func:`install` in this process (``helpers.fault_injected``); in a subprocess, the
environment variable :data:`ENV` with this folder first on ``PYTHONPATH``
(``helpers.subprocess_env(fault=...)``): ``sitecustomize.py`` here installs it at start-up, in
every Python process started so, Dask's worker processes included (they inherit the
environment). A module of the library that is not imported yet is patched when it is.

What is wrapped: ``ChunkStore.save`` (which chunk is being saved, ``after_save``), the store's
temporary-file write ``twsbr_jax.io.files.write_synced`` while a chunk is saved (``mid_write``,
``enospc``, ``before_rename``), ``output_lock.acquire`` and ``twsbr_jax.study.chunks.sweep_chunk_task``
(as itself: a task sent by reference runs the worker's wrapped one).
"""

from __future__ import annotations

import contextlib
import errno
import functools
import importlib.abc
import os
import signal
import sys
import threading
import time

#: the environment variable that names a subprocess's fault
ENV = "TWSBR_TEST_FAULT"

_STATE = threading.local()  # .chunk: the chunk that ChunkStore.save is writing in this thread


def _kill() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _wrap_save(module, chunk: int, kill_after: bool):
    original = module.ChunkStore.save

    @functools.wraps(original)
    def save(self, i, *args, **kw):
        _STATE.chunk = i
        try:
            original(self, i, *args, **kw)
        finally:
            _STATE.chunk = None
        if kill_after and i == chunk:
            _kill()

    return module.ChunkStore, "save", save


def _wrap_write(module, point: str, chunk: int):
    original = module.write_synced

    @functools.wraps(original)
    def write_synced(path, data):
        if getattr(_STATE, "chunk", None) != chunk:
            return original(path, data)
        if point == "before_rename":
            original(path, data)
            _kill()
        original(path, data[: len(data) // 2])
        if point == "enospc":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        _kill()

    return module, "write_synced", write_synced


def _wrap_acquire(module, seconds: float, release: str):
    original = module.output_lock.acquire

    @functools.wraps(original)
    def acquire(self):
        fresh = self.file not in module._HELD  # not nested in a lock this process holds
        original(self)
        if fresh:
            end = time.monotonic() + seconds
            while time.monotonic() < end and not (release and os.path.exists(release)):
                time.sleep(0.02)

    return module.output_lock, "acquire", acquire


def _wrap_task(module, chunk: int, marker: str):
    original = module.sweep_chunk_task

    @functools.wraps(original)  # its name too: pickled by reference, it is the worker's
    def sweep_chunk_task(digest, payload, i, *args, **kw):
        result = original(digest, payload, i, *args, **kw)
        if i == chunk:
            try:
                os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                return result
            _kill()
        return result

    return module, "sweep_chunk_task", sweep_chunk_task


_STORE, _FILES, _CHUNKS = "twsbr_jax.io.store", "twsbr_jax.io.files", "twsbr_jax.study.chunks"


def patches(spec: str) -> list[tuple[str, callable]]:
    """``(module name, make)`` for the fault ``spec``: ``make(module)`` gives ``(owner, name,
    wrapper)``. ``ValueError`` for a text that names no fault."""
    point, _, arg = spec.partition(":")
    try:
        if point in ("mid_write", "enospc", "before_rename"):
            chunk = int(arg)
            return [(_STORE, lambda m: _wrap_save(m, chunk, False)),
                    (_FILES, lambda m: _wrap_write(m, point, chunk))]
        if point == "after_save":
            chunk = int(arg)
            return [(_STORE, lambda m: _wrap_save(m, chunk, True))]
        if point == "hold_after_lock":
            seconds, _, release = arg.partition(":")
            return [(_STORE, lambda m: _wrap_acquire(m, float(seconds), release))]
        if point == "worker_kill":
            chunk, marker = arg.split(":", 1)
            return [(_CHUNKS, lambda m: _wrap_task(m, int(chunk), marker))]
    except ValueError:
        pass
    raise ValueError(f"not a fault: {spec!r}")


def install(spec: str):
    """Install the fault ``spec`` in this process (modules not imported yet: when they are);
    returns a function that removes it."""
    undo = []

    def apply(module, make):
        owner, name, wrapper = make(module)
        undo.append((owner, name, owner.__dict__[name]))
        setattr(owner, name, wrapper)

    waiting = []
    for name, make in patches(spec):
        module = sys.modules.get(name)
        if module is not None:
            apply(module, make)
        else:
            waiting.append((name, functools.partial(apply, make=make)))
            _after_import(*waiting[-1])

    def uninstall():
        for name, callback in waiting:
            with contextlib.suppress(KeyError, ValueError):
                _HOOK.pending[name].remove(callback)
        for owner, name, value in reversed(undo):
            setattr(owner, name, value)
        undo.clear()

    return uninstall


@contextlib.contextmanager
def installed(spec: str):
    """The fault ``spec`` in this process for the ``with`` block."""
    uninstall = install(spec)
    try:
        yield
    finally:
        uninstall()


class _Loader(importlib.abc.Loader):
    """A module's own loader, then ``callbacks(module)``."""

    def __init__(self, loader, callbacks):
        self._loader, self._callbacks = loader, callbacks

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        self._loader.exec_module(module)
        for callback in self._callbacks:
            callback(module)

    def __getattr__(self, name):  # get_source, get_filename, ... of the real loader
        return getattr(self._loader, name)


class _AfterImport(importlib.abc.MetaPathFinder):
    """Runs callbacks on a module once it is imported (first on ``sys.meta_path``; finds
    nothing itself: the finders after it do)."""

    def __init__(self):
        self.pending: dict[str, list] = {}

    def find_spec(self, name, path=None, target=None):
        if name not in self.pending:
            return None
        for finder in sys.meta_path:
            find = getattr(finder, "find_spec", None)
            if finder is self or find is None:
                continue
            spec = find(name, path, target)
            if spec is not None and spec.loader is not None:
                spec.loader = _Loader(spec.loader, self.pending.pop(name))
                return spec
        return None


_HOOK = _AfterImport()


def _after_import(name: str, callback) -> None:
    if _HOOK not in sys.meta_path:
        sys.meta_path.insert(0, _HOOK)
    _HOOK.pending.setdefault(name, []).append(callback)
