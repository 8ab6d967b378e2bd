"""λ_g tuners for :class:`deepc_casadi.DeePC` (the interface is :class:`deepc_casadi.Tuner`).

* :class:`FixedTuner` — one λ_g for every step (the paper's baseline, 0.03);
* :class:`SarsaTuner` — the paper's S-DeePC SARSA Q-table, trained offline, learning online;
* :class:`HankeRausTuner` — offline, from the data: the peak of the Hanke-Raus score;
* :class:`DeePCHuntTuner` — offline: gradient descent on closed-loop episodes of a surrogate.
"""

from .deepc_hunt import DeePCHuntTuner
from .fixed import FixedTuner
from .hanke_raus import HankeRausTuner
from .sarsa import SarsaTuner

__all__ = ["FixedTuner", "SarsaTuner", "HankeRausTuner", "DeePCHuntTuner"]
