"""Tuning of the energy-PD gains: no overshoot as a hard constraint, minimum error.

``tune_gains(params, scenario, ...) -> Tuning`` (:mod:`tune.api`) runs the nominal or robust
search on the exact model (:mod:`tune.tuner`, :mod:`tune.optimize`, the objective in
:mod:`tune.objective`) and, on request, the CasADi/IPOPT cross-check on the smoothed plant
(:mod:`tune.crosscheck_run`). ``pneuleg tune`` (``pneuleg.commands.tune``) is its command line.
"""

from .api import Robust as Robust
from .api import Tuning as Tuning
from .api import TuningError as TuningError
from .api import tune_gains as tune_gains

__all__ = ["Robust", "Tuning", "TuningError", "tune_gains"]
