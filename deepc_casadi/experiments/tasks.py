"""The units of work of the experiments: train a tuner, run one closed loop.

They are module-level functions of one picklable argument, so that :func:`run_tasks` can send
them to other processes or to a Dask cluster. Controllers are rebuilt from the scenario in
each process (the generated C comes from the disk cache) and kept per process.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .scenarios import Scenario

__all__ = ["RunTask", "TrainTask", "TunerSpec", "evaluate", "train"]

_CONTROLLERS: dict = {}


def controller_for(scenario: Scenario, data_seed: int, solver: str):
    """The scenario's controller, built once per process and reset before each use."""
    key = (scenario.key(), data_seed, solver)
    ctrl = _CONTROLLERS.get(key)
    if ctrl is None:
        ctrl = _CONTROLLERS[key] = scenario.make_controller(data_seed, solver=solver)
    ctrl.reset()
    return ctrl


@dataclass(frozen=True)
class TunerSpec:
    """How to build a tuner in a worker.

    ``kind`` is ``"fixed"`` (λ_g = ``value``), ``"hanke"`` and ``"hunt"`` (their fitted λ_g in
    ``value``: both are offline tuners whose online behaviour is that constant), or
    ``"sarsa"`` (the table saved at ``path``, deployed with ``explore``/``learn``).
    """

    kind: str
    value: float = float("nan")
    path: str = ""
    explore: bool = True
    learn: bool = True

    def build(self, seed: int):
        """The tuner object for one run seeded by ``seed``."""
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
    """One closed-loop run: a tuner on a scenario with one noise seed."""

    scenario: Scenario
    tuner: str  # label
    spec: TunerSpec
    seed: int
    data_seed: int = 1
    solver: str = "daqp"
    overrides: dict = field(default_factory=dict)


def evaluate(task: RunTask) -> dict:
    """Run ``task`` and return its signals (plain arrays) and timings."""
    from .. import simulate

    sc = task.scenario
    if task.overrides:
        ctrl = sc.make_controller(task.data_seed, solver=task.solver, **task.overrides)
    else:
        ctrl = controller_for(sc, task.data_seed, task.solver)
    tuner = task.spec.build(task.seed)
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
    """Offline training of one tuner on a scenario (``kind`` sarsa, hanke or hunt)."""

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
    """Train one tuner; returns ``lambda_g`` (offline tuners) or the table's ``path``, and
    the training figures."""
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
    errors = []
    # an episode whose QP fails aborts the fit (RuntimeError); retry with the next x0 stream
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
        return dict(
            lambda_g=lam,
            epochs=[float(h.lambdas["lambda_g"]) for h in hunt.history],
            costs=[float(h.cost) for h in hunt.history],
            attempts=attempt + 1,
        )
    raise RuntimeError("DeePC-Hunt training failed on every attempt: " + "; ".join(errors))
