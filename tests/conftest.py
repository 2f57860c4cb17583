"""Settings of the test session, made once before JAX starts (as an entry point does): two JAX
host devices, so the sharded paths run on any CPU; the package's XLA:CPU options; float64."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import jax  # noqa: E402

import twsbr_jax  # noqa: E402

twsbr_jax.configure_cpu(devices=2)
jax.config.update("jax_enable_x64", True)
