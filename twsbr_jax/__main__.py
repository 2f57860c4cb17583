"""``python -m twsbr_jax``: the ``twsbr`` command line (``twsbr_jax.cli``).

An entry point, as ``twsbr_jax/cli/__main__.py`` is (``python -m twsbr_jax.cli``): it runs the
command line when Python runs it, and no module of the package imports it.
"""

from twsbr_jax.cli import main

if __name__ == "__main__":  # run by Python, not imported (a package walk imports every module)
    raise SystemExit(main())
