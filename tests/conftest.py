"""Settings of the test session, made once before JAX starts (as an entry point does): two JAX
host devices, so the sharded paths run on any CPU; the package's XLA:CPU options; float64."""

import jax

import twsbr_jax

twsbr_jax.configure_cpu(devices=2)
jax.config.update("jax_enable_x64", True)
