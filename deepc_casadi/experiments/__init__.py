"""The paper's evaluation as experiments: scenarios, tasks, runners, metrics and reports.

This package (with :mod:`deepc_casadi.cli`) is the one place that wires the core, the plants
and the tuners together; the core modules never import it.
"""

from .commands import SIZES, TUNERS, RunOptions, compare, sensitivity, sweep, train_sarsa
from .metrics import knee_index, mean_ci95, run_metrics, window_features, window_objective
from .runner import run_tasks
from .scenarios import SCENARIOS, Scenario, get_scenario

__all__ = [
    "SCENARIOS",
    "SIZES",
    "TUNERS",
    "RunOptions",
    "Scenario",
    "compare",
    "get_scenario",
    "knee_index",
    "mean_ci95",
    "run_metrics",
    "run_tasks",
    "sensitivity",
    "sweep",
    "train_sarsa",
    "window_features",
    "window_objective",
]
