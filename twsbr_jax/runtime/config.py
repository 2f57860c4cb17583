"""Process configuration, for entry points only: importing the package changes nothing.

JAX reads ``XLA_FLAGS`` once, when its first backend starts, so the settings here must be made
before anything is computed. The ``twsbr`` command line calls :func:`configure_cpu` and enables
float64 first thing; a script that wants the same does::

    import jax
    import twsbr_jax

    twsbr_jax.configure_cpu()                      # a host device per core, the XLA:CPU options
    jax.config.update("jax_enable_x64", True)      # float64 (the reference results are float64)

On a machine whose default backend is a GPU (``pip install twsbr_jax[gpu]``) the same call is
harmless: it sets nothing through ``jax.config`` and adds to ``XLA_FLAGS`` only what the CPU
client reads -- ``--xla_force_host_platform_device_count`` (the host platform's devices),
``--xla_cpu_*`` flags, and ``xla_cpu_*`` keys of ``xla_backend_extra_options``, which XLA's
other backends neither consume nor hand to LLVM (keys starting with ``xla_`` are kept from it,
``xla/service/llvm_ir/llvm_command_line_options.h``). ``tests/cli/test_conventions.py`` checks
that every setting is one of these. ``JAX_PLATFORMS=cpu`` forces the CPU on such a machine.
"""

from __future__ import annotations

import os

from twsbr_jax.core import validate

#: XLA:CPU options :func:`configure_cpu` sets: backend options, then ordinary flags. None changes
#: the operations computed; multi-output fusion can change their rounding (results agree to
#: round-off with and without it). What each gained: benchmarks/README.md.
#:
#: * ``xla_cpu_use_multi_output_fusion`` (off by default): without it every leaf of the scan carry
#:   is produced by its own loop fusion, each recomputing the shared part of the step (RK4 stages,
#:   trigonometry) that feeds it; with it XLA merges sibling fusions into multi-output loops.
#: * ``xla_cpu_disable_tiled_emitter``: the default tiled emitter writes each 16-element tile of an
#:   elementwise loop through a stack buffer and a ``memcpy``; the plain loop emitter stores
#:   directly.
#: * ``--xla_cpu_prefer_vector_width=512``: lets LLVM use 512-bit vectors where the CPU has them
#:   (AVX-512; elsewhere it has no effect).
XLA_CPU_BACKEND_OPTIONS = ("xla_cpu_use_multi_output_fusion", "xla_cpu_disable_tiled_emitter")
XLA_CPU_FLAGS = ("--xla_cpu_prefer_vector_width=512",)

_DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"


def xla_flags_with_options(flags: str, *, devices: int | None = None,
                           xla_options: bool = True) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with this package's settings added.

    Whatever ``flags`` already sets wins: backend options are left alone when it sets
    ``xla_backend_extra_options`` (XLA takes one list), a flag when it names it, the device count
    when it names one. ``TWSBR_XLA_CPU_TUNING=0`` in the environment adds no XLA option."""
    add = []
    if devices is not None and _DEVICE_COUNT_FLAG.lstrip("-") not in flags:
        add.append(f"{_DEVICE_COUNT_FLAG}={int(devices)}")
    if xla_options and os.environ.get("TWSBR_XLA_CPU_TUNING", "1") != "0":
        if "xla_backend_extra_options" not in flags:
            add.append("--xla_backend_extra_options=" + ",".join(XLA_CPU_BACKEND_OPTIONS))
        add += [f for f in XLA_CPU_FLAGS if f.split("=")[0].lstrip("-") not in flags]
    return " ".join([flags, *add]).strip()


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - jax reorganised; assume not started
        return False
    check = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(check()) if check is not None else False


def configure_cpu(devices: int | None = None, *, xla_options: bool = True) -> None:
    """Configure this process for twsbr_jax on the CPU; call it before JAX computes anything.

    * ``devices``: JAX host devices to expose (default: one per CPU core), so that sweeps shard
      their sample axis over the cores (``--xla_force_host_platform_device_count``);
    * ``xla_options``: the XLA:CPU options of :data:`XLA_CPU_BACKEND_OPTIONS` and
      :data:`XLA_CPU_FLAGS` (faster, same results to round-off; ``benchmarks/README.md``).

    Settings already in ``XLA_FLAGS`` are kept (:func:`xla_flags_with_options`), and calling it
    twice changes nothing more. Raises ``RuntimeError`` when a JAX backend has already started
    and the settings would change, since XLA would silently ignore them."""
    devices = validate.count("devices", (os.cpu_count() or 1) if devices is None else devices)
    flags = os.environ.get("XLA_FLAGS", "")
    new = xla_flags_with_options(flags, devices=devices, xla_options=xla_options)
    if new == flags:
        return
    if _backend_started():
        raise RuntimeError("twsbr_jax.configure_cpu() must be called before JAX starts its "
                           "backend (before the first computation): XLA reads XLA_FLAGS once")
    os.environ["XLA_FLAGS"] = new

