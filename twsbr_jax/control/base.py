"""What every controller is: pure functions over explicit pytrees (as optax's
``GradientTransformation`` is a pair of them).

A controller sees an :class:`Observation` (the measured state, the integrated references and the
kinematic controller's outputs with their exact rates, docs/model.md §5) and its own internal
model of the plant (nominal parameters). Its internal state evolves in continuous time by
``rates``; the digital loop advances it by one forward-Euler step per period, so the same
functions give both the 1 kHz controller and the continuous closed loop that is linearised for
eigenvalues (``linear.py``).

A user's controller is a :class:`Controller` too: its gains are any pytree of arrays (a
NamedTuple, as for the built-in ones), and sweeps, maps, linear stability and tuning take it as
they take the built-in ones.
"""

from __future__ import annotations

from typing import Any, Callable, Generic, NamedTuple, Protocol, TypeVar

from twsbr_jax.model.params import Coefficients
from twsbr_jax.model.plant import RobotState, Scalar

#: A controller's gains: a pytree of arrays (per robot; a batch adds a leading axis to every
#: leaf), the type parameter of :class:`Controller` (``LQR`` is a ``Controller[LQRGains]``).
Gains = TypeVar("Gains")
_Gains_contra = TypeVar("_Gains_contra", contravariant=True)
#: A controller's internal state: a pytree of arrays (``()`` for a static controller).
ControllerState = Any


class Observation(NamedTuple):
    state: RobotState  # measured robot state (full state feedback)
    s_d: Scalar  # integrated reference distance [m]
    phi_d: Scalar  # integrated reference heading [rad]
    v_d: Scalar  # kinematic controller's forward speed [m/s]
    w_d: Scalar  # kinematic controller's yaw rate [rad/s]
    v_d_dot: Scalar  # its exact time derivative [m/s^2]
    w_d_dot: Scalar  # [rad/s^2]
    model: Coefficients  # the controller's model of the plant (nominal Mp unless told otherwise)
    #: ``(A, B)`` (6, 6) and (6, 2): the plant in use linearised at upright rest on that nominal
    #: model (``model.nonlinear.linearise``), what an LQR is designed on; ``()`` where not given
    linear: Any = ()
    #: the body mass ``Mp`` the robot carries [kg], as the loop knows it (the plant's own; a
    #: mass-scheduled controller's input, ``schedule.py``, which applies its own reading error);
    #: ``()`` where not given
    payload: Any = ()


class InitFn(Protocol[_Gains_contra]):
    def __call__(self, gains: _Gains_contra, obs: Observation) -> ControllerState:
        """The internal state at the start, from the first observation."""


class OutputFn(Protocol[_Gains_contra]):
    def __call__(self, gains: _Gains_contra, cstate: ControllerState,
                 obs: Observation) -> tuple[Scalar, Scalar]:
        """``(C_theta, C_phi)`` [N m]: sum and difference of the wheel torques."""


class RatesFn(Protocol[_Gains_contra]):
    def __call__(self, gains: _Gains_contra, cstate: ControllerState,
                 obs: Observation) -> ControllerState:
        """Time derivative of the internal state (same pytree structure as ``cstate``)."""


class Controller(NamedTuple, Generic[Gains]):
    """Static description of a controller; the gains are a traced pytree passed to each call.

    Used as a static argument of ``jit``: build it once (module level) and reuse it, since a new
    ``Controller`` object compiles a new program.
    """

    name: str  # the ``controller`` column of result tables
    init: InitFn[Gains]
    output: OutputFn[Gains]
    rates: RatesFn[Gains]
    default_gains: Callable[[], Gains]  # the gains when none are given (Table 2 for the paper's)
    #: whether it reads ``Observation.linear``: the loop linearises the plant (a Jacobian of
    #: the dynamics, traced for every loop it builds) only for a controller that does; a user's
    #: controller is taken to read it unless it says otherwise
    reads_linear: bool = True


def no_state(gains: object, obs: Observation) -> ControllerState:
    return ()


def no_rates(gains: object, cstate: ControllerState, obs: Observation) -> ControllerState:
    return ()
