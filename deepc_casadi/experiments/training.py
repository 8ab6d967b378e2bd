"""The offline stages of the built-in tuners: one training pipeline for the CLI and benchmarks.

Each trainer takes a :class:`~deepc_casadi.experiments.registry.TrainContext` and returns
JSON-ready figures that the entry's ``build`` reads back. A scenario whose plant changes
(:class:`plants.ChangingPlant`) is trained on its nominal plant: the paper trains under fixed
conditions, and the change is what the deployed tuner has to meet.

* :func:`train_hanke` — Hanke-Raus's peak (a heuristic, docs/tuners.md) on the data;
* :func:`train_sarsa` — S-DeePC's grid-mode table;
* :func:`train_hunt` — DeePC-Hunt on a perturbed model, multistart (the controller's λ_g and
  Hanke-Raus's), initial windows sampled from the data as the original does;
* :func:`train_best_fixed` — the λ_g sweep on held-out training seeds, its best by median
  stage cost (the best-fixed-λ row).
"""

from __future__ import annotations

import hashlib
import math
import warnings
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "TRAIN_SEED_OFFSET",
    "hunt_surrogate",
    "train_best_fixed",
    "train_hanke",
    "train_hunt",
    "train_sarsa",
    "score_run",
]

#: Noise seeds of the best-fixed sweep are ``TRAIN_SEED_OFFSET + i``: never an evaluation seed.
TRAIN_SEED_OFFSET = 100_000


def _nominal(plant):
    return getattr(plant, "nominal", None) or plant


def train_hanke(ctx) -> dict:
    """Hanke-Raus's λ_g (``mode="peak"``) on the controller's data.

    Parameters
    ----------
    ctx : TrainContext
        The scenario (its ``hanke_ref``), controller and plant.

    Returns
    -------
    dict
        ``lambda_g``.
    """
    from tuners import HankeRausTuner

    hr = HankeRausTuner(on_l1="ignore")
    ref = np.asarray(ctx.scenario.hanke_ref, float)[: ctx.plant.ny]
    return {"lambda_g": float(hr.fit(ctx.controller, y_ref=ref))}


def train_sarsa(ctx) -> dict:
    """S-DeePC's grid-mode training on the scenario's (nominal) plant; saves the table.

    Parameters
    ----------
    ctx : TrainContext
        ``budget`` = samples per λ_g value; ``options`` = :class:`~tuners.SarsaTuner`
        keywords over the scenario's window and λ_g grid, and ``train_change`` (default 1:
        the training runs carry the scenario's noise change; 0: its first variance
        throughout, the paper's fixed training conditions).

    Returns
    -------
    dict
        ``path`` (the ``.npz`` table), ``runs``, ``decisions``, ``visited_states``,
        ``ranges``.
    """
    from tuners import SarsaTuner

    sc = ctx.scenario
    options = dict(ctx.options)
    change = bool(options.pop("train_change", 1))
    kw = dict(dict(window=sc.window, actions=sc.action_grid), **options)
    tuner = SarsaTuner(**kw, seed=ctx.seed)
    runs, reused = _grid_runs(ctx, tuner, change)
    log = tuner.learn_grid(runs)
    path = ctx.path if ctx.path.endswith(".npz") else ctx.path + ".npz"
    tuner.save(path)
    return dict(
        path=path,
        runs=int(log["runs"]),
        decisions=int(log["decisions"]),
        visited_states=float(log["visited_states"]),
        ranges=[float(v) for v in log["ranges"]],
        grid_runs_reused=reused,
    )


