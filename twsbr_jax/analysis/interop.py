"""python-control interop: the plant and the linearised closed loop as ``control.StateSpace``.

Needs the optional extra ``control`` (``pip install twsbr_jax[control]``, python-control >= 0.10).
Importing this module does not import ``control``; each function does, and raises an
``ImportError`` saying how to install it when it is missing. ``import twsbr_jax`` never imports
this module.

* :func:`plant_ss`: the open-loop plant linearised at upright rest (``nonlinear.linearise``):
  state ``x = [s, v, theta, theta_dot, phi, phi_dot]``, input ``u = [C_theta, C_phi]`` (the
  LQR's ordering, so ``control.lqr(plant_ss(p), Q, R)`` designs a gain used as ``u = -K e``),
  output the whole state.
* :func:`closed_loop_ss`: the closed loop of ``linear.py`` (references held at zero, the
  kinematic controller open, the controller's internal state appended to ``x``), with input the
  torques ``w = [dC_theta, dC_phi]`` added to the controller's output (an input disturbance;
  ``dC_theta`` acts where ``u_d`` does) and output the plant's state. ``dt=None`` gives the
  continuous loop, whose ``A`` is ``linear.closed_loop_matrix``; ``dt`` a float gives the
  digital loop's one-period map (ZOH, one RK4 step, forward-Euler controller state) as a
  discrete system with sampling time ``dt``, whose ``A`` is ``linear.digital_loop_matrix``. Its
  poles are the eigenvalues behind the sweep's ``stable_linear``/``max_real`` and
  ``stable_digital``/``spectral_radius`` columns.

The matrices are computed in JAX's default float type (float64 when 64-bit mode is on) and
handed to python-control as NumPy arrays.
"""

from __future__ import annotations

import functools
import re
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from twsbr_jax.control import CONTROLLERS, Controller, resolve_controller
from twsbr_jax.control.design import nominal_jit
from twsbr_jax.control.gainsets import load_gains, named_gains
from twsbr_jax.control.linear import loop_map, loop_pieces
from twsbr_jax.core import validate
from twsbr_jax.model.nonlinear import linearise
from twsbr_jax.model.params import PlantParams
from twsbr_jax.model.plant import check_plant, get_plant

#: Names of the plant's linearised state, input and output (``plant_ss``).
STATE_NAMES = ("s", "v", "theta", "theta_dot", "phi", "phi_dot")
INPUT_NAMES = ("C_theta", "C_phi")
#: Inputs of ``closed_loop_ss``: torques added to the controller's output [N m].
DISTURBANCE_NAMES = ("dC_theta", "dC_phi")

_MISSING = ("twsbr_jax.analysis.interop needs python-control (>= 0.10): pip install twsbr_jax[control] "
            "(or pip install control)")


def _control():
    try:
        import control
    except ImportError as e:
        raise ImportError(_MISSING) from e
    return control


def _dtype():
    return jnp.result_type(float)  # float64 under jax_enable_x64, else float32


def _params(params: PlantParams | None, dtype) -> PlantParams:
    p = PlantParams() if params is None else params
    if not isinstance(p, PlantParams):
        raise ValueError(f"plant parameters must be a PlantParams, got {type(p).__name__}")
    out = []
    for name, x in zip(PlantParams._fields, p):
        a = np.asarray(x, float)
        if a.shape != ():
            raise ValueError(f"{name} must be a scalar (one sample), got shape {list(a.shape)}")
        out.append(jnp.asarray(validate.positive(name, a), dtype))
    return PlantParams(*out)


def _dt(dt):
    return None if dt is None else validate.positive("dt", dt)


def plant_ss(params: PlantParams | None = None, plant: str = "paper", dt: float | None = None):
    """The plant ``plant`` linearised at upright rest for ``params`` (default Table 1) as a
    ``control.StateSpace`` (6 states, inputs ``C_theta, C_phi``, output the state).

    ``dt`` a float: its exact zero-order-hold discretisation (``StateSpace.sample``); note that
    the simulation advances the plant by one RK4 step instead, which differs at ``O(dt^5)``."""
    control = _control()
    plant, dt = check_plant(plant), _dt(dt)
    A, B = linearise(get_plant(plant), _params(params, _dtype()))
    sys = control.ss(np.asarray(A, float), np.asarray(B, float), np.eye(6), np.zeros((6, 2)),
                     states=list(STATE_NAMES), inputs=list(INPUT_NAMES), outputs=list(STATE_NAMES),
                     name=f"{plant} plant")
    return sys if dt is None else sys.sample(dt, method="zoh", name=f"{plant} plant (ZOH)")


