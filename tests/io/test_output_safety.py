"""Output safety: one writer per output (a second run is refused, and changes nothing), write
failures reported as ``WriteError`` with the chunks kept for a resume, no stale lock after a
kill. Full disks and read-only file systems are real tmpfs mounts where the machine allows it;
the fault plugin's full disk (``enospc:<chunk>``, tests/faults) and a directory removed under the
sweep always run.

Covers: twsbr_jax.cli.sweep, twsbr_jax.io.store
"""

import errno
import hashlib
import logging
import os
import pathlib
import re
import shutil
import subprocess
import threading
import time

import pytest
from helpers import TESTS, fault_injected, leftovers, run_python, start_python, start_twsbr, text_sweep, twsbr_here

from twsbr_jax.io import store as _store
from twsbr_jax.io.store import WriteError, guard_writes, output_lock

KW = dict(controller="lqr", mp="2:4:10", T=0.5, chunk=2)  # 10 samples, 5 chunks
N_CHUNKS = 5

# A sweep in a fresh process, as `twsbr sweep` runs it; with --ready it says so once imported
# and waits for a line on stdin before sweeping (so its start-up cost is paid beforehand).
SCRIPT = f"""
import logging, sys, jax
sys.path.insert(0, {str(TESTS)!r})
from helpers import text_sweep
logging.basicConfig(level=logging.INFO, format="twsbr: %(message)s")  # the library's notes
jax.config.update("jax_enable_x64", True)
if "--ready" in sys.argv:
    print("ready", flush=True)
    sys.stdin.readline()
try:
    text_sweep(**{KW!r}, out=sys.argv[1], fresh="--fresh" in sys.argv)
except ValueError as e:
    sys.stderr.write(f"twsbr: error: {{e}}\\n")
    sys.exit(2)
"""


def _run(out, *flags, fault=None):
    return run_python(SCRIPT, [out, *flags], fault=fault, timeout=300)


