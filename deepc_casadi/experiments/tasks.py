"""The units of work of the experiments: train a tuner, run one closed loop.

They are module-level functions of one picklable argument, so that :func:`run_tasks` can send
them to other processes or to a Dask cluster. Controllers are rebuilt from the scenario in
each process (the generated C comes from the disk cache) and kept per process.
"""

from __future__ import annotations

import threading
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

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
    """How to build a tuner in a worker.

    ``kind`` is ``"fixed"`` (λ_g = ``value``), ``"hanke"`` and ``"hunt"`` (their fitted λ_g in
    ``value``: both are offline tuners whose online behaviour is that constant), or
    ``"sarsa"`` (the table saved at ``path``, deployed with ``explore``/``learn``).

    Attributes
    ----------
    kind : {"fixed", "hanke", "hunt", "sarsa"}
        Tuner kind.
    value : float
        λ_g of the constant kinds (NaN by default: it must be given for them).
    path : str
        SARSA table file written by :meth:`tuners.SarsaTuner.save` (``"sarsa"`` only).
    explore : bool
        Deploy the SARSA tuner with ε-greedy exploration on (default True, as in the paper).
    learn : bool
        Deploy the SARSA tuner with online updates of its table on (default True).
    """

    kind: str
    value: float = float("nan")
    path: str = ""
    explore: bool = True
    learn: bool = True

    def build(self, seed: int):
        """The tuner object for one run seeded by ``seed``.

        Parameters
        ----------
        seed : int
            Seed of the SARSA tuner's exploration draws (unused by the constant kinds).

        Returns
        -------
        tuners.FixedTuner or tuners.SarsaTuner
            A new tuner: a :class:`~tuners.FixedTuner` at :attr:`value` for ``"fixed"``,
            ``"hanke"`` and ``"hunt"``, the table at :attr:`path` loaded as a
            :class:`~tuners.SarsaTuner` for ``"sarsa"``.

        Raises
        ------
        ValueError
            For an unknown :attr:`kind`, a :attr:`value` that is not a finite number > 0
            (constant kinds), or a file that is not a valid SARSA table.
        FileNotFoundError
            If the SARSA table file does not exist.
        """
        from tuners import FixedTuner, SarsaTuner

        if self.kind in ("fixed", "hanke", "hunt"):
            return FixedTuner(self.value)
        if self.kind == "sarsa":
            tuner = SarsaTuner.load(self.path, seed=seed)
            tuner.explore, tuner.learn = self.explore, self.learn
            return tuner
        raise ValueError(f"unknown tuner kind {self.kind!r}")


