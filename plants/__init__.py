"""Plants for deepc-casadi: discrete-time plants as CasADi Functions, and noise models.

This package depends only on casadi, numpy, scipy and python-control.

Examples
--------
>>> import numpy as np
>>> from plants import GaussianNoise, collect_data, paper_lti
>>> plant = paper_lti()
>>> u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
>>> x, y_clean = plant.simulate_open_loop(u)
>>> bool(np.abs(y - y_clean).max() < 1e-2)
True
"""

from .changes import ChangingPlant, changing_lti, paper_lti_change, triple_mass_spring_change
from .constructors import from_matrices, from_ode, from_statespace
from .data import collect_data
from .noise import (
    GaussianNoise,
    NoiseModel,
    NoNoise,
    ScheduledNoise,
    UniformNoise,
    gaussian_doubling,
    uniform_doubling,
)
from .plant import Plant
from .systems import paper_lti, triple_mass_spring

__all__ = [
    "Plant",
    "from_matrices",
    "from_statespace",
    "from_ode",
    "paper_lti",
    "triple_mass_spring",
    "NoiseModel",
    "NoNoise",
    "GaussianNoise",
    "UniformNoise",
    "ScheduledNoise",
    "gaussian_doubling",
    "uniform_doubling",
    "collect_data",
    "ChangingPlant",
    "changing_lti",
    "paper_lti_change",
    "triple_mass_spring_change",
]
