"""Start-up of a Python process with this folder on its ``PYTHONPATH`` (the tests' subprocesses
that inject a fault, ``helpers.subprocess_env(fault=...)``): installs the fault that
``TWSBR_TEST_FAULT`` names (:mod:`twsbr_test_faults`), then runs the ``sitecustomize`` this one
hides, if there is one."""

import importlib.machinery
import importlib.util
import os
import sys

if os.environ.get("TWSBR_TEST_FAULT"):
    import twsbr_test_faults

    twsbr_test_faults.install(os.environ["TWSBR_TEST_FAULT"])


def _run_hidden() -> None:
    here = os.path.dirname(os.path.abspath(__file__))
    rest = [p for p in sys.path if os.path.abspath(p or os.curdir) != here]
    spec = importlib.machinery.PathFinder.find_spec("sitecustomize", rest)
    if spec is not None and spec.loader is not None:
        spec.loader.exec_module(importlib.util.module_from_spec(spec))


_run_hidden()
