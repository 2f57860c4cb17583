"""Settings of the test session, made once before JAX starts (as an entry point does): two JAX
host devices, so the sharded paths run on any CPU; the package's XLA:CPU options (and one
codegen part a program); float64; and one persistent compilation cache for the whole session.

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
# XLA:CPU splits each program's LLVM module into parts compiled on threads of their own: with
# the two test processes already on both cores the split only adds work (each part optimised and
# linked apart). One part: the same machine code's results (rows byte-identical, measured on the
# suite), 3-10 % less CPU time in the slow files (tests/analysis/test_worst.py and
# tests/sim/test_requirements.py: 114.6 -> 111.9 s and 85.1 -> 76.2 s in two A/B pairs). A
# test-session setting only: a user's one process compiles faster with the split.
_SPLIT = "--xla_cpu_parallel_codegen_split_count"
if _SPLIT not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_SPLIT}=1".strip()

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


# The slowest files, measured (seconds of setup, call and teardown per file, from
# ``pytest -n 2 --dist loadfile --durations=0``), slowest first: ``scripts/test.sh`` runs the
# files in collection order (``--no-loadscope-reorder``; xdist's default order is by number of
# tests, which left the few-test slow tunings for last and one process idle at the end), and
# these lead it, so the two processes finish within a short file of each other.
SLOW_FIRST = (
    "runtime/test_cluster.py", "control/test_lqr_weights.py", "analysis/test_worst.py",
    "study/test_sweep.py", "study/test_shared_path.py", "tuning/test_tune.py", "model/test_hardware.py",
    "tuning/test_robust_truncation.py", "sim/test_disturbance_signal.py", "study/test_signal_axes.py",
    "cli/test_study.py", "sim/test_requirements.py", "io/test_provenance.py", "study/test_plan.py",
    "control/test_worst_linf.py", "sim/test_slots.py", "package/test_library.py", "model/test_front_replay.py",
    "analysis/test_verify.py", "tuning/test_robust_tuning.py", "analysis/test_first_fall.py",
    "analysis/test_report_verdicts.py", "io/test_output_safety.py", "analysis/test_evaluator.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOW_FIRST)}

    def key(item):
        path = item.nodeid.split("::")[0].removeprefix("tests/")
        return rank.get(path, len(SLOW_FIRST))

    items.sort(key=key)  # stable: the other files, and the tests within a file, keep their order
