"""Writing a file whole or not at all: a temporary file beside it, fsynced, then renamed over it
(``os.replace``), and the directory fsynced."""

from __future__ import annotations

import contextlib
import errno
import os
import pathlib
import signal


def kill_at(point: str, i: int) -> None:
    spec = os.environ.get("TWSBR_FAULT")
    if spec and spec == f"{point}:{i}":
        os.kill(os.getpid(), signal.SIGKILL)


def atomic_write(path: pathlib.Path, data: bytes, fault_chunk: int | None = None) -> None:
    tmp = path.with_name(path.name + ".tmp")
    fault = os.environ.get("TWSBR_FAULT") if fault_chunk is not None else None
    try:
        with open(tmp, "wb") as f:
            if fault in (f"mid_write:{fault_chunk}", f"enospc:{fault_chunk}"):
                f.write(data[: len(data) // 2])
                f.flush()
                os.fsync(f.fileno())
                if fault.startswith("enospc"):
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp))
                os.kill(os.getpid(), signal.SIGKILL)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if fault_chunk is not None:
            kill_at("before_rename", fault_chunk)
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
