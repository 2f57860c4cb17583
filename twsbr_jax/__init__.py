"""twsbr_jax: batched simulation of a two-wheeled self-balancing robot (Dogan & Onen) under
PID, LQR and sliding-mode control, in JAX.

Importing the package changes no global state. Entry points configure the process: the ``twsbr``
command line does; a script calls :func:`configure_cpu` (a JAX host device per core, the
package's XLA:CPU options) and ``jax.config.update("jax_enable_x64", True)`` for float64 before
computing anything. The model is described in ``docs/model.md``.
"""

__version__ = "0.1.0"

import logging as _logging

from ._config import configure_cpu as configure_cpu
from ._sweep import plan_sweep as plan_sweep
from ._sweep import sweep as sweep
from ._tuning import Adam as Adam
from ._tuning import CostWeights as CostWeights
from ._tuning import Evaluation as Evaluation
from ._tuning import Gradient as Gradient
from ._tuning import Objective as Objective
from ._tuning import Tunable as Tunable
from ._tuning import TunePlan as TunePlan
from ._tuning import TuneResult as TuneResult
from ._tuning import plan_tuning as plan_tuning
from ._tuning import tune as tune
from ._tuning import tune_multistart as tune_multistart
from .controllers import LQR as LQR
from .controllers import PID as PID
from .controllers import SMC as SMC
from .controllers import Controller as Controller
from .controllers import LQRGains as LQRGains
from .controllers import Observation as Observation
from .controllers import PIDGains as PIDGains
from .controllers import SMCGains as SMCGains
from .controllers import get_controller as get_controller
from .hardware import Channels as Channels
from .hardware import Hardware as Hardware
from .maps import MapResult as MapResult
from .maps import robustness_map as robustness_map
from .metrics import METRIC_NAMES as METRIC_NAMES
from .metrics import Metrics as Metrics
from .params import PlantParams as PlantParams
from .params import paper_coefficients as paper_coefficients
from .plan import Execution as Execution
from .plan import SimOptions as SimOptions
from .plan import Space as Space
from .plan import SweepPlan as SweepPlan
from .plant import Inputs as Inputs
from .plant import RobotState as RobotState
from .plant import paper_dynamics as paper_dynamics
from .rollout import Scenario as Scenario
from .rollout import SimConfig as SimConfig
from .rollout import Slots as Slots
from .rollout import Trajectory as Trajectory
from .rollout import make_config as make_config
from .rollout import simulate as simulate
from .rollout import simulate_batch as simulate_batch
from .worst import Search as Search
from .worst import margin as margin
from .worst import worst_case as worst_case

# Messages of the library are records of the logger "twsbr_jax" (and its children); how they
# are shown is the application's business (the `twsbr` command line prints them).
_logging.getLogger(__name__).addHandler(_logging.NullHandler())
