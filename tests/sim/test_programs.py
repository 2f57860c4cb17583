"""The one program cache (``twsbr_jax.sim.programs``): a program built once per key, the least
recently used dropped beyond the bound, and its compilations counted through ``jax.monitoring``
(the count the sweep tests read: tests/study/test_sweep.py).

Covers: twsbr_jax.sim.programs
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from twsbr_jax.sim import programs


def test_a_program_is_built_once_per_key():
    built = []

    def build():
        built.append(1)
        return jax.jit(lambda x: x + 1)

    key = ("test_programs", "once")
    a = programs.cached(key, build)
    assert programs.cached(key, build) is a and len(built) == 1
    assert float(a(jnp.float64(1.0))) == 2.0


def test_compilations_are_counted_per_program_and_signature():
    key = ("test_programs", "count")
    f = programs.cached(key, lambda: jax.jit(lambda x: jnp.sin(x) * 3.0))
    total = programs.compile_count()
    f(jnp.ones(3))
    assert programs.compile_count(key) == 1 and programs.compile_count() == total + 1
    f(jnp.zeros(3))  # new values, the same shape: nothing compiled
    assert programs.compile_count(key) == 1
    f(jnp.ones(4))  # a new shape: a new program
    assert programs.compile_count(key) == 2 and programs.compile_count() == total + 2
    jax.jit(lambda x: jnp.cos(x) * 5.0)(jnp.ones(3))  # compiled outside any cached program
    assert programs.compile_count() == total + 2
    assert programs.compile_count(("test_programs", "no such key")) == 0


def test_the_cache_is_bounded_least_recently_used_first(monkeypatch):
    monkeypatch.setattr(programs, "MAX_PROGRAMS", 2)
    programs.clear()
    built = []

    def get(i):
        return programs.cached(("test_programs", "bound", i), lambda: built.append(i) or jax.jit(lambda x: x))

    get(0), get(1), get(0)  # 0 now the most recently used
    get(2)  # drops 1
    assert programs.program_count() == 2 and built == [0, 1, 2]
    get(0), get(2)
    assert built == [0, 1, 2]  # both still held
    get(1)  # built again
    assert built == [0, 1, 2, 1] and programs.program_count() == 2
    programs.clear()
    assert programs.program_count() == 0
