"""The paper's evaluation as experiments: scenarios, tasks, runners, metrics and reports.

This package (with :mod:`deepc_casadi.cli`) is the one place that wires the core, the plants
and the tuners together; the core modules never import it.
"""

from .commands import SIZES, TUNERS, RunOptions, compare, sweep, train_sarsa
from .metrics import knee_index, mean_ci95, run_metrics, window_features, window_objective
from .registry import TrainContext, TunerContext, TunerEntry, available_tuners, resolve_tuner
from .runner import run_tasks
from .scenario_file import ScenarioFileError, load_scenario
from .scenarios import SCENARIOS, Scenario, get_scenario
from .studies import sensitivity

__all__ = [
    "SCENARIOS",
    "SIZES",
    "TUNERS",
    "RunOptions",
    "Scenario",
    "ScenarioFileError",
    "TrainContext",
    "TunerContext",
    "TunerEntry",
    "available_tuners",
    "load_scenario",
    "resolve_tuner",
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
