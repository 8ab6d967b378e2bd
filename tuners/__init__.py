"""λ_g tuners for :class:`deepc_casadi.DeePC` (the interface is :class:`deepc_casadi.Tuner`).

* :class:`FixedTuner` — one λ_g for every step (the paper's baseline, 0.03);
* :class:`SarsaTuner` — the paper's S-DeePC SARSA Q-table, trained offline, learning online;
* :class:`HankeRausTuner` — offline, from the data: the peak of the Hanke-Raus score;
* :class:`DeePCHuntTuner` — offline: gradient descent on closed-loop episodes of a surrogate;
* :class:`BestFixedTuner` — the sweep's best fixed λ_g on training seeds (the bar to clear);
* :class:`DataNormalizedTuner` — λ_g = β·Nc (Mattsson et al. 2024), alone or around a tuner;
* :class:`CrossingTuner` — online, per step: the num/den crossing rule of Breschi et al. 2023
  adapted to λ_g.
"""

from .best_fixed import BestFixedTuner
from .crossing import CrossingTuner
from .deepc_hunt import DeePCHuntTuner
from .fixed import FixedTuner
from .hanke_raus import HankeRausTuner
from .normalized import DataNormalizedTuner
from .sarsa import SarsaTuner

__all__ = [
    "FixedTuner",
    "SarsaTuner",
    "HankeRausTuner",
    "DeePCHuntTuner",
    "BestFixedTuner",
    "DataNormalizedTuner",
    "CrossingTuner",
]
