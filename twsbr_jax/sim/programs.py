"""The one cache of the package's compiled programs, and a count of their compilations.

A program is a function that runs jitted code: a ``jax.jit`` function, or one that calls jitted
functions (the slot pool over several devices, ``sharding.pool_program``). :func:`cached` builds
it once per hashable key (the controller, the program's configuration, the devices, ...) and
returns the same :class:`Program` for the same key afterwards, so that a sweep over new grid,
gain or parameter values of the same shapes reuses it and nothing is traced or compiled again.

**Bound.** The cache holds at most :data:`MAX_PROGRAMS` programs; beyond that the least recently
used one is dropped, its compiled executables freed with it (asked for again, it is built and
compiled again: its results are the same). :func:`program_count` is how many it holds now.

**Counting compilations.** JAX reports every XLA compilation (an executable compiled, or loaded
from its persistent cache) to the listeners of ``jax.monitoring`` as the duration event
``/jax/core/compile/backend_compile_duration``. One listener, registered when the first program
is built (importing the package registers nothing), counts the compilations that happen while a
cached program runs: each call of a :class:`Program` marks it current in a ``contextvars``
variable (threads that a program starts run in copies of its context: ``pool_program``), and a
compilation is counted against the current program. :func:`compile_count` is their number since
the process started, in all or for one key: one per new input signature per device the program
runs on; a call with arguments of the shapes, dtypes and devices already seen adds none (what
tests/study/test_sweep.py checks of a sweep over new values).
"""

from __future__ import annotations

import collections
import contextvars
import threading
from collections.abc import Callable, Hashable
from typing import Any

import jax

#: the most programs the cache holds (the least recently used beyond it is dropped)
MAX_PROGRAMS = 64

#: the ``jax.monitoring`` duration event of one XLA compilation (or persistent-cache load)
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


class Program:
    """A cached program: calling it calls the function built for its key, with the compilations
    made meanwhile counted against it (:attr:`compilations`)."""

    def __init__(self, key: Hashable, fn: Callable[..., Any]):
        self.key = key
        self.fn = fn
        self.compilations = 0  # XLA compilations made while it ran (one per signature and device)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        token = _CURRENT.set(self)
        try:
            return self.fn(*args, **kwargs)
        finally:
            _CURRENT.reset(token)

    def __repr__(self) -> str:
        return f"Program({self.key!r}, compilations={self.compilations})"


_CURRENT: contextvars.ContextVar[Program | None] = contextvars.ContextVar("twsbr_program", default=None)
_PROGRAMS: collections.OrderedDict[Hashable, Program] = collections.OrderedDict()
_LOCK = threading.Lock()
_TOTAL = [0]  # compilations of cached programs since the process started
_LISTENING = [False]


def _on_duration(event: str, duration_secs: float, **kwargs: Any) -> None:
    if event != COMPILE_EVENT:
        return
    program = _CURRENT.get()
    if program is None:
        return
    with _LOCK:
        program.compilations += 1
        _TOTAL[0] += 1


def _listen() -> None:
    with _LOCK:
        if _LISTENING[0]:
            return
        _LISTENING[0] = True
    jax.monitoring.register_event_duration_secs_listener(_on_duration)


def cached(key: Hashable, build: Callable[[], Callable[..., Any]]) -> Program:
    """The program stored under ``key``, built by ``build()`` (a function of no argument that
    returns the callable) the first time; the least recently used program is dropped when the
    cache holds more than :data:`MAX_PROGRAMS`."""
    with _LOCK:
        program = _PROGRAMS.get(key)
        if program is not None:
            _PROGRAMS.move_to_end(key)
            return program
    _listen()
    program = Program(key, build())
    with _LOCK:
        program = _PROGRAMS.setdefault(key, program)  # another thread's, if it came first
        _PROGRAMS.move_to_end(key)
        while len(_PROGRAMS) > MAX_PROGRAMS:
            _PROGRAMS.popitem(last=False)
    return program


def program_count() -> int:
    """How many programs the cache holds now (at most :data:`MAX_PROGRAMS`)."""
    with _LOCK:
        return len(_PROGRAMS)


def compile_count(key: Hashable | None = None) -> int:
    """The XLA compilations made while cached programs ran, since the process started; with
    ``key``, those of the program held under ``key`` only (0 if none is held)."""
    with _LOCK:
        if key is None:
            return _TOTAL[0]
        program = _PROGRAMS.get(key)
        return 0 if program is None else program.compilations


def clear() -> None:
    """Drop every program (the next call of each key builds and compiles it again); the total of
    :func:`compile_count` keeps counting."""
    with _LOCK:
        _PROGRAMS.clear()
