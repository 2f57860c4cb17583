"""The command line's messages: the library's ``logging`` records (logger ``twsbr_jax`` and its
children) printed as ``twsbr: message`` on stderr, and ``--quiet``.

The library only logs (a ``NullHandler`` on ``twsbr_jax``, nothing configured at import); the
command line attaches one handler while :func:`cli_logging` is active and removes it afterwards,
so calling :func:`twsbr_jax.cli.main` in a process leaves its logging as it found it. Records
are written through ``tqdm.write`` so that they do not break a progress bar.

Levels: ``INFO`` for notes (a sweep resuming from its chunks on disk, ...), ``WARNING`` for
things that went wrong and were handled (a damaged chunk recomputed, ...). ``--quiet`` shows
warnings only and switches the progress bars off; errors and each command's result lines are
printed by the command line itself and stay.
"""

from __future__ import annotations

import contextlib
import logging
import sys

LOGGER = "twsbr_jax"

_quiet = False


def quiet() -> bool:
    """``--quiet`` is in force (no progress bars, no notes)."""
    return _quiet


class _StderrHandler(logging.Handler):
    """``twsbr: message`` on the current ``sys.stderr`` (looked up per record)."""

    def __init__(self, level):
        super().__init__(level)
        self.setFormatter(logging.Formatter("twsbr: %(message)s"))

    def emit(self, record):
        try:
            msg = self.format(record)
            from tqdm.auto import tqdm

            tqdm.write(msg, file=sys.stderr)
        except Exception:  # pragma: no cover - logging's own convention
            self.handleError(record)


@contextlib.contextmanager
def cli_logging(quiet: bool = False):
    """While active: records of ``twsbr_jax`` at INFO (WARNING when ``quiet``) go to stderr."""
    global _quiet
    logger = logging.getLogger(LOGGER)
    level = logging.WARNING if quiet else logging.INFO
    handler = _StderrHandler(level)
    old_level, old_quiet = logger.level, _quiet
    logger.addHandler(handler)
    logger.setLevel(level)
    _quiet = bool(quiet)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)
        _quiet = old_quiet
