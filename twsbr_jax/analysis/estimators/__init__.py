"""The fall-probability estimators (``mc``, ``subset``, ``ce``: ``twsbr_jax.analysis.rare``),
each on a :class:`~twsbr_jax.analysis.estimators.sampler.NormalSampler`."""