def _gains(ctrl: Controller, gains, params: PlantParams, model: PlantParams, plant: str, dtype):
    """A gains pytree from ``gains``: None or a built-in set name, an LQR ``nominal`` (designed
    on ``model``) or ``scheduled`` (on ``params``), a gains file, or the gains themselves."""
    if gains is None:
        gains = "paper"
    if isinstance(gains, str):
        if ctrl is CONTROLLERS["lqr"] and gains in ("nominal", "scheduled"):
            gains = nominal_jit(plant, model if gains == "nominal" else params)
        elif gains.endswith(".json"):
            gains = load_gains(gains, ctrl)[1]
        else:
            gains = named_gains(ctrl, gains)
    want = jax.tree_util.tree_structure(ctrl.default_gains())
    structure: Any = jax.tree_util.tree_structure(gains)  # jaxlib ships no types for PyTreeDef
    if structure != want:
        raise ValueError(f"gains for {ctrl.name} must be a {type(ctrl.default_gains()).__name__}, "
                         f"got {type(gains).__name__}")
    for got, ref in zip(jax.tree_util.tree_leaves(gains), jax.tree_util.tree_leaves(ctrl.default_gains())):
        if np.shape(got) != np.shape(ref):
            raise ValueError(f"gains for one sample: a leaf of shape {list(np.shape(got))} where "
                             f"{ctrl.name}'s has {list(np.shape(ref))}")
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), gains)


def _controller_state_names(ctrl: Controller, gains, model: PlantParams) -> list[str]:
    """``name_field[i]`` for every entry of the controller's flattened internal state."""
    *_, flat_c0, unravel = loop_pieces(ctrl, gains, model, model, "paper")
    names = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(unravel(flat_c0))[0]:
        key = re.sub(r"\W+", "_", jax.tree_util.keystr(path)).strip("_")
        base = f"{ctrl.name}_{key}" if key else ctrl.name
        names += [base] if np.ndim(leaf) == 0 else [f"{base}[{i}]" for i in range(np.size(leaf))]
    return names


@functools.partial(jax.jit, static_argnames=("controller", "plant", "dt"))
def _loop_matrices(controller: Controller, gains, params, model, plant: str, dt: float | None):
    """``(A, B)`` of the loop at upright rest: the Jacobians of ``linear.loop_map``'s ``F`` in
    the state and in the added torques (compiled once per controller, plant and ``dt``)."""
    F, z0 = loop_map(controller, gains, params, model, plant, dt)
    return jax.jacobian(F, argnums=(0, 1))(z0, jnp.zeros(2, z0.dtype))


def closed_loop_ss(controller: str | Controller = "lqr", gains=None,
                   plant_params: PlantParams | None = None, dt: float | None = None, *,
                   model: PlantParams | None = None, plant: str = "paper"):
    """The closed loop of ``controller`` with ``gains`` on the plant ``plant_params``, linearised
    at upright rest, as a ``control.StateSpace``.

    * ``controller``: a built-in name (``lqr``, ``smc``, ``smc-sign``, ``pid``) or a
      :class:`~twsbr_jax.Controller`;
    * ``gains``: None (Table 2), a gain-set name (``paper``; ``search`` for PID; ``nominal`` or
      ``scheduled`` for LQR: designed by Riccati on ``model`` or on ``plant_params``), a gains
      JSON file, or a gains pytree (e.g. ``LQRGains(K)``) for one sample;
    * ``plant_params``: the true plant, one sample (default Table 1); ``model``: the controller's
      nominal model (default Table 1), as in a sweep;
    * ``dt``: None for the continuous loop, or the control period [s] for the digital loop
      (a discrete system with that sampling time).

    States: ``s, v, theta, theta_dot, phi, phi_dot`` and the controller's internal state (PID:
    its integrals and derivative filters); inputs ``dC_theta, dC_phi`` (torques added to the
    controller's output); outputs the plant's six states. Bad input raises ``ValueError``.
    """
    control = _control()
    ctrl = resolve_controller(controller)
    plant, dt = check_plant(plant), _dt(dt)
    dtype = _dtype()
    params, model = _params(plant_params, dtype), _params(model, dtype)
    g = _gains(ctrl, gains, params, model, plant, dtype)
    A, B = (np.asarray(M, float) for M in _loop_matrices(ctrl, g, params, model, plant, dt))
    n = A.shape[0]
    C = np.eye(6, n)
    states = list(STATE_NAMES) + _controller_state_names(ctrl, g, model)
    kind = "continuous" if dt is None else "digital"  # python-control allows no '.' in a name
    return control.ss(A, B, C, np.zeros((6, 2)), *(() if dt is None else (dt,)),
                      states=states, inputs=list(DISTURBANCE_NAMES), outputs=list(STATE_NAMES),
                      name=f"{ctrl.name.replace('.', '_')} closed loop ({kind})")