def _grid_runs(ctx, tuner, change: bool) -> tuple[list, bool]:
    """The grid-mode simulations of this training, and whether they came from the folder.

    They do not depend on the reward weights, learning rates, bins or initial Q value
    (:meth:`tuners.SarsaTuner.collect_grid`), so they are kept beside the tables under a key
    of everything they do depend on, and a study of those choices simulates once per data
    set.
    """
    sc = ctx.scenario
    noise = sc.make_noise(change=change)
    folder = Path(ctx.path).parent if ctx.path else None
    ctrl = ctx.controller
    blob = hashlib.sha256()
    blob.update(replace(sc, steps=0, budgets={}, best_fixed_grid=(0, 0, 0)).key().encode())
    for a in (ctrl.u_data, ctrl.y_data, tuner.actions):
        blob.update(np.ascontiguousarray(a, dtype=float).tobytes())
    extra = (ctrl.solver, ctx.budget, ctx.seed, tuner.window, tuner.decide_every, change)
    blob.update(repr(extra).encode())
    file = None if folder is None else folder / f"grid_{sc.name}_{blob.hexdigest()[:12]}.npz"
    if file is not None and file.exists():
        try:
            with np.load(file) as z:
                return [z[f"run_{i}"] for i in range(int(z["count"]))], True
        except (OSError, ValueError, KeyError):
            pass  # unreadable: simulate again and overwrite
    runs = tuner.collect_grid(
        _nominal(ctx.plant),
        ctrl,
        samples_per_action=ctx.budget,
        noise=noise,
        x0=sc.nominal_state(),
        control_start=sc.control_start,
        seed=ctx.seed,
    )
    if file is not None:
        from deepc_casadi.fileio import atomic_open

        with atomic_open(str(file), "wb") as f:
            np.savez_compressed(
                f, count=np.array(len(runs)), **{f"run_{i}": r for i, r in enumerate(runs)}
            )
    return runs, False


def hunt_surrogate(plant, seed: int = 7):
    """DeePC-Hunt's model: every entry of A perturbed by 1 % and B by +5 % (nominal plant).

    Parameters
    ----------
    plant : plants.Plant
        An LTI plant, or a :class:`plants.ChangingPlant` (its nominal plant is used).
    seed : int, optional
        Seed of the perturbation of A (default 7).

    Returns
    -------
    plants.Plant
        The perturbed LTI plant, named ``"surrogate"``.

    Raises
    ------
    ValueError
        If the (nominal) plant has no matrices.
    """
    from plants import from_matrices

    plant = _nominal(plant)
    if plant.matrices is None:
        raise ValueError(f"DeePC-Hunt's surrogate needs an LTI plant; {plant.name!r} has none")
    A, B, C, D = plant.matrices
    rng = np.random.default_rng(seed)
    A2 = A * (1.0 + 0.01 * rng.standard_normal(A.shape))
    return from_matrices(A2, 1.05 * B, C, D, dt=plant.dt, x0=plant.x0, name="surrogate")


def train_hunt(ctx) -> dict:
    """DeePC-Hunt: Rprop on log λ_g over noisy episodes of :func:`hunt_surrogate`.

    Multistart from the controller's λ_g and Hanke-Raus's (the start with the lowest cost on
    common evaluation episodes wins); each episode's initial window is sampled from the data
    (``x0="data"``, the original's choice); the episodes carry the scenario's evaluation noise
    variance. A failed attempt (a fit that raises) is retried with the next seed, up to 5.

    Parameters
    ----------
    ctx : TrainContext
        ``budget`` = epochs; the scenario's ``hunt_steps`` and noise.

    Returns
    -------
    dict
        ``lambda_g``, ``epochs`` (the λ_g of each epoch of the winning start), ``costs``,
        ``starts`` (per start: ``start``, ``lambda_g``, ``eval_cost``), ``attempts``,
        ``failed_steps``, ``training_steps``.

    Raises
    ------
    RuntimeError
        If every attempt raises.
    """
    from tuners import DeePCHuntTuner

    sc = ctx.scenario
    sur = hunt_surrogate(ctx.plant)
    data = (np.asarray(ctx.controller.u_data), np.asarray(ctx.controller.y_data))
    errors, best = [], None
    # a step whose QP fails gets the fallback input and no derivative, which biases the
    # epoch's gradient: retry with the next seed, keep the attempt with the fewest failed
    # steps; an error of the fit itself is also retried, then raised
    for attempt in range(5):
        hunt = DeePCHuntTuner(
            sur,
            epochs=ctx.budget,
            steps=sc.hunt_steps,
            x0="data",
            data=data,
            data_x0=np.asarray(sc.data.get("x0", np.zeros(sur.nx)), float),
            seed=ctx.seed + attempt,
            noise_variance=float(sc.noise[1]),
            starts=("controller", "hanke_raus"),
        )
        try:
            lam = float(hunt.fit(ctx.controller))
        except RuntimeError as err:
            errors.append(f"attempt {attempt}: {err}")
            continue
        result = dict(
            lambda_g=lam,
            epochs=[float(h.lambdas["lambda_g"]) for h in hunt.history],
            costs=[float(h.cost) for h in hunt.history],
            starts=[
                dict(
                    start=float(r["start"]),
                    lambda_g=float(r["lambda_g"]),
                    eval_cost=float(r["eval_cost"]),
                )
                for r in hunt.runs
            ],
            attempts=attempt + 1,
            failed_steps=int(sum(h.failed_steps for h in hunt.history)),
            training_steps=ctx.budget * sc.hunt_steps,
        )
        if best is None or result["failed_steps"] < best["failed_steps"]:
            best = result
        if result["failed_steps"] == 0:
            return result
    if best is None:
        raise RuntimeError("DeePC-Hunt training failed on every attempt: " + "; ".join(errors))
    best["attempts"] = attempt + 1  # attempts made (the one kept had the fewest failures)
    return best


