"""Measured optimisations of the hot loop, kept apart from the model they compute.

The model reads as the paper's equations in ``plant.py``, ``reference.py``, ``kinematic.py`` and
``controllers/``; the closed loop (``rollout.py``) runs these faster forms of some of them
instead. Each computes the same quantities as its readable counterpart, to round-off, and each
has an equality test in ``tests/fast/test_fastpath.py``. What each one gained, and how it was
measured, is in ``benchmarks/README.md``.

=================================  ================================================  ==========
fast form                          readable counterpart                              test
=================================  ================================================  ==========
:func:`trig.sincos`                ``jnp.sin``, ``jnp.cos`` (scalar libm calls)       1-1.5 eps
:func:`rk4.paper_rk4`              ``integrators.rk4(plant.paper_dynamics, dt)``      1e-15
:func:`loop.reference_and_rate`    :func:`twsbr_jax.model.reference.reference_and_rate`     1e-14
:func:`loop.split_leaves`          the gains pytree itself (split, then rebuilt)      exact
:func:`loop.lqr_output`            :func:`twsbr_jax.control.lqr.output`           1e-12
=================================  ================================================  ==========
"""