def _snapshot(root: pathlib.Path) -> dict:
    """Every file under ``root`` with its size, mtime and content hash."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns,
                                       hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(root.rglob("*")) if p.is_file()}


def _refusal(out, pid) -> str:
    return (f"twsbr: error: {out} is being written by another twsbr process (pid {pid}); "
            "wait for it or choose another --out")


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> bytes:
    out = tmp_path_factory.mktemp("ref") / "ref.csv"
    text_sweep(**KW, out=out)
    return out.read_bytes()


# ---- one writer per output ---------------------------------------------------------------

def test_second_process_is_refused_and_changes_nothing(tmp_path, reference):
    """Two real sweeps on one output: the first holds its lock (hold point), the second, already
    started up, is told to go and refuses at once; the first then finishes to a single run's
    bytes."""
    out = tmp_path / "a.csv"
    second = start_python(SCRIPT, [out, "--ready"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE)
    try:
        assert second.stdout.readline().strip() == "ready"
        release = tmp_path.with_name(tmp_path.name + "-release")  # held until the second refused
        first = start_python(SCRIPT, [out], fault=f"hold_after_lock:300:{release}", stderr=subprocess.PIPE)
        lock = tmp_path / "a.csv.lock"
        deadline = time.monotonic() + 120
        while not (lock.exists() and lock.read_text().strip() == str(first.pid)):
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        before = _snapshot(tmp_path)
        _, err = second.communicate("go\n", timeout=60)
        assert first.poll() is None, "the first run must still hold the lock"
        assert second.returncode == 2
        assert err.strip().splitlines()[-1] == _refusal(out, first.pid)
        assert _snapshot(tmp_path) == before
        release.touch()
        _, err = first.communicate(timeout=300)
        assert first.returncode == 0, err
    finally:
        for p in (second, locals().get("first")):
            if p is not None and p.poll() is None:
                p.kill()
    assert out.read_bytes() == reference
    assert sorted(os.listdir(tmp_path)) == ["a.csv", "a.csv.meta.json"]  # no parts, no lock file left


def test_refused_run_leaves_partial_work_alone(tmp_path, reference, caplog):
    """With a killed run's manifest and chunks on disk and the lock held (here by the test
    process), a rerun -- even with --fresh -- is refused and touches nothing; once the lock is
    free, the rerun resumes."""
    out = tmp_path / "a.csv"
    assert _run(out, fault="after_save:2").returncode == -9
    with output_lock(out):
        before = _snapshot(tmp_path)
        for flags in ((), ("--fresh",)):
            r = _run(out, *flags)
            assert r.returncode == 2
            assert r.stderr.strip().splitlines()[-1] == _refusal(out, os.getpid())
            assert _snapshot(tmp_path) == before
    assert not (tmp_path / "a.csv.lock").exists()
    _resume(out, reference, caplog, 3)  # in this process: the refusals above are other processes'


def test_lock_within_one_process(tmp_path):
    """Different paths nest (``map`` locks its directory, the sweep in it its CSV); the same path
    nests in one thread and is released by the outermost; another thread is refused."""
    res = tmp_path / "res"
    with output_lock(res), output_lock(res / "a.csv"):
        assert (tmp_path / "res.lock").exists() and (res / "a.csv.lock").exists()
        with output_lock(tmp_path / "." / "res"):  # the same path, spelled differently
            pass
        assert (tmp_path / "res.lock").read_text().strip() == str(os.getpid())
        errors = []

        def other():
            try:
                with output_lock(res):
                    pass
            except ValueError as e:
                errors.append(str(e))

        t = threading.Thread(target=other)
        t.start()
        t.join()
        assert errors == [f"{res} is being written by another twsbr process (pid {os.getpid()}); "
                          "wait for it or choose another --out"]
    assert leftovers(tmp_path) == []


def test_sweep_inside_a_lock_on_its_directory(tmp_path, reference):
    out = tmp_path / "res" / "a.csv"
    with output_lock(tmp_path / "res"):
        text_sweep(**KW, out=out)
    assert out.read_bytes() == reference and leftovers(tmp_path) == []


def test_killed_run_leaves_no_stale_lock(tmp_path, reference, caplog):
    out = tmp_path / "a.csv"
    r = _run(out, fault="after_save:1")
    assert r.returncode == -9  # SIGKILL while holding the lock
    assert (tmp_path / "a.csv.lock").exists()  # the file stays, the lock died with its holder
    _resume(out, reference, caplog, 2)  # in this process, which takes the dead holder's lock
    assert not any("being written" in m for m in caplog.messages)
    assert leftovers(tmp_path) == []


# ---- write failures ----------------------------------------------------------------------

def _message(out, reason, kept) -> str:
    return (f"cannot write {out}: {reason}; {kept} of {N_CHUNKS} chunks are kept, "
            "rerun the same command to resume")


def _resume(out, reference, caplog, kept):
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="twsbr_jax"):  # the library logs its notes
        text_sweep(**KW, out=out)
    assert out.read_bytes() == reference
    if kept:
        assert f"resuming {out}: {kept}/{N_CHUNKS} chunks on disk" in caplog.messages


def test_write_error_type():
    assert issubclass(WriteError, RuntimeError)
    assert not issubclass(WriteError, (ValueError, OSError))
    e = WriteError("fig.pdf", "Permission denied")
    assert str(e) == "cannot write fig.pdf: Permission denied"
    with pytest.raises(WriteError, match=r"^cannot write t\.json: Permission denied$"):
        with guard_writes("t.json"):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), "t.json")


def test_enospc_fault_keeps_chunks_and_resumes(tmp_path, reference, caplog):
    out = tmp_path / "a.csv"
    with fault_injected("enospc:2"), pytest.raises(WriteError) as e:
        text_sweep(**KW, out=out)
    assert str(e.value) == _message(out, "No space left on device", 2)
    parts = tmp_path / "a.csv.parts"
    assert sorted(os.listdir(parts)) == ["manifest.json", "part-000000.csv", "part-000001.csv"]
    for name in ("part-000000.csv", "part-000001.csv"):  # whole: their checksums hold
        head, body = (parts / name).read_bytes().split(b"\n", 1)
        assert head.decode().split()[1] == f"sha256={hashlib.sha256(body).hexdigest()}"
    assert not out.exists() and leftovers(tmp_path) == []  # no .tmp, and the lock is released
    _resume(out, reference, caplog, 2)


def test_directory_removed_under_the_sweep(tmp_path, reference, monkeypatch, caplog):
    out = tmp_path / "a.csv"
    save = _store.ChunkStore.save

    def save_then_remove(self, i, df, *meta):
        save(self, i, df, *meta)
        if i == 1:
            shutil.rmtree(self.dir)

    monkeypatch.setattr(_store.ChunkStore, "save", save_then_remove)
    with pytest.raises(WriteError) as e:
        text_sweep(**KW, out=out)
    assert str(e.value) == _message(out, "No such file or directory", 0)
    assert leftovers(tmp_path) == []
    monkeypatch.undo()
    _resume(out, reference, caplog, 0)


# ---- real file systems (tmpfs) -----------------------------------------------------------

def _mount(*args) -> subprocess.CompletedProcess:
    return subprocess.run(["mount", *args], capture_output=True, text=True)


@pytest.fixture
def tmpfs(tmp_path):
    """A small tmpfs at ``tmp_path/fs``; skipped where mounting is not allowed."""
    mnt = tmp_path / "fs"
    mnt.mkdir()
    try:
        r = _mount("-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mnt))
    except OSError as e:
        pytest.skip(f"cannot run mount ({e.strerror}): a real small file system needs it")
    if r.returncode != 0:
        pytest.skip("mounting a tmpfs is not allowed here (needs root or CAP_SYS_ADMIN): "
                    + r.stderr.strip())
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.mark.parametrize("size", ["20k", "28k"])
def test_real_full_disk(tmpfs, reference, caplog, size):
    """A tmpfs too small for the whole sweep: the write that finds it full is a WriteError, the
    chunks that fit stay, and after room is made the rerun resumes to the same bytes."""
    # tmpfs counts whole pages: the lock file, the manifest and each chunk take one each, so
    # 20k (5 pages) fills up at a chunk, 28k at the final file
    assert _mount("-o", f"remount,size={size}", str(tmpfs)).returncode == 0
    out = tmpfs / "a.csv"
    with pytest.raises(WriteError) as e:
        text_sweep(**KW, out=out)
    pattern = re.escape(_message(out, "No space left on device", "@@")).replace("@@", r"(\d+)")
    m = re.fullmatch(pattern, str(e.value))
    assert m, str(e.value)
    kept = int(m.group(1))
    parts = tmpfs / "a.csv.parts"
    assert kept == len([p for p in parts.iterdir() if p.name.startswith("part-")]) >= 1
    assert not out.exists() and leftovers(tmpfs) == []
    assert _mount("-o", "remount,size=16m", str(tmpfs)).returncode == 0
    _resume(out, reference, caplog, kept)


def test_real_read_only_file_system(tmpfs, reference, monkeypatch, caplog):
    """The file system turns read-only after two chunks: WriteError (EROFS), chunks kept; the
    lock file it could not remove is no lock, and after a remount read-write the rerun
    resumes."""
    out = tmpfs / "a.csv"
    save = _store.ChunkStore.save

    def save_then_remount(self, i, df, *meta):
        save(self, i, df, *meta)
        if i == 1:
            r = _mount("-o", "remount,ro", str(tmpfs))
            assert r.returncode == 0, r.stderr

    monkeypatch.setattr(_store.ChunkStore, "save", save_then_remount)
    try:
        with pytest.raises(WriteError) as e:
            text_sweep(**KW, out=out)
    finally:
        assert _mount("-o", "remount,rw", str(tmpfs)).returncode == 0
    assert str(e.value) == _message(out, "Read-only file system", 2)
    assert [p.name for p in tmpfs.rglob("*.tmp")] == []
    monkeypatch.undo()
    _resume(out, reference, caplog, 2)
    assert leftovers(tmpfs) == []


# ---- the command line: exit statuses and one line ------------------------------------------

_CLI_ARGS = ["sweep", "--controller", "lqr", "--mp", "2:4:10", "--T", "0.5", "--chunk", "2"]


def _error_lines(stderr: str) -> list[str]:
    assert "Traceback" not in stderr, stderr
    return [ln for ln in stderr.splitlines() if "error" in ln.lower()]


def test_cli_full_disk_is_one_line_exit_1_then_resumes(tmp_path, reference):
    out = tmp_path / "a.csv"
    with fault_injected("enospc:3"):  # cli.main in this process: its exit status and stderr
        r = twsbr_here([*_CLI_ARGS, "--out", str(out)])
    assert r.returncode == 1
    assert _error_lines(r.stderr) == [
        f"twsbr: error: cannot write {out}: No space left on device; 3 of 5 chunks are kept, "
        "rerun the same command to resume"]
    assert leftovers(tmp_path) == []
    r = twsbr_here([*_CLI_ARGS, "--out", str(out)])
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() == reference


def test_cli_second_run_on_one_output_refuses_exit_2(tmp_path, reference):
    out = tmp_path / "a.csv"
    release = tmp_path / "release"  # the first run holds its lock until the second is refused
    first = start_twsbr([*_CLI_ARGS, "--out", str(out)], fault=f"hold_after_lock:300:{release}",
                        stderr=subprocess.PIPE)
    try:
        lock = out.with_name("a.csv.lock")
        deadline = time.monotonic() + 120
        while not (lock.exists() and lock.read_text().strip()) and time.monotonic() < deadline:
            time.sleep(0.05)
        before = _snapshot(tmp_path)
        second = twsbr_here([*_CLI_ARGS, "--out", str(out)])  # refused: another process holds it
        assert second.returncode == 2
        assert _error_lines(second.stderr) == [_refusal(out, first.pid)]
        assert _snapshot(tmp_path) == before
    finally:
        release.touch()
        assert first.wait(timeout=300) == 0, first.stderr.read()
    assert out.read_bytes() == reference
