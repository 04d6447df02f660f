"""pneuleg_jax: a differentiable model of the pneumatically actuated leg of Li, Yan and Su.

What users import; everything else is internal.
"""

from .controller import chamber_energies as chamber_energies
from .controller import energy_pd as energy_pd
from .controller import run_controller as run_controller
from .controller import setpoint_energies as setpoint_energies
from .params import PAPER_GAINS as PAPER_GAINS
from .params import PAPER_SCENARIO as PAPER_SCENARIO
from .params import Gains as Gains
from .params import Params as Params
from .params import Scenario as Scenario
from .rollout import Trajectory as Trajectory
from .rollout import closed_loop as closed_loop
from .rollout import open_loop as open_loop
from .settings import Settings as Settings
from .summary import summarize as summarize

__all__ = [
    "Gains",
    "PAPER_GAINS",
    "PAPER_SCENARIO",
    "Params",
    "Scenario",
    "Settings",
    "Trajectory",
    "chamber_energies",
    "closed_loop",
    "energy_pd",
    "open_loop",
    "run_controller",
    "setpoint_energies",
    "summarize",
]

__version__ = "0.1.0"
