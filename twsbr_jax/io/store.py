"""Resumable, crash-safe sweep output, with one writer per output.

Beside ``OUT`` lives ``OUT.parts/``: a ``manifest.json`` with the sweep's arguments and one file
per finished chunk. A chunk file is written to a temporary name, flushed to disk, then renamed,
so a file under its final name is whole; its first line carries the SHA-256 and row count of the
CSV body after it, so a truncated or corrupted chunk is detected on reading and recomputed, never
read as data, and the backend and versions it was computed with (``backend=cpu jax=0.10.2
twsbr=0.1.0``): a chunk from another backend than those already on disk is refused. When every
chunk is there, ``OUT`` is assembled from the chunk bodies (same bytes whether or not the sweep
was interrupted), written the same atomic way, and the parts removed.

Floats are written with 17 significant digits, so every float64 value round-trips exactly.

One writer per output: :func:`output_lock` takes ``fcntl.flock(LOCK_EX | LOCK_NB)`` on the lock
file ``PATH.lock`` (for a sweep: ``OUT.lock``), and a second writer is refused at once with a
``ValueError`` naming the holder's pid (written into the lock file). The lock file sits beside
``OUT`` and ``OUT.parts/``, not inside ``OUT.parts/``: the final assembly ``rmtree``s the parts
(and ``fresh`` does too), and a lock file inside them would vanish while its holder is still
writing -- a second process could then create a new one, lock it and write a manifest that the
first one's ``rmtree`` removes. Outside, the lock is held from before the manifest is read until
after the parts are gone. The holder unlinks the lock file while still holding it, so no litter
stays behind; an acquirer therefore checks after locking that the path still names the file it
locked, and otherwise retries. The OS drops a flock when its holder dies, so a killed run leaves
at most an unlocked lock file, never a stale lock. The lock file is opened read-only (the pid is
written through a second, short-lived descriptor) so that holding it does not keep a file system
busy. Within one process, the same path taken again by the same thread nests (counted, released
by the outermost holder); another thread is refused like another process.

Write failures: an ``OSError`` while writing the manifest, a chunk, the final file or the lock
becomes :class:`WriteError` (a ``RuntimeError``, so the CLI reports it in one line instead of a
traceback), the temporary file is removed and the chunks already on disk are kept for a rerun.
:func:`guard_writes` does the same conversion for other outputs (``tune`` files, figures).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import json
import logging
import os
import pathlib
import shutil
import threading
import time
import weakref

import pandas as pd

from twsbr_jax.io import provenance as _provenance
from twsbr_jax.io.files import atomic_write
from twsbr_jax.io.provenance import DATASET_METADATA, check_environment

FLOAT_FORMAT = "%.17g"

log = logging.getLogger(__name__)  # notes and warnings; the CLI prints them (cli/messages.py)


class WriteError(RuntimeError):
    """An output could not be written (disk full, read-only, no permission, directory gone).

    Not a ``ValueError`` (the arguments were fine) nor an ``OSError`` (the CLI reports it in one
    line, exit 1). ``kept=(K, M)`` adds how many of a sweep's chunks survive for a rerun.
    """

    def __init__(self, path, reason: str, kept: tuple[int, int] | None = None):
        self.path, self.reason, self.kept = str(path), reason, kept
        msg = f"cannot write {path}: {reason}"
        if kept is not None:
            msg += f"; {kept[0]} of {kept[1]} chunks are kept, rerun the same command to resume"
        super().__init__(msg)

    def __reduce__(self):  # picklable despite the custom signature
        return type(self), (self.path, self.reason, self.kept)


def _reason(e: OSError) -> str:
    return e.strerror or str(e)


@contextlib.contextmanager
def guard_writes(path):
    """Turn an ``OSError`` raised inside into ``WriteError("cannot write PATH: REASON")``."""
    try:
        yield
    except OSError as e:
        raise WriteError(path, _reason(e)) from e


_HELD: dict[str, list] = {}  # lock file -> [fd, thread ident, depth], this process's locks
_HELD_GUARD = threading.Lock()


class output_lock:
    """Exclusive lock on an output ``path`` (file or directory), as a context manager or with
    :meth:`acquire` / :meth:`release`. Raises ``ValueError`` if another process (or thread)
    writes it, ``WriteError`` if the lock file cannot be made. See the module docstring."""

    def __init__(self, path):
        self.path = path
        p = os.path.abspath(path)
        parent = os.path.realpath(os.path.dirname(p))  # "a.csv", "./a.csv", abs: one lock
        self.file = os.path.join(parent, os.path.basename(p) + ".lock")
        self._held = False

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()

    def acquire(self) -> None:
        if self._held:
            return
        me = threading.get_ident()
        with _HELD_GUARD:
            held = _HELD.get(self.file)
            if held is not None:
                if held[1] != me:
                    raise ValueError(self._refusal(os.getpid()))
                held[2] += 1
                self._held = True
                return
            with guard_writes(self.path):
                os.makedirs(os.path.dirname(self.file), exist_ok=True)
                fd = self._lock_fd()
                try:
                    with open(self.file, "w") as f:  # same inode: only the holder unlinks it
                        f.write(f"{os.getpid()}\n")
                except BaseException:
                    with contextlib.suppress(OSError):
                        os.unlink(self.file)
                    os.close(fd)
                    raise
            _HELD[self.file] = [fd, me, 1]
            self._held = True

    def _lock_fd(self) -> int:
        """Open and flock the lock file; refuse if it is held, retry if it was replaced."""
        while True:
            fd = os.open(self.file, os.O_RDONLY | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = self._holder(fd)
                os.close(fd)
                raise ValueError(self._refusal(pid)) from None
            except BaseException:
                os.close(fd)
                raise
            try:
                st = os.stat(self.file)
            except FileNotFoundError:
                st = None
            fs = os.fstat(fd)
            if st is not None and (st.st_dev, st.st_ino) == (fs.st_dev, fs.st_ino):
                return fd
            os.close(fd)  # the holder removed it between our open and flock: take the new one

    @staticmethod
    def _holder(fd: int) -> str:
        for _ in range(50):  # the holder writes its pid just after taking the lock
            text = os.pread(fd, 32, 0).decode(errors="replace").strip()
            if text.isdigit():
                return text
            time.sleep(0.01)
        return "unknown"

    def _refusal(self, pid) -> str:
        return (f"{self.path} is being written by another twsbr process (pid {pid}); "
                "wait for it or choose another --out")

    def release(self) -> None:
        if not self._held:
            return
        self._held = False
        with _HELD_GUARD:
            held = _HELD[self.file]
            held[2] -= 1
            if held[2] == 0:
                del _HELD[self.file]
                with contextlib.suppress(OSError):
                    os.unlink(self.file)  # while still locked, see _lock_fd
                os.close(held[0])


def to_csv_bytes(df: pd.DataFrame, header: bool = True) -> bytes:
    buf = io.StringIO()
    df.to_csv(buf, index=False, header=header, float_format=FLOAT_FORMAT, lineterminator="\n")
    return buf.getvalue().encode()


class ChunkStore:
    """The chunk files of one sweep output. Holds ``output_lock(out)`` from construction (before
    anything is read or written) until :meth:`finish` or :meth:`close` (also a context manager;
    a store that is dropped unclosed releases the lock when it is collected). A ``WriteError``
    from any method also ends the store, since nothing more can be written by it."""

    MANIFEST = "manifest.json"

    def __init__(self, out, fingerprint: dict, n_chunks: int, fresh: bool = False,
                 environment=None):
        self.out = pathlib.Path(out)
        self.dir = self._parts_dir()
        self.n_chunks = n_chunks
        lock = output_lock(self.out)
        lock.acquire()  # ValueError here: another writer, and nothing on disk was touched
        self._release = weakref.finalize(self, lock.release)
        try:
            with self._guard():
                self._open(fingerprint, fresh, environment)
        except BaseException:
            self.close()
            raise

    def _parts_dir(self) -> pathlib.Path:
        return self.out.with_name(self.out.name + ".parts")

    def _open(self, fingerprint: dict, fresh: bool, environment=None) -> None:
        """``environment`` (``_provenance.environment``, or a function returning it, called once
        the lock is held so that a second writer is refused at once): stored in the manifest; a
        resumed sweep's must equal it (a manifest without one, from an older twsbr, resumes)."""
        if callable(environment):
            environment = environment()
        n_chunks = self.n_chunks
        manifest = {"fingerprint": fingerprint, "n_chunks": n_chunks}
        mpath = self.dir / self.MANIFEST
        if fresh and self.dir.exists():
            shutil.rmtree(self.dir)
        if mpath.exists():
            try:
                old = json.loads(mpath.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError):
                old = None
            old_env = old.pop("environment", None) if isinstance(old, dict) else None
            if old != json.loads(json.dumps(manifest)):
                raise ValueError(f"{str(self.dir)!r} holds an unfinished sweep with other arguments; "
                                 "rerun it with those, or pass --fresh to discard it")
            if environment is not None:
                check_environment(old_env, environment, self.dir)
            self.resumed = sum(self._path(i).exists() for i in range(n_chunks))
        else:
            self.dir.mkdir(parents=True, exist_ok=True)
            if environment is not None:
                manifest["environment"] = environment
            atomic_write(mpath, json.dumps(manifest, indent=1, sort_keys=True).encode())
            self.resumed = 0
        if self.resumed:
            log.info("resuming %s: %d/%d chunks on disk", self.out, self.resumed, n_chunks)

    def close(self) -> None:
        """Release the output lock (idempotent); the chunks on disk stay for a rerun."""
        self._release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @contextlib.contextmanager
    def _guard(self):
        """``OSError`` -> ``WriteError`` saying how many chunks survive; ends the store."""
        try:
            yield
        except OSError as e:
            self.close()
            kept = sum(os.path.exists(self._path(i)) for i in range(self.n_chunks))
            raise WriteError(self.out, _reason(e), (kept, self.n_chunks)) from e

    def _path(self, i: int) -> pathlib.Path:
        return self.dir / f"part-{i:06d}.csv"

    def save(self, i: int, df: pd.DataFrame | bytes, meta: dict | None = None) -> None:
        """Write chunk ``i`` (its rows, or their ``to_csv_bytes`` as a cluster worker formats
        them); ``meta`` (``chunk_meta``: backend and versions) goes in its header, and a backend
        other than that of the chunks already seen is refused (``ValueError``)."""
        body, rows = self._encode(df)
        meta = dict(meta or {})
        self.check_backend(meta)
        extra = "".join(f" {k}={v}" for k, v in meta.items())
        if meta.get("backend"):
            self._seen_backends()[meta["backend"]] = i
        with self._guard():
            self._write(i, body, f"sha256={hashlib.sha256(body).hexdigest()} rows={rows}{extra}")

    def _encode(self, df: pd.DataFrame | bytes) -> tuple[bytes, int]:
        """``(file body, rows)`` of a chunk's rows (or of their body, formatted by a worker)."""
        if isinstance(df, bytes):
            return df, df.count(b"\n") - 1
        return to_csv_bytes(df), len(df)

    def _write(self, i: int, body: bytes, check: str) -> None:
        """Chunk ``i``'s file: its ``check`` line (checksum, rows, backend), then its body."""
        atomic_write(self._path(i), f"# {check}\n".encode() + body)

    def _body(self, i: int) -> bytes | None:
        p = self._path(i)
        if not p.exists():
            return None
        data = p.read_bytes()
        nl = data.find(b"\n")
        ok = False
        if data.startswith(b"# sha256=") and nl > 0:
            try:
                fields = dict(kv.split("=", 1) for kv in data[2:nl].decode().split())
                body = data[nl + 1:]
                ok = (hashlib.sha256(body).hexdigest() == fields["sha256"]
                      and body.count(b"\n") == int(fields["rows"]) + 1)
            except (ValueError, KeyError, UnicodeDecodeError):
                ok = False
        if ok and fields.get("backend"):
            self._seen_backends().setdefault(fields["backend"], i)
        if not ok:
            log.warning("chunk file %s is damaged; recomputing it", p)
            p.unlink()
            return None
        return body

    def _seen_backends(self) -> dict[str, int]:
        if not hasattr(self, "_backends"):
            self._backends: dict[str, int] = {}  # backend -> a chunk computed with it
        return self._backends

    def check_backend(self, meta: dict) -> None:
        """Refuse a chunk computed on another backend (cpu, gpu, ...) than the chunks already
        read or written: one sweep's rows come from one kind of arithmetic."""
        b = meta.get("backend")
        other = {k: v for k, v in self._seen_backends().items() if b and k != b}
        if other:
            k, j = next(iter(other.items()))
            raise ValueError(f"{self.dir} holds chunks computed on {k} (chunk {j}) and this run computes "
                             f"on {b}: one sweep does not mix backends; run it on {k}, or pass --fresh")

    def complete(self, i: int) -> bool:
        """Chunk ``i`` is on disk and intact (a damaged one is removed and reported)."""
        return self._body(i) is not None

    def finish(self, provenance: dict | None = None) -> pd.DataFrame:
        """Assemble ``OUT`` from the chunk files and end the store; returns its rows as read back.
        The lock is released only after the parts are removed (see the module docstring).
        ``provenance`` (``twsbr_jax.io.provenance``): a Parquet's schema metadata, a CSV's sidecar
        ``OUT.meta.json`` (written after ``OUT``; the CSV's bytes are the same with or without)."""
        try:
            read = [self._body(i) for i in range(self.n_chunks)]
            bodies = [b for b in read if b is not None]
            if len(bodies) != len(read):
                raise ValueError("a chunk went missing while the sweep ran; run it again")
            data = bodies[0] + b"".join(b[b.find(b"\n") + 1:] for b in bodies[1:])  # one header
            with self._guard():
                if self.out.suffix == ".parquet":
                    table = pd.read_csv(io.BytesIO(data))
                    atomic_write(self.out, _provenance.parquet_bytes(table, provenance))
                else:
                    atomic_write(self.out, data)
                    if provenance is not None:
                        atomic_write(_provenance.sidecar_path(self.out),
                                      _provenance.sidecar_bytes(provenance, data, self.out.name))
            try:
                shutil.rmtree(self.dir)
            except OSError as e:  # OUT is whole; leftover parts only cost disk space
                log.warning("could not remove %s: %s", self.dir, _reason(e))
        finally:
            self.close()
        return pd.read_csv(io.BytesIO(data))