@dataclass(frozen=True)
class RunTask:
    """One closed-loop run: a tuner on a scenario with one noise seed.

    Attributes
    ----------
    scenario : Scenario
        The evaluation setting (plant, data, controller, noise, run length).
    tuner : str
        Label of the run, returned with its results (a tuner key of
        :data:`~deepc_casadi.experiments.TUNERS`, or the swept value).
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
    """

    scenario: Scenario
    tuner: str  # label
    spec: TunerSpec
    seed: int
    data_seed: int = 1
    solver: str = "daqp"
    overrides: dict = field(default_factory=dict)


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
        ``tuner`` (the label) and ``seed`` of the task; the signals of
        :class:`~deepc_casadi.SimulationResult` over the ``steps`` samples: ``y``,
        ``y_true`` and ``r`` of shape ``(steps, p)``, ``u`` of shape ``(steps, m)``,
        ``lambda_g`` and ``solve_time`` (s) of shape ``(steps,)`` (NaN while not
        controlling), ``status`` (list of str) and ``control_start`` (int); and
        ``wall_time``, the seconds the closed loop took.
    """
    from .. import simulate

    sc = task.scenario
    if task.overrides:
        ctrl = sc.make_controller(task.data_seed, solver=task.solver, **task.overrides)
    else:
        ctrl = controller_for(sc, task.data_seed, task.solver)
    tuner = task.spec.build(tuner_seed(task.seed))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        # the run records every step's status; per-step solver warnings would flood the screen
        warnings.simplefilter("ignore")
        res = simulate(
            sc.make_plant(),
            ctrl,
            tuner,
            steps=sc.steps,
            reference=0.0,
            noise=sc.make_noise(),
            x0=sc.initial_state(),
            seed=task.seed,
            control_start=sc.control_start,
        )
    wall = time.perf_counter() - t0
    return dict(
        tuner=task.tuner,
        seed=task.seed,
        y=res.y,
        y_true=res.y_true,
        u=res.u,
        r=res.r,
        lambda_g=res.lambda_g,
        status=list(res.status),
        solve_time=res.solve_time,
        control_start=res.control_start,
        wall_time=wall,
    )


@dataclass(frozen=True)
class TrainTask:
    """Offline training of one tuner on a scenario (``kind`` sarsa, hanke or hunt).

    Attributes
    ----------
    scenario : Scenario
        The setting to train on (its controller, noise and initial state).
    kind : {"sarsa", "hanke", "hunt"}
        Tuner to train.
    budget : int
        SARSA: samples per λ_g value of the grid-mode training; DeePC-Hunt: epochs;
        Hanke-Raus: unused (0 by convention).
    path : str
        File the SARSA table is saved to (``"sarsa"`` only; its folder must exist).
    data_seed : int
        Seed of the controller's data set (default 1).
    solver : str
        QP solver of the controller (default ``"daqp"``).
    seed : int
        Seed of the training draws (default 12345).
    sarsa : dict
        :class:`~tuners.SarsaTuner` keywords (``window``, ``epsilon``, ``alpha``, ...) over
        the defaults, which take the window and the λ_g grid from the scenario.
    """

    scenario: Scenario
    kind: str
    budget: int
    path: str = ""  # where SARSA saves its table
    data_seed: int = 1
    solver: str = "daqp"
    seed: int = 12345
    sarsa: dict = field(default_factory=dict)  # SarsaTuner keywords (window, epsilon, ...)


def _surrogate(plant, seed: int = 7):
    """The plant with every entry of A perturbed by 1 % and B by +5 % (DeePC-Hunt's model)."""
    from plants import from_matrices

    A, B, C, D = plant.matrices
    rng = np.random.default_rng(seed)
    A2 = A * (1.0 + 0.01 * rng.standard_normal(A.shape))
    return from_matrices(A2, 1.05 * B, C, D, dt=plant.dt, name="surrogate")


def train(task: TrainTask) -> dict:
    """Train one tuner; return its ``lambda_g`` or its table's ``path``, and the figures.

    Hanke-Raus fits λ_g on the controller for the reference ``Scenario.hanke_ref``;
    DeePC-Hunt trains on a perturbed model of the plant (A by 1 % noise, B by +5 %), from
    random initial states, retrying with another seed (up to 5 attempts) when a training
    step's QP fails, and keeping the attempt with the fewest failed steps; SARSA trains in
    grid mode and saves its table to ``task.path``.

    Parameters
    ----------
    task : TrainTask
        The training to do.

    Returns
    -------
    dict
        Always ``kind``, ``budget`` and ``train_time`` (s). Hanke-Raus and DeePC-Hunt:
        ``lambda_g``; DeePC-Hunt also ``epochs`` (λ_g after each epoch), ``costs``,
        ``attempts``, ``failed_steps`` (of the attempt kept) and ``training_steps``.
        SARSA: ``path``, ``runs``, ``decisions``, ``visited_states`` (the share of visited
        table states) and ``ranges`` (the learned bin ranges).

    Raises
    ------
    ValueError
        For an unknown ``task.kind``.
    RuntimeError
        If every DeePC-Hunt attempt raises (e.g. a solver whose answers cannot be
        differentiated).
    """
    sc = task.scenario
    ctrl = controller_for(sc, task.data_seed, task.solver)
    plant = sc.make_plant()
    t0 = time.perf_counter()
    out: dict = dict(kind=task.kind, budget=task.budget)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if task.kind == "hanke":
            from tuners import HankeRausTuner

            hr = HankeRausTuner(on_l1="ignore")
            ref = np.asarray(sc.hanke_ref, float)[: plant.ny]
            out["lambda_g"] = float(hr.fit(ctrl, y_ref=ref))
        elif task.kind == "hunt":
            out.update(_train_hunt(task, sc, plant, ctrl))
        elif task.kind == "sarsa":
            from tuners import SarsaTuner

            tuner = SarsaTuner(
                **dict(dict(window=sc.window, actions=sc.action_grid), **task.sarsa),
                seed=task.seed,
            )
            log = tuner.train(
                plant,
                ctrl,
                mode="grid",
                samples_per_action=task.budget,
                noise=sc.make_noise(),
                x0=sc.initial_state(),
                control_start=sc.control_start,
                seed=task.seed,
                progress=False,
            )
            tuner.save(task.path)
            out.update(
                path=task.path,
                runs=int(log["runs"]),
                decisions=int(log["decisions"]),
                visited_states=float(log["visited_states"]),
                ranges=[float(v) for v in log["ranges"]],
            )
        else:
            raise ValueError(f"unknown tuner kind to train {task.kind!r}")
    out["train_time"] = time.perf_counter() - t0
    return out


def _train_hunt(task: TrainTask, sc: Scenario, plant, ctrl) -> dict:
    from tuners import DeePCHuntTuner

    sur = _surrogate(plant)
    x_c = sc.initial_state()
    std = sc.hunt_x0_std
    errors, best = [], None
    # a step whose QP fails gets the fallback input and no derivative, which biases the
    # epoch's gradient: retry with the next x0 stream (and noise), keep the attempt with the
    # fewest failed steps. An error of the fit itself (e.g. a solver whose answers cannot be
    # differentiated) is also retried, then raised.
    for attempt in range(5):
        hunt = DeePCHuntTuner(
            sur,
            epochs=task.budget,
            steps=sc.hunt_steps,
            x0=lambda rng, x_c=x_c, std=std: x_c + rng.normal(0.0, std, x_c.size),
            seed=task.seed + attempt,
            noise_variance=float(sc.noise[1]),
        )
        try:
            lam = float(hunt.fit(ctrl))
        except RuntimeError as err:
            errors.append(f"attempt {attempt}: {err}")
            continue
        failed = sum(h.failed_steps for h in hunt.history)
        result = dict(
            lambda_g=lam,
            epochs=[float(h.lambdas["lambda_g"]) for h in hunt.history],
            costs=[float(h.cost) for h in hunt.history],
            attempts=attempt + 1,
            failed_steps=failed,
            training_steps=task.budget * sc.hunt_steps,
        )
        if best is None or failed < best["failed_steps"]:
            best = result
        if failed == 0:
            return result
    if best is None:
        raise RuntimeError("DeePC-Hunt training failed on every attempt: " + "; ".join(errors))
    best["attempts"] = attempt + 1  # attempts made (the one kept had the fewest failures)
    return best
