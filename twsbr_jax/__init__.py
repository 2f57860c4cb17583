"""twsbr_jax: batched simulation of a two-wheeled self-balancing robot (Dogan & Onen) under
PID, LQR and sliding-mode control, in JAX.

Importing the package changes no global state. Entry points configure the process: the ``twsbr``
command line does; a script calls :func:`configure_cpu` (a JAX host device per core, the
package's XLA:CPU options) and ``jax.config.update("jax_enable_x64", True)`` for float64 before
computing anything. The model is described in ``docs/model.md``.
"""

import logging as _logging

from twsbr_jax.analysis.certify import Certificate as Certificate
from twsbr_jax.analysis.certify import certify as certify
from twsbr_jax.analysis.first_fall import FirstFall as FirstFall
from twsbr_jax.analysis.first_fall import first_fall as first_fall
from twsbr_jax.analysis.margin import margin as margin
from twsbr_jax.analysis.rare import FallProbability as FallProbability
from twsbr_jax.analysis.rare import RareSearch as RareSearch
from twsbr_jax.analysis.rare import fall_probability as fall_probability
from twsbr_jax.analysis.report import Budgets as Budgets
from twsbr_jax.analysis.report import Design as Design
from twsbr_jax.analysis.report import Uncertainty as Uncertainty
from twsbr_jax.analysis.report import report as report
from twsbr_jax.analysis.sensitivity import Sobol as Sobol
from twsbr_jax.analysis.sensitivity import SobolResult as SobolResult
from twsbr_jax.analysis.sensitivity import sensitivity as sensitivity
from twsbr_jax.analysis.tracking import HARDWARE_ENVELOPE as HARDWARE_ENVELOPE
from twsbr_jax.analysis.tracking import EnvelopeTracking as EnvelopeTracking
from twsbr_jax.analysis.tracking import envelope_tracking as envelope_tracking
from twsbr_jax.analysis.verify import Verification as Verification
from twsbr_jax.analysis.verify import VerifyOptions as VerifyOptions
from twsbr_jax.analysis.verify import verify_design as verify_design
from twsbr_jax.analysis.worst import Search as Search
from twsbr_jax.analysis.worst import worst_case as worst_case
from twsbr_jax.control import LQR as LQR
from twsbr_jax.control import LQR_DESIGN as LQR_DESIGN
from twsbr_jax.control import PID as PID
from twsbr_jax.control import SMC as SMC
from twsbr_jax.control import Controller as Controller
from twsbr_jax.control import LQRGains as LQRGains
from twsbr_jax.control import LQRWeights as LQRWeights
from twsbr_jax.control import Observation as Observation
from twsbr_jax.control import PIDGains as PIDGains
from twsbr_jax.control import ScheduledPIDGains as ScheduledPIDGains
from twsbr_jax.control import ScheduledSMCGains as ScheduledSMCGains
from twsbr_jax.control import SMCGains as SMCGains
from twsbr_jax.control import get_controller as get_controller
from twsbr_jax.control import scheduled as scheduled
from twsbr_jax.core.version import __version__ as __version__
from twsbr_jax.model.disturbance import DisturbanceSignal as DisturbanceSignal
from twsbr_jax.model.hardware import Channels as Channels
from twsbr_jax.model.hardware import Hardware as Hardware
from twsbr_jax.model.params import PlantParams as PlantParams
from twsbr_jax.model.params import paper_coefficients as paper_coefficients
from twsbr_jax.model.plant import Inputs as Inputs
from twsbr_jax.model.plant import RobotState as RobotState
from twsbr_jax.model.plant import paper_dynamics as paper_dynamics
from twsbr_jax.runtime.config import configure_cpu as configure_cpu
from twsbr_jax.sim.metrics import METRIC_NAMES as METRIC_NAMES
from twsbr_jax.sim.metrics import Metrics as Metrics
from twsbr_jax.sim.rollout import Scenario as Scenario
from twsbr_jax.sim.rollout import SimConfig as SimConfig
from twsbr_jax.sim.rollout import Trajectory as Trajectory
from twsbr_jax.sim.rollout import make_config as make_config
from twsbr_jax.sim.rollout import simulate as simulate
from twsbr_jax.sim.rollout import simulate_batch as simulate_batch
from twsbr_jax.sim.slots import Slots as Slots
from twsbr_jax.study.axes import Grid as Grid
from twsbr_jax.study.axes import LogNormal as LogNormal
from twsbr_jax.study.axes import LogUniform as LogUniform
from twsbr_jax.study.axes import Normal as Normal
from twsbr_jax.study.axes import TruncNormal as TruncNormal
from twsbr_jax.study.axes import Uniform as Uniform
from twsbr_jax.study.axes import Values as Values
from twsbr_jax.study.maps import MapResult as MapResult
from twsbr_jax.study.maps import robustness_map as robustness_map
from twsbr_jax.study.plan import Execution as Execution
from twsbr_jax.study.plan import SimOptions as SimOptions
from twsbr_jax.study.plan import Space as Space
from twsbr_jax.study.plan import SweepPlan as SweepPlan
from twsbr_jax.study.signals import SignalAxis as SignalAxis
from twsbr_jax.study.sweep import plan_sweep as plan_sweep
from twsbr_jax.study.sweep import sweep as sweep
from twsbr_jax.tuning import Adam as Adam
from twsbr_jax.tuning import CostWeights as CostWeights
from twsbr_jax.tuning import Evaluation as Evaluation
from twsbr_jax.tuning import Gradient as Gradient
from twsbr_jax.tuning import Objective as Objective
from twsbr_jax.tuning import Robust as Robust
from twsbr_jax.tuning import RobustResult as RobustResult
from twsbr_jax.tuning import Tunable as Tunable
from twsbr_jax.tuning import TunePlan as TunePlan
from twsbr_jax.tuning import TuneResult as TuneResult
from twsbr_jax.tuning import plan_tuning as plan_tuning
from twsbr_jax.tuning import tune as tune
from twsbr_jax.tuning import tune_multistart as tune_multistart
from twsbr_jax.tuning import tune_robust as tune_robust

# Messages of the library are records of the logger "twsbr_jax" (and its children); how they
# are shown is the application's business (the `twsbr` command line prints them).
_logging.getLogger(__name__).addHandler(_logging.NullHandler())