def is_dataset_path(out) -> bool:
    """Whether a sweep's ``out`` names a partitioned Parquet dataset: a text ending in ``/``, or
    an existing directory."""
    return str(out).endswith(("/", os.sep)) or pathlib.Path(out).is_dir()


def part_bytes(df: pd.DataFrame) -> bytes:
    """A chunk's rows as one part file of a dataset: Parquet, floats as float64 (a float32
    sweep's parts have the schema of a float64 one's, as its CSV has), no provenance."""
    wide = {c: df[c].astype("float64") for c in df.columns if df[c].dtype == "float32"}
    return _provenance.parquet_bytes(df.assign(**wide) if wide else df, None)


class DatasetStore(ChunkStore):
    """A sweep written as a partitioned Parquet dataset: the directory ``OUT`` holds one part file
    per chunk (``part-000000.parquet``, ...), each written atomically and followed by its
    checksum file ``.part-000000.parquet.sha256`` (SHA-256, rows and backend: a part without an
    intact checksum file is recomputed), the manifest ``_manifest.json`` and, once every part is
    there, :data:`DATASET_METADATA` with the provenance. Nothing is assembled: the driver never
    holds more than a chunk. The lock is ``OUT.lock`` beside the directory, as a file's."""

    MANIFEST = "_manifest.json"

    def _parts_dir(self) -> pathlib.Path:
        return self.out

    def _path(self, i: int) -> pathlib.Path:
        return self.dir / f"part-{i:06d}.parquet"

    def _sum_path(self, i: int) -> pathlib.Path:
        return self.dir / f".part-{i:06d}.parquet.sha256"

    def _encode(self, df: pd.DataFrame | bytes) -> tuple[bytes, int]:
        """A part's bytes (its rows' :func:`part_bytes`, or those a cluster worker made) and rows."""
        body = df if isinstance(df, bytes) else part_bytes(df)
        return body, _parquet_rows(body)

    def _write(self, i: int, body: bytes, check: str) -> None:
        """Part ``i``, then its checksum file (a part without one is recomputed)."""
        self._sum_path(i).unlink(missing_ok=True)
        atomic_write(self._path(i), body)
        atomic_write(self._sum_path(i), f"{check}\n".encode())

    def _body(self, i: int) -> bytes | None:
        p, q = self._path(i), self._sum_path(i)
        if not p.exists():
            q.unlink(missing_ok=True)
            return None
        ok = False
        fields: dict = {}
        try:
            fields = dict(kv.split("=", 1) for kv in q.read_text().split())
            body = p.read_bytes()
            ok = hashlib.sha256(body).hexdigest() == fields["sha256"] and _parquet_rows(body) == int(fields["rows"])
        except (OSError, ValueError, KeyError, UnicodeDecodeError):
            ok = False
        if not ok:
            log.warning("part file %s is damaged or unfinished; recomputing it", p)
            p.unlink(missing_ok=True)
            q.unlink(missing_ok=True)
            return None
        if fields.get("backend"):
            self._seen_backends().setdefault(fields["backend"], i)
        return body

    def finish(self, provenance: dict | None = None):
        """Check every part and write :data:`DATASET_METADATA` (the parts' schema, the provenance
        in its metadata); returns the dataset (:func:`open_dataset`). The parts stay: they are
        the output."""
        import pyarrow.parquet as pq

        try:
            schema = None
            for i in range(self.n_chunks):
                body = self._body(i)
                if body is None:
                    raise ValueError("a part went missing while the sweep ran; run it again")
                if schema is None:
                    schema = pq.read_schema(self._path(i))
            assert schema is not None
            meta = dict(schema.metadata or {})
            if provenance is not None:
                meta[_provenance.PARQUET_KEY] = _provenance.dumps(provenance).encode()
            buf = io.BytesIO()
            pq.write_metadata(schema.with_metadata(meta), buf)
            with self._guard():
                atomic_write(self.dir / DATASET_METADATA, buf.getvalue())
        finally:
            self.close()
        return open_dataset(self.out)


