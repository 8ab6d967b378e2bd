"""deepc-casadi: Data-enabled Predictive Control built in CasADi, with pluggable λ_g tuners.

>>> import deepc_casadi as dc
>>> sorted(set(["DeePC", "simulate", "hankel"]) - set(dc.__all__))
[]
"""

from .backends import available_solvers
from .controller import DeePC, DeePCSolution
from .hankel import check_persistency, hankel
from .online import OnlineData
from .simulate import ClosedLoopHistory, SimulationResult, simulate
from .tuning import Tuner

__all__ = [
    "DeePC",
    "DeePCSolution",
    "hankel",
    "check_persistency",
    "simulate",
    "OnlineData",
    "SimulationResult",
    "ClosedLoopHistory",
    "Tuner",
    "available_solvers",
]

__version__ = "0.1.0"
