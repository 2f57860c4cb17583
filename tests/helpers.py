"""Helpers shared by the tests."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from twsbr_jax.model.params import Coefficients, PlantParams, paper_coefficients


def eq5_matrices(k: Coefficients | None = None, p: PlantParams | None = None):
    """``(A, B)`` of eq. 5 built by hand from its coefficients (``k``, or eq. 7's at ``p``):
    ``x = [s, v, theta, theta', phi, phi']``, ``u = [C_theta, C_phi]``. float64 numpy."""
    k = paper_coefficients(PlantParams() if p is None else p) if k is None else k
    A = np.zeros((6, 6))
    A[0, 1] = A[2, 3] = A[4, 5] = 1.0
    A[1, 2], A[3, 2] = float(k.A23), float(k.A43)
    B = np.zeros((6, 2))
    B[1, 0], B[3, 0], B[5, 1] = float(k.B2), float(k.B4), float(k.B6)
    return A, B


#: A small sweep of the store and cluster tests: 20 samples in 5 chunks of 4.
SWEEP_ARGS = ["--controller", "lqr", "--mp", "2:20:10", "--disturbance", "0:0.5:2", "--T", "0.3",
              "--chunk", "4"]


def run_twsbr(args, env_extra=None, pre="", timeout=600):
    """``twsbr ARGS`` in a fresh process (no fault point unless ``env_extra`` sets one); ``pre``:
    Python run before the CLI starts (e.g. to hide a module)."""
    env = dict(os.environ)
    env.pop("TWSBR_FAULT", None)
    env.update(env_extra or {})
    code = f"import sys; {pre}from twsbr_jax.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True,
                          text=True, timeout=timeout)


_EXECUTION = ("chunk", "devices", "executor", "max_in_flight", "slots")
_RUN = ("out", "progress", "fresh", "invocation")


def text_plan(controller, **text):
    """A sweep's plan from the command line's texts (``--mp 2:6:3`` is ``mp="2:6:3"``), through
    the CLI's own translation: the tests of the engine's behaviour read as its command lines."""
    from twsbr_jax.study.text import plan_from_text

    return plan_from_text(controller, **text)


def text_sweep(controller, **kw):
    """``twsbr_jax.sweep`` of :func:`text_plan`; ``chunk, devices, executor, max_in_flight`` go to
    its :class:`~twsbr_jax.Execution`, ``out, progress, fresh, invocation`` to ``sweep``."""
    import twsbr_jax as tj

    execution = tj.Execution(**{k: kw.pop(k) for k in _EXECUTION if k in kw})
    run = {k: kw.pop(k) for k in _RUN if k in kw}
    return tj.sweep(text_plan(controller, **kw), execution=execution, **run)
