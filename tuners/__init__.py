"""λ_g tuners for :class:`deepc_casadi.DeePC` (the interface is :class:`deepc_casadi.Tuner`).

Available now: :class:`FixedTuner`. The SARSA (S-DeePC), Hanke-Raus and DeePC-Hunt tuners are
the subject of their own issue and are not in this package yet.
"""

from .fixed import FixedTuner

__all__ = ["FixedTuner"]
