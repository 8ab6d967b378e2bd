"""The units of work of the experiments: train a tuner, run one closed loop.

They are module-level functions of one picklable argument, so that :func:`run_tasks` can send
them to other processes or to a Dask cluster. Controllers are rebuilt from the scenario in
each process (the generated C comes from the disk cache) and kept per process.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..online import OnlineData
from .scenarios import Scenario

__all__ = ["RunTask", "TrainTask", "TunerSpec", "evaluate", "train", "tuner_seed"]

# one cache per thread: a Dask worker may run several tasks at once in one process, and a
# DeePC object keeps per-run state (warm starts, the fallback plan)
_LOCAL = threading.local()


def controller_for(scenario: Scenario, data_seed: int, solver: str):
    """The scenario's controller, built once per process and reset before each use."""
    cache = getattr(_LOCAL, "controllers", None)
    if cache is None:
        cache = _LOCAL.controllers = {}
    key = (scenario.key(), data_seed, solver)
    ctrl = cache.get(key)
    if ctrl is None:
        ctrl = cache[key] = scenario.make_controller(data_seed, solver=solver)
    ctrl.reset()
    return ctrl


def tuner_seed(seed: int) -> int:
    """The seed of a tuner's own random draws in the run with noise seed ``seed``.

    ``simulate`` draws the noise from ``default_rng(seed)``; a tuner seeded with the same
    number would draw the same stream (S-DeePC's exploration would then be a function of the
    noise). This derives an independent stream from ``seed``.

    Parameters
    ----------
    seed : int
        The run's noise seed.

    Returns
    -------
    int
        A 63-bit seed, the same for the same ``seed``.

    Examples
    --------
    >>> tuner_seed(3) == tuner_seed(3) != 3
    True
    """
    return int(np.random.SeedSequence([int(seed), 1]).generate_state(1, np.uint64)[0] >> 1)


@dataclass(frozen=True)
class TunerSpec:
    """How to build a tuner in a worker: an entry's ``build`` and what its training gave.

    Attributes
    ----------
    name : str
        The tuner's name (a key of the registry, or a plug-in's name).
    info : dict
        What the entry's training returned (``lambda_g``, a table's ``path``, ...) plus
        build options (S-DeePC: ``explore``, ``learn``); empty for an untrained tuner.
    factory : callable or None
        ``factory(ctx: TunerContext) -> Tuner``, a module-level function or an
        :class:`~deepc_casadi.experiments.registry.ImportedFactory` (both pickle by name);
        None: the ``build`` of the built-in entry called :attr:`name`.
    """

    name: str
    info: dict = field(default_factory=dict)
    factory: Callable | None = None

    def build(self, scenario: Scenario, controller, seed: int):
        """The tuner object for one run.

        Parameters
        ----------
        scenario : Scenario
            The run's setting.
        controller : DeePC
            The run's controller.
        seed : int
            Seed of the tuner's own draws.

        Returns
        -------
        Tuner
            A new tuner from :attr:`factory` (or the built-in entry's ``build``).

        Raises
        ------
        ValueError
            For an unknown built-in name, or what the factory raises.
        """
        from .registry import BUILTIN, TunerContext

        factory = self.factory
        if factory is None:
            if self.name not in BUILTIN:
                raise ValueError(f"unknown tuner {self.name!r} (no factory given)")
            factory = BUILTIN[self.name].build
        return factory(TunerContext(scenario, controller, seed, dict(self.info)))


@dataclass(frozen=True)
class RunTask:
    """One closed-loop run: a tuner on a scenario with one noise seed.

    Attributes
    ----------
    scenario : Scenario
        The evaluation setting (plant, data, controller, noise, run length).
    tuner : str
        Label of the run, returned with its results (a tuner name, or the swept value).
    spec : TunerSpec
        How to build the tuner.
    seed : int
        Seed of the evaluation noise and of the tuner's own draws.
    data_seed : int
        Seed of the controller's data set (default 1).
    solver : str
        QP solver of the controller (default ``"daqp"``).
    overrides : dict
        :class:`~deepc_casadi.DeePC` keywords replacing the scenario's; when not empty, a
        fresh controller is built for this run instead of the per-process one.
    online : OnlineData or None
        The closed loop's data policy (``simulate(data=...)``); not None: a fresh controller
        for this run too (its data change during the run). None: the data are kept.
    """

    scenario: Scenario
    tuner: str  # label
    spec: TunerSpec
    seed: int
    data_seed: int = 1
    solver: str = "daqp"
    overrides: dict = field(default_factory=dict)
    online: OnlineData | None = None