def _parquet_rows(body: bytes) -> int:
    import pyarrow.parquet as pq

    try:
        return pq.ParquetFile(io.BytesIO(body)).metadata.num_rows
    except Exception as e:  # pyarrow's own error types for a damaged file
        raise ValueError(f"not a Parquet file: {e}") from None


def open_dataset(path):
    """A finished sweep dataset as a ``pyarrow.dataset.Dataset`` (lazy: nothing is read until
    asked; ``.to_table()``, ``.to_batches()``, ``.count_rows()``; pandas: ``.to_table().to_pandas()``
    or ``pandas.read_parquet(path)``; dask: ``dask.dataframe.read_parquet(path)``)."""
    import pyarrow.dataset as pads

    return pads.dataset(str(path), format="parquet")


def dataset_parts_intact(path) -> bool:
    """Every part file of the dataset ``path`` matches its checksum file (and there is one per
    part): the parts did not change after they were written."""
    path = pathlib.Path(path)
    parts = sorted(path.glob("part-*.parquet"))
    for p in parts:
        q = path / f".{p.name}.sha256"
        try:
            fields = dict(kv.split("=", 1) for kv in q.read_text().split())
            if hashlib.sha256(p.read_bytes()).hexdigest() != fields["sha256"]:
                return False
        except (OSError, ValueError, KeyError):
            return False
    return bool(parts)
