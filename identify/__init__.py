"""Identification of the plant's friction, flow gain and valve parameters from rig logs.

``pneuleg identify LOG.csv...`` (``pneuleg.commands.identify``) fits by multiple shooting through
the differentiable plant (``identify.core``), with an optax multi-start search, a
Levenberg-Marquardt finish and a ``scipy.optimize.least_squares`` second opinion (``identify.fit``).
"""

from .fit import Identification as Identification
from .fit import identify as identify
from .fit import parse_free as parse_free
from .record import IdentificationReport as IdentificationReport
from .report import demo_section as demo_section

__all__ = ["Identification", "IdentificationReport", "demo_section", "identify", "parse_free"]