def evaluate(task: RunTask) -> dict:
    """Run ``task`` and return its signals (plain arrays) and timings.

    Solver warnings are silenced during the run: each step's outcome is in ``status``.

    Parameters
    ----------
    task : RunTask
        The run to do.

    Returns
    -------
    dict
        ``tuner`` (the label), ``seed`` and ``data_seed`` of the task; the signals of
        :class:`~deepc_casadi.SimulationResult` over the ``steps`` samples: ``y``,
        ``y_true`` and ``r`` of shape ``(steps, p)``, ``u`` of shape ``(steps, m)``,
        ``lambda_g`` and ``solve_time`` (s) of shape ``(steps,)`` (NaN while not
        controlling), ``status`` (list of str), ``outcome`` (per step the
        :class:`~deepc_casadi.checks.Outcome`, None while not controlling) and
        ``control_start`` (int); ``data_updates``, the data updates made and refused
        (0, 0 without :attr:`RunTask.online`); and ``wall_time`` and ``cpu_time``, the wall
        and CPU (user + system of this process) seconds the closed loop took.
    """
    from .. import simulate

    sc = task.scenario
    if task.overrides or task.online is not None:
        ctrl = sc.make_controller(task.data_seed, solver=task.solver, **task.overrides)
    else:
        ctrl = controller_for(sc, task.data_seed, task.solver)
    tuner = task.spec.build(sc, ctrl, tuner_seed(task.seed))
    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        # the run records every step's status; per-step solver warnings would flood the screen
        warnings.simplefilter("ignore")
        res = simulate(
            sc.make_plant(),
            ctrl,
            tuner,
            steps=sc.steps,
            reference=sc.reference,
            noise=sc.make_noise(),
            x0=sc.initial_state(),
            seed=task.seed,
            control_start=sc.control_start,
            data=task.online,
        )
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dict(
        tuner=task.tuner,
        seed=task.seed,
        data_seed=task.data_seed,
        y=res.y,
        y_true=res.y_true,
        u=res.u,
        r=res.r,
        lambda_g=res.lambda_g,
        status=list(res.status),
        outcome=list(res.outcome),
        solve_time=res.solve_time,
        control_start=res.control_start,
        data_updates=(
            sum(e.updated for e in res.data_updates),
            sum(not e.updated for e in res.data_updates),
        ),
        wall_time=wall,
        cpu_time=cpu,
    )


@dataclass(frozen=True)
class TrainTask:
    """Offline training of one tuner on a scenario.

    Attributes
    ----------
    scenario : Scenario
        The setting to train on (its controller, noise and initial state).
    name : str
        The tuner's name (results and file names).
    budget : int
        The training budget in the entry's unit (S-DeePC: samples per λ_g value of the
        grid-mode training; DeePC-Hunt: epochs; 0 when the tuner has none).
    trainer : callable or None
        ``trainer(ctx: TrainContext) -> dict``, a module-level function (pickled by name);
        None: the ``train`` of the built-in entry called :attr:`name`.
    path : str
        File name (without or with suffix) a trainer may save to; its folder must exist.
    data_seed : int
        Seed of the controller's data set (default 1).
    solver : str
        QP solver of the controller (default ``"daqp"``).
    seed : int
        Seed of the training draws (default 12345).
    options : dict
        Extra tuner keywords (S-DeePC: ``window``, ``epsilon``, ``alpha``, ...) over the
        defaults, which take the window and the λ_g grid from the scenario.
    """

    scenario: Scenario
    name: str
    budget: int
    trainer: Callable | None = None
    path: str = ""
    data_seed: int = 1
    solver: str = "daqp"
    seed: int = 12345
    options: dict = field(default_factory=dict)


def train(task: TrainTask) -> dict:
    """Train one tuner; return the figures its entry's ``train`` gives, with the timing.

    The built-in trainers: Hanke-Raus fits λ_g on the controller for the reference
    ``Scenario.hanke_ref``; DeePC-Hunt trains on a perturbed model of the plant (A by 1 %
    noise, B by +5 %), from random initial states, retrying with another seed (up to 5
    attempts) when a training step's QP fails, and keeping the attempt with the fewest
    failed steps; SARSA trains in grid mode and saves its table to ``task.path``.

    Parameters
    ----------
    task : TrainTask
        The training to do.

    Returns
    -------
    dict
        What the trainer returned (Hanke-Raus and DeePC-Hunt: ``lambda_g``; DeePC-Hunt also
        ``epochs``, ``costs``, ``attempts``, ``failed_steps``, ``training_steps``; SARSA:
        ``path``, ``runs``, ``decisions``, ``visited_states``, ``ranges``), and always
        ``kind`` (the name), ``budget``, ``train_time`` and ``train_cpu`` (wall and CPU
        seconds).

    Raises
    ------
    ValueError
        For a built-in name without training.
    RuntimeError
        If every DeePC-Hunt attempt raises (e.g. a solver whose answers cannot be
        differentiated).
    """
    from .registry import BUILTIN, TrainContext

    trainer = task.trainer
    if trainer is None:
        entry = BUILTIN.get(task.name)
        if entry is None or entry.train is None:
            raise ValueError(f"unknown tuner kind to train {task.name!r}")
        trainer = entry.train
    sc = task.scenario
    ctrl = controller_for(sc, task.data_seed, task.solver)
    ctx = TrainContext(
        sc, ctrl, sc.make_plant(), task.budget, task.seed, task.path, dict(task.options)
    )
    t0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        info = dict(trainer(ctx))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dict(info, kind=task.name, budget=task.budget, train_time=wall, train_cpu=cpu)
