"""Writing a file whole or not at all: a temporary file beside it, fsynced, then renamed over it
(``os.replace``), and the directory fsynced."""

from __future__ import annotations

import contextlib
import os
import pathlib


def write_synced(path: pathlib.Path, data: bytes) -> None:
    """Write ``data`` to ``path`` and flush it to disk (:func:`atomic_write`'s temporary file)."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write(path: pathlib.Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        write_synced(tmp, data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)  # never leave a partial temporary file behind
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        os.fsync(dfd)
        os.close(dfd)
    except OSError:
        pass