def score_run(res: Mapping[str, Any], scenario) -> float:
    """The stage cost of one run's noise-free output (the best-fixed row's score).

    Parameters
    ----------
    res : dict
        A run of :func:`~deepc_casadi.experiments.tasks.evaluate` (``y_true``, ``u``, ``r``,
        ``control_start``).
    scenario : Scenario
        Its controller's ``Q`` and ``R`` (default 1) weigh the cost.

    Returns
    -------
    float
        ``Σ ‖y_true − r‖²_Q + ‖u‖²_R`` from ``control_start`` on (inf if not finite).
    """
    from .metrics import stage_cost

    kw = scenario.controller
    with np.errstate(over="ignore", invalid="ignore"):
        v = stage_cost(
            res["y_true"],
            res["u"],
            res["r"],
            Q=kw.get("Q", 1.0),
            R=kw.get("R", 1.0),
            start=int(res["control_start"]),
        )
    return v if math.isfinite(v) else math.inf


def train_best_fixed(ctx) -> dict:
    """The sweep's best fixed λ_g on ``budget`` training seeds (held out from evaluation).

    Each λ_g of the scenario's ``best_fixed_grid`` runs on noise seeds
    ``TRAIN_SEED_OFFSET + 0 .. budget − 1``; :class:`~tuners.BestFixedTuner` picks the λ
    with the lowest median :func:`score_run`.

    Parameters
    ----------
    ctx : TrainContext
        ``budget`` = training seeds.

    Returns
    -------
    dict
        ``lambda_g``, ``grid``, ``medians`` (per grid value), ``train_seeds``, ``runs``.
    """
    from tuners import BestFixedTuner, FixedTuner

    from .. import simulate

    sc = ctx.scenario
    first, last, count = sc.best_fixed_grid
    grid = np.geomspace(float(first), float(last), int(count))
    seeds = [TRAIN_SEED_OFFSET + i for i in range(ctx.budget)]
    table = []
    for lam in grid:
        for seed in seeds:
            ctx.controller.reset()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = simulate(
                    sc.make_plant(),
                    ctx.controller,
                    FixedTuner(float(lam)),
                    steps=sc.steps,
                    reference=sc.reference,
                    noise=sc.make_noise(),
                    x0=sc.initial_state(),
                    seed=seed,
                    control_start=sc.control_start,
                )
            run = dict(y_true=res.y_true, u=res.u, r=res.r, control_start=res.control_start)
            table.append((float(lam), seed, score_run(run, sc)))
    best = BestFixedTuner(table, train_seeds=seeds)
    return dict(
        lambda_g=float(best.lambda_g),
        grid=[float(v) for v in grid],
        medians=[best.medians[float(v)] for v in grid],
        train_seeds=seeds,
        runs=len(table),
    )
