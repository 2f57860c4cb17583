"""``python -m twsbr_jax``: the ``twsbr`` command line."""

from .cli import main

raise SystemExit(main())
