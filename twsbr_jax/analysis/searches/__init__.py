"""The worst-case searches, each a strategy in the ask/tell shape (``twsbr_jax.analysis.search``)."""
