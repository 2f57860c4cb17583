"""The three controllers of the paper, each a :class:`Controller` of pure functions, and the LQR
designed from its weights (``lqr-design``)."""

from typing import Any

from twsbr_jax.control.base import Controller as Controller
from twsbr_jax.control.base import Observation as Observation
from twsbr_jax.control.lqr import LQR as LQR
from twsbr_jax.control.lqr import LQRGains as LQRGains
from twsbr_jax.control.lqr_weights import LQR_DESIGN as LQR_DESIGN
from twsbr_jax.control.lqr_weights import LQRWeights as LQRWeights
from twsbr_jax.control.pid import PID as PID
from twsbr_jax.control.pid import PIDGains as PIDGains
from twsbr_jax.control.pid import PIDState as PIDState
from twsbr_jax.control.schedule import PID_SCHEDULED as PID_SCHEDULED
from twsbr_jax.control.schedule import SMC_SCHEDULED as SMC_SCHEDULED
from twsbr_jax.control.schedule import ScheduledPIDGains as ScheduledPIDGains
from twsbr_jax.control.schedule import ScheduledSMCGains as ScheduledSMCGains
from twsbr_jax.control.schedule import scheduled as scheduled
from twsbr_jax.control.smc import SMC as SMC
from twsbr_jax.control.smc import SMCGains as SMCGains
from twsbr_jax.control.smc import smc as smc

#: The built-in controllers by name (``smc-sign``: the SMC with ``sign`` switching; ``lqr-design``:
#: the LQR whose gains are its weights, ``K`` designed on the nominal model at the start;
#: ``smc-scheduled``, ``pid-scheduled``: the SMC and the PID whose gains are a smooth function of
#: the body mass they read, docs/model.md §6.4).
CONTROLLERS: dict[str, Controller[Any]] = {"lqr": LQR, "smc": SMC, "smc-sign": smc("sign"), "pid": PID,
                                           "lqr-design": LQR_DESIGN, "smc-scheduled": SMC_SCHEDULED,
                                           "pid-scheduled": PID_SCHEDULED}


def get_controller(name: str) -> Controller:
    """A built-in controller by name (:data:`CONTROLLERS`)."""
    try:
        return CONTROLLERS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown controller {name!r}; choose from {', '.join(CONTROLLERS)}") from None


def builtin_name(controller: Controller) -> str | None:
    """The name under which ``controller`` is built in, or None for a user's own (whatever its
    ``name``: a user's controller called ``pid`` is not the built-in PID)."""
    return next((k for k, v in CONTROLLERS.items() if v is controller), None)


def resolve_controller(controller: str | Controller) -> Controller:
    """A :class:`Controller` given itself or a built-in name: called where a user's value enters
    the library (``plan_sweep``, ``plan_tuning``, ...), never by the layers below, which take the
    :class:`Controller` (``tests/study/test_plan.py`` counts its calls for a sweep)."""
    if isinstance(controller, Controller):
        return controller
    return get_controller(controller)
