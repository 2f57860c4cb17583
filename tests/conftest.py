"""Settings of the test session, made once before JAX starts (as an entry point does): two JAX
host devices, so the sharded paths run on any CPU; the package's XLA:CPU options; float64; and
one persistent compilation cache for the whole session.

The cache: most of the suite's time is compiling, and many tests start ``twsbr`` or Python
subprocesses (killed runs, locks, clusters) that would each compile the same programs again.
``JAX_COMPILATION_CACHE_DIR`` names a folder made for this session (removed at its end); the two
test processes of ``pytest -n 2`` and every subprocess they start inherit it from the
environment, so a program compiled once is loaded, not compiled, by the others. A loaded program
is the one compiled (XLA's key holds the program, its options and ``XLA_FLAGS``): rows stay
bit-identical. A folder already named in the environment is used as it is."""

import atexit
import os
import shutil
import tempfile

if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="twsbr-tests-jax-cache-")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")  # every program
# One device a computation unless it names more: a program sharded over two devices compiles for
# each of them (the slot pool runs one program per device), and the two test processes already
# keep both cores busy. The tests of the sharded paths name their devices (``devices=2``).
os.environ.setdefault("TWSBR_DEVICES", "1")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax  # noqa: E402

import twsbr_jax  # noqa: E402

twsbr_jax.configure_cpu(devices=2)
jax.config.update("jax_enable_x64", True)


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def reference_csv(tmp_path_factory):
    """The bytes of ``twsbr sweep SWEEP_ARGS`` run uninterrupted, in this process (the runs
    compared with it share its compiled programs)."""
    from helpers import SWEEP_ARGS, twsbr_here

    out = tmp_path_factory.mktemp("ref") / "ref.csv"
    r = twsbr_here(["sweep", *SWEEP_ARGS, "--out", str(out)])
    assert r.returncode == 0, r.stderr
    return out.read_bytes()
