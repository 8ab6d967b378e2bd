"""The experiments behind ``deepc-casadi compare | sweep | sensitivity | train``.

Each function takes its settings, runs its tasks through :func:`run_tasks` and writes its
files into ``out``; it returns the path of the summary. Sizes come in three presets:
``"default"`` (about a minute on 2 cores), ``"quick"`` (short runs and budgets, for a check:
about 20 s) and ``"full"`` (the paper's training budgets, 10 seeds). The tuners and their
training budgets per preset are the entries of :mod:`deepc_casadi.experiments.registry`.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from .metrics import knee_index, mean_ci95, window_features, window_objective
from .output import atomic_write, check_out_dir, write_csv, write_json
from .registry import BUILTIN, DEFAULT_TUNERS, TunerEntry, available_tuners, resolve_tuner
from .report import (
    TIMING_COLUMNS,
    PhaseClock,
    full_metrics,
    paired_sections,
    phase_section,
    training_steps,
)
from .runner import run_tasks, worker_pool
from .scenarios import Scenario, get_scenario
from .tasks import RunTask, TrainTask, TunerSpec, evaluate, train

__all__ = [
    "TUNERS",
    "SIZES",
    "RunOptions",
    "compare",
    "sweep",
    "train_sarsa",
    "parse_tuners",
    "DATA_MODES",
    "ONLINE_EVERY",
    "ONLINE_PROBE_SHARE",
    "online_policy",
]

#: The built-in tuners' names and their short titles (the registry holds the entries).
TUNERS = {name: e.short for name, e in BUILTIN.items()}

#: Row key and label of the model-based MPC reference (``compare(reference="mpc")``).
REFERENCE = "mpc_reference"
REFERENCE_LABEL = "MPC, true model (reference)"

#: Size presets: evaluation seeds per data set, data sets, and the cap on run length
#: (None: the scenario's own length; the spring scenarios' runs are capped by the
#: ``"spring"`` value); ``best_fixed_values`` caps the best-fixed sweep's log grid (the
#: same end points, every other value of the 9-value grid). Training budgets per preset
#: are in each tuner's registry entry.
SIZES = {
    "quick": dict(seeds=1, data_sets=1, steps={"lti": 800, "spring": 60}, best_fixed_values=5),
    "default": dict(seeds=2, data_sets=1, steps=None),
    "full": dict(seeds=5, data_sets=5, steps=None),
}

#: ``compare(opts.data=...)``: the controller's data kept (``"fixed"``), replaced from the
#: closed loop (``"online"``, :func:`online_policy`), or every tuner run both ways (``"both"``)
DATA_MODES = ("fixed", "online", "both")
#: online data: controlled steps between two updates of the controller's data
ONLINE_EVERY = 10
#: online data: the probing signal's standard deviation as a share of the standard deviation
#: of the scenario's identification input (its ``data["variance"]``)
ONLINE_PROBE_SHARE = 1.0 / 3.0


#: The pool :meth:`RunOptions.run` uses inside :meth:`RunOptions.shared_pool`.
_POOL: ContextVar = ContextVar("deepc_experiments_pool", default=None)


@dataclass(frozen=True)
class RunOptions:
    """Options shared by the experiment commands.

    Attributes
    ----------
    out : str
        Output folder (created; trained tuners are kept in ``out/tuners`` and reused when
        their settings match).
    size : {"default", "quick", "full"}
        Size preset (:data:`SIZES`); explicit ``seeds``/``steps`` override it.
    seeds : int or None
        Evaluation noise seeds ``0 .. seeds-1``.
    steps : int or None
        Closed-loop samples per run.
    workers : int
        Parallel local processes.
    dask : str or None
        Address of a Dask scheduler to send the tasks to instead.
    data_seed : int
        Seed of the (first) data set the controllers are built on.
    data_sets : int or None
        Data sets: seeds ``data_seed .. data_seed + data_sets − 1`` (default: the size
        preset's, 5 for ``"full"``); every tuner is trained and evaluated on each.
    data_method : str or None
        ``"raw"`` or ``"low-rank"`` (the paper's low-rank step), replacing the scenario's
        :attr:`~deepc_casadi.experiments.Scenario.data_method` (None: the scenario's).
    solver : str
        QP solver of the controllers (daqp: the fastest certified one on these problems).
    data : {"fixed", "online", "both"}
        ``compare`` only: the controllers keep the data they were built on (default), or
        replace them from the closed loop (:func:`online_policy`), or every tuner is run
        both ways (its online runs named ``<tuner>@online``).
    progress : bool
        Show progress bars.
    command : str
        The command line, recorded in the summary.
    """

    out: str = "deepc_results"
    size: str = "default"
    seeds: int | None = None
    steps: int | None = None
    workers: int = 1
    dask: str | None = None
    data_seed: int = 1
    data_sets: int | None = None
    data_method: str | None = None
    solver: str = "daqp"
    data: str = "fixed"
    progress: bool = False
    command: str = ""

    def __post_init__(self) -> None:
        if self.size not in SIZES:
            raise ValueError(f"size must be one of {', '.join(SIZES)}, got {self.size!r}")
        for name in ("seeds", "steps", "data_sets"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise ValueError(f"--{name} must be a positive integer, got {v!r}")
        if not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"--workers must be a positive integer, got {self.workers!r}")
        if not isinstance(self.data_seed, int) or self.data_seed < 0:
            raise ValueError(f"--data-seed must be a non-negative integer, got {self.data_seed!r}")
        from ..validation import check_solver_name

        check_solver_name(self.solver, "--solver")
        if self.data not in DATA_MODES:
            raise ValueError(f"--data must be one of {', '.join(DATA_MODES)}, got {self.data!r}")
        from .scenarios import DATA_METHODS

        if self.data_method is not None and self.data_method not in DATA_METHODS:
            raise ValueError(
                f"--data-method must be one of {', '.join(DATA_METHODS)}, got {self.data_method!r}"
            )

    @property
    def data_seeds(self) -> tuple[int, ...]:
        """Seeds of the data sets: ``data_seed`` and the next ones (:attr:`data_sets`)."""
        k = self.data_sets if self.data_sets is not None else SIZES[self.size]["data_sets"]
        return tuple(range(self.data_seed, self.data_seed + k))

    @property
    def n_seeds(self) -> int:
        """Evaluation seeds to run."""
        return self.seeds if self.seeds is not None else SIZES[self.size]["seeds"]

    def scenario(self, name: str | Scenario) -> Scenario:
        """The scenario with this run's length.

        Parameters
        ----------
        name : str or Scenario
            A key of :data:`~deepc_casadi.experiments.SCENARIOS`, or a scenario (e.g. one
            read from a TOML file by :func:`~deepc_casadi.experiments.load_scenario`).

        Returns
        -------
        Scenario
            The scenario, its ``steps`` replaced by :attr:`steps` when given, else capped by
            the size preset's run length (``"quick"``), else unchanged; with ``"quick"``
            its best-fixed grid cut to 5 values.

        Raises
        ------
        ValueError
            For an unknown scenario, or a run too short for one full window after control
            starts (``window + max(control_start, T_ini)`` steps).
        """
        sc = name if isinstance(name, Scenario) else get_scenario(name)
        if self.data_method is not None:
            sc = sc.with_data_method(self.data_method)
        cap = SIZES[self.size]["steps"]
        steps = self.steps
        if steps is None and cap is not None:
            steps = min(sc.steps, cap["spring" if sc.is_spring else "lti"])
        n_best = SIZES[self.size].get("best_fixed_values")
        if n_best is not None and int(sc.best_fixed_grid[2]) > n_best:
            sc = replace(sc, best_fixed_grid=(*sc.best_fixed_grid[:2], n_best))
        if steps is not None:
            window = sc.window
            if steps < window + max(sc.control_start, sc.controller["T_ini"]):
                raise ValueError(
                    f"--steps {steps} is too short for scenario {name!r}: a run needs at least "
                    f"{window + max(sc.control_start, sc.controller['T_ini'])} steps (one "
                    f"{window}-sample window after control starts)"
                )
            sc = sc.with_steps(steps)
        return sc

    @contextmanager
    def shared_pool(self) -> Iterator[None]:
        """Within the block, :meth:`run` sends its tasks to one pool of :attr:`workers`
        processes (with ``workers > 1`` and no Dask), so that the processes keep their
        imports and controllers from one call to the next.

        Yields
        ------
        None
        """
        if self.workers == 1 or self.dask is not None or _POOL.get() is not None:
            yield
            return
        with worker_pool(self.workers) as pool:
            token = _POOL.set(pool)
            try:
                yield
            finally:
                _POOL.reset(token)

    def run(self, fn, tasks, desc: str, cost=None) -> list:
        """Run tasks with this run's parallelism.

        Parameters
        ----------
        fn : callable
            A module-level function of one task (pickled by name for other processes).
        tasks : sequence
            Its arguments, one per call.
        desc : str
            Label of the progress bar.
        cost : callable, optional
            ``cost(task) -> float``: the tasks are started in decreasing cost (the longest
            first, so that no worker waits alone for a long task at the end); the results
            are returned in the order of ``tasks`` all the same.

        Returns
        -------
        list
            ``[fn(t) for t in tasks]`` in order, computed by :func:`run_tasks` with
            :attr:`workers`, :attr:`dask` and :attr:`progress`.
        """
        tasks = list(tasks)
        order = list(range(len(tasks)))
        if cost is not None:
            order.sort(key=lambda i: -cost(tasks[i]))  # stable: ties keep their order
        done = run_tasks(
            fn,
            [tasks[i] for i in order],
            workers=self.workers,
            dask=self.dask,
            progress=self.progress,
            desc=desc,
            pool=_POOL.get(),
        )
        out: list = [None] * len(tasks)
        for i, res in zip(order, done, strict=True):
            out[i] = res
        return out


def parse_tuners(text: str) -> tuple[str, ...]:
    """``"fixed,sarsa"`` -> ``("fixed", "sarsa")`` (clear error for unknown names).

    Parameters
    ----------
    text : str
        Comma-separated tuner names: built-in (:data:`TUNERS`), installed through the
        ``deepc_casadi.tuners`` entry-point group, or ``module:factory`` references;
        blanks around names and empty items are ignored.

    Returns
    -------
    tuple of str
        The names in the order given, repeats dropped.

    Raises
    ------
    ValueError
        If a name is neither built-in, installed nor a ``module:factory`` reference, or no
        name is given.

    Examples
    --------
    >>> parse_tuners(" sarsa, fixed,,sarsa")
    ('sarsa', 'fixed')
    """
    names = tuple(t.strip() for t in text.split(",") if t.strip())
    known = available_tuners()
    bad = [t for t in names if t not in known and ":" not in t]
    if bad or not names:
        raise ValueError(
            f"unknown tuner(s) {', '.join(bad) or '(none given)'}; expected a comma list of "
            f"{', '.join(known)} (or --tuner module:factory)"
        )
    return tuple(dict.fromkeys(names))


# ----------------------------------------------------------------------------- training
def _train_key(task: TrainTask) -> str:
    trainer = task.trainer
    blob = json.dumps(
        dict(
            scenario=replace(task.scenario, steps=0).key(),
            kind=task.name,
            trainer=None if trainer is None else f"{trainer.__module__}.{trainer.__qualname__}",
            budget=task.budget,
            data_seed=task.data_seed,
            solver=task.solver,
            seed=task.seed,
            options=task.options,
            version=2,
        ),
        sort_keys=True,
        default=str,
    ).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def _train_all(tasks: list[TrainTask], folder: Path, opts: RunOptions) -> list[dict]:
    """Train what is not in ``folder`` yet (same settings), load the rest."""
    if not tasks:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    results: list[dict | None] = [None] * len(tasks)
    todo = []
    for i, task in enumerate(tasks):
        key = _train_key(task)
        stem = f"{task.name}_{task.scenario.name}_{key}"
        meta = folder / f"{stem}.json"
        task = replace(task, path=str(folder / stem))
        tasks[i] = task
        if meta.exists():
            try:
                info = json.loads(meta.read_text())
                # a file the trainer saved is looked for beside this metadata file, not at a
                # path recorded elsewhere: a copied or moved output folder keeps working
                if "path" in info:
                    info["path"] = str(folder / Path(info["path"]).name)
                ok = info.get("key") == key and ("path" not in info or Path(info["path"]).exists())
            except (OSError, ValueError):
                ok = False
            if ok:
                info["loaded"] = True
                results[i] = info
                continue
        todo.append((i, task, meta, key))
    if todo:
        done = opts.run(train, [t for _, t, _, _ in todo], desc="training", cost=_train_cost)
        for (i, _task, meta, key), info in zip(todo, done, strict=True):
            info = dict(info, key=key, loaded=False, data_seed=_task.data_seed)
            write_json(meta, info)
            results[i] = info
    return results  # type: ignore[return-value]


def _entries(tuners) -> dict[str, TunerEntry]:
    out: dict[str, TunerEntry] = {}
    for spec in tuners:
        entry = resolve_tuner(spec)
        if entry.name in out and out[entry.name] is not entry:
            raise ValueError(f"two tuners are called {entry.name!r}; rename one")
        out[entry.name] = entry
    if not out:
        raise ValueError("no tuner given")
    return out


def online_policy(sc: Scenario, seed: int):
    """The data policy of the online runs of ``compare``: the documented defaults.

    Every :data:`ONLINE_EVERY` controlled steps, once the run has as many samples as the
    controller's data (the first update: after that many steps), the data are replaced by
    the last ones of the closed loop (:class:`~deepc_casadi.online.OnlineData`), with a
    Gaussian probing signal of :data:`ONLINE_PROBE_SHARE` times the identification input's
    standard deviation added to every controlled input; no excitation margin beyond the
    persistency check. A run shorter than the data length never updates (its
    ``data_updates`` is 0 in ``runs.csv``).

    Parameters
    ----------
    sc : Scenario
        The scenario (its ``data["variance"]``).
    seed : int
        The run's noise seed; the probe draws from a stream derived from it.

    Returns
    -------
    OnlineData
    """
    from ..online import OnlineData

    probe = ONLINE_PROBE_SHARE * math.sqrt(float(sc.data.get("variance", 0.0)))
    probe_seed = int(np.random.SeedSequence([int(seed), 2]).generate_state(1, np.uint64)[0] >> 1)
    return OnlineData(every=ONLINE_EVERY, probe=probe or None, seed=probe_seed)


def _policy(sc: Scenario, seed: int, mode: str):
    """The run's data policy: :func:`online_policy` for an online run, else None."""
    return online_policy(sc, seed) if mode == "online" else None


def _run_keys(tuners: Sequence[str], mode: str) -> dict[str, tuple[str, str]]:
    """Run key -> (tuner, data mode): the tuner's name, ``<tuner>@online`` for ``"both"``."""
    if mode != "both":
        return {tu: (tu, mode) for tu in tuners}
    keys = {tu: (tu, "fixed") for tu in tuners}
    keys.update({f"{tu}@online": (tu, "online") for tu in tuners})
    return keys


# ----------------------------------------------------------------------------- compare
def compare(
    scenario: str | Scenario = "gaussian",
    tuners: Sequence[str | TunerEntry] = DEFAULT_TUNERS,
    opts: RunOptions | None = None,
    *,
    sarsa_samples: int | None = None,
    hunt_epochs: int | None = None,
    budgets: Mapping[str, int] | None = None,
    reference: str | None = None,
    plots: bool = True,
) -> Path:
    """Compare tuners on one scenario over seeds; write results, summary and plots.

    Files in ``opts.out``: ``results.csv`` (one row per tuner × data set × seed × step: λ_g,
    J, outputs, inputs, status), ``runs.csv`` (one row per tuner × data set × seed: the
    figures of :func:`~deepc_casadi.experiments.report.full_metrics`), ``timings.csv`` (one
    row per evaluation run and training task: wall time, steps, ms per step, median solve;
    the only file that differs between identical runs), ``summary.md`` (with the paired
    statistics of :func:`~deepc_casadi.experiments.report.paired_sections` and the time per
    phase), and
    ``J.png``, ``lambda.png``, ``outputs.png``.

    The tuners that train offline are trained first, in ``opts.out/tuners`` (an earlier
    training with the same settings is loaded instead); the fixed baseline uses the preset's
    λ_g. Every tuner is trained and run on every data set of ``opts.data_seeds``, with the
    same noise seeds ``0 .. opts.n_seeds - 1`` on each. Tuners whose λ_g is the same constant
    on a data set (:attr:`~deepc_casadi.experiments.registry.TunerEntry.constant`, e.g. the
    data-normalized row and the baseline at the scenario's own data length) share one run
    per seed (``shared:<tuner>`` in ``timings.csv``).

    Parameters
    ----------
    scenario : str or Scenario, optional
        A key of :data:`~deepc_casadi.experiments.SCENARIOS` (default ``"gaussian"``) or a
        scenario (:func:`~deepc_casadi.experiments.load_scenario` reads one from TOML).
    tuners : sequence of str or TunerEntry, optional
        Tuner names (built-in, installed through the ``deepc_casadi.tuners`` entry points,
        or ``module:factory``) or registry entries (default
        :data:`~deepc_casadi.experiments.registry.DEFAULT_TUNERS`: the paper's four and the
        literature's three).
    opts : RunOptions, optional
        Output folder, size preset, seeds, run length, parallelism and solver (default
        ``RunOptions()``).
    sarsa_samples : int, optional
        S-DeePC training samples per λ_g value (default: the scenario's value for the size
        preset, else the registry entry's); must exceed the scenario's window.
    hunt_epochs : int, optional
        DeePC-Hunt training epochs (default: the registry entry's for the size preset).
    budgets : dict of str to int, optional
        Training budget by tuner name, for any tuner (``sarsa_samples`` and
        ``hunt_epochs`` are the same for the two built-in ones).
    reference : {None, "mpc"}, optional
        ``"mpc"`` adds a row ``mpc_reference``: MPC with the plant's true matrices, the
        controller's horizon, weights and bounds, and the state estimated from the same
        past window (:class:`~deepc_casadi.experiments.model_mpc.ModelMPC`), run on the
        same noise; the summary lists each tuner's paired distance to it. It is not
        ranked with the tuners. Needs a plant with ``matrices`` (an LTI plant).
    plots : bool, optional
        Write the three figures (default True).

    Returns
    -------
    Path
        ``summary.md``.

    Raises
    ------
    ValueError
        For an unknown scenario or tuner, a run too short for a window, ``sarsa_samples``
        not above the window, a budget that is not a positive integer, or an output folder
        that cannot be created or written.
    """
    opts = opts or RunOptions()
    entries = _entries(tuners)
    tuners = tuple(entries)
    t_start = time.perf_counter()
    sc = opts.scenario(scenario)
    budget = _budgets(entries, sc, opts, budgets, sarsa_samples, hunt_epochs, reference)
    out = check_out_dir(opts.out)
    data_seeds = opts.data_seeds
    phases = PhaseClock()
    with opts.shared_pool():
        train_tasks, infos, trained = _train_compare(sc, entries, budget, out, opts, phases)
        specs, labels = {}, {}
        for tu, e in entries.items():
            by_ds = trained.get(tu, {})
            for ds in data_seeds:
                info = by_ds.get(ds, {})
                keep = {k: v for k, v in info.items() if k in ("lambda_g", "path")}
                specs[tu, ds] = TunerSpec(tu, keep, e.build)
            labels[tu] = _label(e, sc, by_ds, data_seeds)
        keys = _run_keys(tuners, opts.data)
        labels = {
            k: labels[tu] + ("" if k == tu else " + online data") for k, (tu, _) in keys.items()
        }
        colors = {k: entries[tu].color for k, (tu, _) in keys.items()}
        tasks, shared = _eval_tasks(sc, entries, specs, data_seeds, opts, keys)
        with phases.phase("evaluation"):
            results = opts.run(evaluate, tasks, desc=f"{sc.name}: closed loops", cost=_run_cost)
        results = _with_shared(results, shared)
        tuners = ranked = tuple(keys)
        if reference:
            results += _reference_runs(sc, opts, phases)
            tuners = (*tuners, REFERENCE)
            labels[REFERENCE] = REFERENCE_LABEL
            colors[REFERENCE] = "tab:gray"
            keys[REFERENCE] = (REFERENCE, "model")

    runs: dict[str, list] = {tu: [] for tu in tuners}
    for res in results:
        runs[res["tuner"]].append(res)
    for rs in runs.values():  # shared runs come last: back to (data set, seed) order
        rs.sort(key=lambda r: (r.get("data_seed", opts.data_seed), r["seed"]))
    per, J_all, metrics_rows, step_rows, timing_rows = _run_rows(sc, keys, runs, opts)
    timing_rows += _training_rows(train_tasks, infos, sc)
    p, m = results[0]["y"].shape[1], results[0]["u"].shape[1]
    metric_names = [k for k in per[tuners[0]][0] if k != "data_seed"]
    _write_tables(out, p, m, metric_names, step_rows, metrics_rows, timing_rows)
    summary = _compare_summary(
        sc, tuners, labels, per, timing_rows, trained, opts, t_start, entries, ranked
    )
    if opts.data == "both":
        summary += "\n" + "\n".join(online_section(keys, labels, per)) + "\n"
    summary += "\n" + phase_section(phases, timing_rows, sc) + "\n"
    path = atomic_write(out / "summary.md", summary)
    if plots:
        from .plots import plot_compare

        plot_compare(out, sc, labels, runs, J_all, colors=colors)
    return path


def _train_compare(sc, entries, budget, out, opts, phases) -> tuple[list, list, dict]:
    """Train (or load) every training tuner on every data set: tasks, infos, by name and
    data set."""
    train_tasks = [
        TrainTask(sc, name, n, trainer=entries[name].train, data_seed=ds, solver=opts.solver)
        for ds in opts.data_seeds
        for name, n in budget.items()
    ]
    with phases.phase("training"):
        infos = _train_all(train_tasks, out / "tuners", opts)
    trained: dict[str, dict[int, dict]] = {}
    for t, info in zip(train_tasks, infos, strict=True):
        trained.setdefault(t.name, {})[t.data_seed] = info
    return train_tasks, infos, trained


def _reference_runs(sc, opts, phases) -> list[dict]:
    """The model-based MPC row's runs."""
    from .model_mpc import evaluate_reference

    ref_tasks = [
        RunTask(sc, REFERENCE, TunerSpec("fixed"), seed, ds, opts.solver)
        for ds in opts.data_seeds
        for seed in range(opts.n_seeds)
    ]
    with phases.phase("reference"):
        return opts.run(evaluate_reference, ref_tasks, desc=f"{sc.name}: model MPC")


def _eval_tasks(sc, entries, specs, data_seeds, opts, keys) -> tuple[list, list]:
    """The evaluation runs per run key (:func:`_run_keys`); a tuner whose constant λ_g equals
    an earlier tuner's on the same data set and data mode shares that tuner's runs
    (``shared``: (run key, index of the run it copies))."""
    tasks: list[RunTask] = []
    shared: list[tuple[str, int]] = []
    first: dict[tuple, int] = {}
    for ds in data_seeds:
        for seed in range(opts.n_seeds):
            for key, (tu, mode) in keys.items():
                e = entries[tu]
                lam = None if e.constant is None else e.constant(sc, specs[tu, ds].info)
                same = (ds, seed, lam, mode)
                if lam is not None and same in first:
                    shared.append((key, first[same]))
                    continue
                if lam is not None:
                    first[same] = len(tasks)
                online = _policy(sc, seed, mode)
                tasks.append(RunTask(sc, key, specs[tu, ds], seed, ds, opts.solver, online=online))
    return tasks, shared


def _with_shared(results: list[dict], shared: list[tuple[str, int]]) -> list[dict]:
    """The results with a copy (relabelled, ``shared_with`` set) for every shared run."""
    out = list(results)
    for tu, i in shared:
        out.append(dict(results[i], tuner=tu, shared_with=results[i]["tuner"]))
    return out


def _run_cost(task: RunTask) -> float:
    # longest first keeps both workers busy to the end: grid-solving tuners, then learning ones
    return {"crossing": 3.0, "sarsa": 2.0}.get(task.spec.name, 1.0)


def _train_cost(task: TrainTask) -> float:
    sc = task.scenario
    if task.name == "sarsa":
        return float(task.budget) * float(sc.actions[2])
    if task.name == "best_fixed":
        return float(task.budget) * float(sc.best_fixed_grid[2]) * sc.steps
    if task.name == "hunt":
        # two starts, each step a QP and its sensitivities (about 5 plain steps)
        return 10.0 * task.budget * sc.hunt_steps
    return 0.0


def _budgets(entries, sc, opts, budgets, sarsa_samples, hunt_epochs, reference) -> dict:
    """The training budget of each tuner that trains (checked), and the reference checked."""
    given = dict(budgets or {})
    for name, v in (("sarsa", sarsa_samples), ("hunt", hunt_epochs)):
        if v is not None:
            given[name] = v
    flags = {"sarsa": "--sarsa-samples", "hunt": "--hunt-epochs"}
    for name, v in given.items():
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            flag = flags.get(name, f"the budget of {name!r}")
            raise ValueError(f"{flag} must be a positive integer, got {v!r}")
    budget = {
        name: given.get(name, e.budget_for(sc, opts.size))
        for name, e in entries.items()
        if e.train is not None
    }
    if "sarsa" in budget and budget["sarsa"] <= sc.window:
        raise ValueError(
            f"--sarsa-samples must exceed the {sc.window}-sample window, got {budget['sarsa']}"
        )
    if reference not in (None, "mpc"):
        raise ValueError(f"--reference must be mpc (or not given), got {reference!r}")
    if reference and getattr(sc.make_plant(), "matrices", None) is None:
        raise ValueError(
            f"--reference mpc needs a plant with matrices (A, B, C, D); {sc.plant!r} has none"
        )
    return budget


def _run_rows(sc, keys: dict[str, tuple[str, str]], runs, opts) -> tuple:
    """Per run key (:func:`_run_keys`: the tuner and its data mode), the runs' figures and
    window objectives; the rows of ``runs.csv``, ``results.csv`` and the evaluation rows of
    ``timings.csv``."""
    metrics_rows, step_rows, timing_rows = [], [], []
    J_all: dict[str, np.ndarray] = {}
    per: dict[str, list[dict]] = {key: [] for key in keys}
    for key, (tu, mode) in keys.items():
        Js = []
        for res in runs[key]:
            J = window_objective(res["y"], res["u"], res["r"], sc.window)
            Js.append(J)
            met = full_metrics(res, sc)
            met["data_updates"], met["data_refused"] = res.get("data_updates", (0, 0))
            met["data_seed"] = res.get("data_seed", opts.data_seed)
            per[key].append(met)
            ds = met["data_seed"]
            metrics_rows.append(
                [sc.name, sc.data_method, mode, tu, ds, res["seed"]]
                + [met[k] for k in met if k != "data_seed"]
            )
            n_steps = int(np.isfinite(res["lambda_g"]).sum())
            if "shared_with" in res:  # the same closed loop as another tuner's: not run again
                timing_rows.append([f"shared:{res['shared_with']}", key, ds, res["seed"], 0.0, 0])
                timing_rows[-1] += [math.nan, math.nan, 0.0]
            else:
                timing_rows.append(
                    [
                        "evaluation",
                        key,
                        ds,
                        res["seed"],
                        res["wall_time"],
                        n_steps,
                        1e3 * res["wall_time"] / max(n_steps, 1),
                        float(np.nanmedian(res["solve_time"]) * 1e3),
                        float(res.get("cpu_time", math.nan)),
                    ]
                )
            for k in range(J.size):
                step_rows.append(
                    [
                        sc.name,
                        mode,
                        tu,
                        ds,
                        res["seed"],
                        k,
                        k * sc.dt,
                        res["lambda_g"][k],
                        J[k],
                        *res["y"][k],
                        *res["u"][k],
                        res["status"][k],
                    ]
                )
        J_all[key] = np.array(Js)
    return per, J_all, metrics_rows, step_rows, timing_rows


def _training_rows(train_tasks, infos, sc) -> list:
    """The training rows of ``timings.csv``."""
    timing_rows = []
    for t, info in zip(train_tasks, infos, strict=True):
        steps_trained = training_steps(t.name, info, sc)
        tt = float(info.get("train_time", math.nan))
        timing_rows.append(
            [
                f"training:{t.name}" + (" (loaded)" if info.get("loaded") else ""),
                t.name,
                t.data_seed,
                "",
                tt,
                steps_trained,
                1e3 * tt / steps_trained if steps_trained else math.nan,
                math.nan,
                float(info.get("train_cpu", math.nan)),
            ]
        )
    return timing_rows


def _write_tables(out, p, m, metric_names, step_rows, metrics_rows, timing_rows) -> None:
    """``results.csv``, ``runs.csv`` and ``timings.csv``."""
    write_csv(
        out / "results.csv",
        ["scenario", "data", "tuner", "data_seed", "seed", "step", "time", "lambda_g", "J"]
        + [f"y{i + 1}" for i in range(p)]
        + [f"u{i + 1}" for i in range(m)]
        + ["status"],
        step_rows,
    )
    write_csv(
        out / "runs.csv",
        ["scenario", "data_method", "data", "tuner", "data_seed", "seed", *metric_names],
        metrics_rows,
    )
    write_csv(out / "timings.csv", TIMING_COLUMNS, timing_rows)


def online_section(keys: dict[str, tuple[str, str]], labels: Mapping, per: Mapping) -> list[str]:
    """The summary's table of ``--data both``: per tuner, online minus fixed data, paired.

    Parameters
    ----------
    keys : dict
        Run key -> (tuner, data mode) (:func:`_run_keys`).
    labels : dict
        Row label per key.
    per : dict of str to list of dict
        Per key, the runs' figures in the same (data set, seed) order.

    Returns
    -------
    list of str
        Markdown: mean ± 95 % t-interval of the paired differences of stage cost, tail RMS
        and J after the change, the runs where online data are lower, the blow-ups of each
        mode and the median number of updates made and refused per run.
    """
    from .report import PAIRED_METRICS

    lines = [
        "## Online against fixed data",
        "",
        "Per tuner, the same (data set, seed) pairs with the controller's data replaced from "
        "the closed loop (`online_policy`: every "
        f"{ONLINE_EVERY} steps, probe {ONLINE_PROBE_SHARE:.2g} × the identification input's "
        "standard deviation) minus kept: mean ± 95 % t-interval (online lower on k/n pairs).",
        "",
        "| tuner | " + " | ".join(t for _, t in PAIRED_METRICS[:3])
        + " | blown up fixed / online | updates (refused) per run |",
        "|---|" + "---|" * 5,
    ]  # fmt: skip
    for key, (tu, mode) in keys.items():
        if mode != "online" or tu not in per:
            continue
        on, off = per[key], per[tu]
        cells = []
        for k, _ in PAIRED_METRICS[:3]:
            d = np.array([a[k] for a in on], float) - np.array([b[k] for b in off], float)
            cells.append(f"{_fmt(*mean_ci95(d), '+.3g')} ({int(np.sum(d < 0))}/{d.size})")
        blow = f"{int(sum(r['blowup'] for r in off))} / {int(sum(r['blowup'] for r in on))}"
        made = np.median([r["data_updates"] for r in on])
        refused = np.median([r["data_refused"] for r in on])
        lines.append(
            f"| {labels[tu]} | " + " | ".join(cells) + f" | {blow} | {made:g} ({refused:g}) |"
        )
    return lines


def _label(entry: TunerEntry, sc: Scenario, by_ds: dict, data_seeds) -> str:
    """The row label: the entry's, with the fitted λ_g of one data set or their median."""
    infos = [by_ds[ds] for ds in data_seeds if ds in by_ds]
    if len(infos) <= 1 or not all("lambda_g" in i for i in infos):
        return entry.label_for(sc, infos[0] if infos else {})
    lam = np.median([float(i["lambda_g"]) for i in infos])
    return f"{entry.short} (median λ_g = {lam:.3g})"


def _fmt(mu: float, h: float, digits: str = ".3g") -> str:
    if math.isnan(mu):
        return "—"
    return f"{mu:{digits}}" + ("" if math.isnan(h) else f" ± {h:.2g}")


SUMMARY_COLUMNS = [
    ("J_mean_before", "mean J before"),
    ("J_peak_before", "peak J before"),
    ("J_mean_after", "mean J after"),
    ("J_peak_after", "peak J after"),
    ("rmse", "RMSE y"),
    ("u_norm", "‖u‖₂"),
    ("settling_step", "settling step"),
]


def _median_solve(timing_rows, tu: str) -> float:
    """Median solve ms of a tuner's runs (of the runs it shares when it ran none itself)."""
    evals = {(t[1], t[2], t[3]): t[7] for t in timing_rows if t[0] == "evaluation"}
    rows = []
    for t in timing_rows:
        phase = str(t[0])
        if t[1] == tu and (phase == "evaluation" or phase.startswith("shared:")):
            src = tu if phase == "evaluation" else phase.split(":", 1)[1]
            rows.append(evals[src, t[2], t[3]])
    return float(np.median(rows)) if rows else math.nan


def summary_table(tuners, labels, per: dict[str, list[dict]], timing_rows) -> list[str]:
    """Markdown rows: per tuner the mean ± 95 % interval over seeds of each figure."""
    head = "| tuner | " + " | ".join(h for _, h in SUMMARY_COLUMNS)
    head += " | median solve (ms) | solved |"
    lines = [head, "|" + "---|" * (len(SUMMARY_COLUMNS) + 3)]
    for tu in tuners:
        cells = []
        for k, _ in SUMMARY_COLUMNS:
            vals = np.array([r[k] for r in per[tu]], float)
            cell = _fmt(*mean_ci95(vals))
            n_ok = int(np.isfinite(vals).sum())
            if k == "settling_step" and n_ok < vals.size:
                # the mean is over the seeds that settled: say how many did
                cell += f" ({n_ok}/{vals.size} settled)"
            cells.append(cell)
        solve = _median_solve(timing_rows, tu)
        solved = 100 * np.mean([r["solved_share"] for r in per[tu]])
        lines.append(
            f"| {labels[tu]} | " + " | ".join(cells) + f" | {solve:.2f} | {solved:.1f} % |"
        )
    return lines


_DATA_TEXT = {
    "fixed": "data `fixed`: the controllers' own, never replaced",
    "online": "data `online`: replaced from the closed loop, `online_policy`",
    "both": "data `both`: every tuner with fixed and with online data, `online_policy`",
}


def _compare_summary(
    sc, tuners, labels, per, timing_rows, trained, opts, t_start, entries, ranked
) -> str:
    n = opts.n_seeds
    lines = [
        f"# Tuner comparison: scenario `{sc.name}`",
        "",
        f"{sc.title}. {sc.steps} steps of {sc.dt:g} s, data seeds "
        f"{', '.join(map(str, opts.data_seeds))} (data method `{sc.data_method}`; "
        f"{_DATA_TEXT[opts.data]}), "
        f"evaluation seeds 0..{n - 1} per data set (the same noise for every tuner), solver "
        f"{opts.solver}, size preset `{opts.size}`. Every figure below is over the "
        f"{len(opts.data_seeds) * n} (data set, seed) pairs.",
        "",
    ]
    if opts.command:
        lines += [f"Command: `{opts.command}`", ""]
    ch = sc.change_step
    if ch is None or ch >= sc.steps:
        split = "(no noise change within the run: 'before' = the whole run). "
        ch = None
    elif ch + sc.window > sc.steps:
        # the metrics still split at the change: 'before' ends there, no 'after' window fits
        split = (
            f"('before' = windows ending before the noise change at step {ch}; the run ends "
            "less than a window after it, so there is no 'after'). "
        )
        ch = None
    else:
        split = (
            f"('before' = windows ending before the {sc.change_kind} change at step {ch}, "
            "'after' = windows lying entirely after it). "
        )
    lines += [
        f"J is the paper's window objective |‖u‖₂ − M| on {sc.window}-sample windows "
        + split
        + f"Settling step: {_settle_text(sc)}. Mean ± 95 % t-interval over seeds.",
        "",
        *summary_table(tuners, labels, per, timing_rows),
        "",
    ]
    key = "J_mean_after" if ch is not None else "J_mean_before"
    means = {tu: mean_ci95([r[key] for r in per[tu]])[0] for tu in ranked}
    finite = {k: v for k, v in means.items() if not math.isnan(v)}
    if finite:
        best = min(finite, key=finite.get)
        lines.append(
            f"Lowest mean J{' after the change' if ch is not None else ''}: **{labels[best]}** "
            f"({finite[best]:.3g})."
        )
    if "fixed" in ranked and len(ranked) > 1:
        base = np.array([r[key] for r in per["fixed"]])
        lines += ["", f"Paired difference of {key} against the fixed baseline (same noise):", ""]
        for tu in ranked:
            if tu == "fixed":
                continue
            d = np.array([r[key] for r in per[tu]]) - base
            mu, h = mean_ci95(d)
            lines.append(
                f"- {labels[tu]}: {_fmt(mu, h, '+.3g')} (lower on {int(np.sum(d < 0))}/{d.size} "
                "seeds)"
            )
    if REFERENCE in per:
        lines += [
            "",
            f"Distance to the model-based reference ({REFERENCE_LABEL}, same noise), paired "
            "over seeds:",
            "",
        ]
        for k in (key, "rmse", "u_norm"):
            base = np.array([r[k] for r in per[REFERENCE]], float)
            cells = []
            for tu in ranked:
                d = np.array([r[k] for r in per[tu]], float) - base
                cells.append(f"{labels[tu]} {_fmt(*mean_ci95(d), '+.3g')}")
            lines.append(f"- {dict(SUMMARY_COLUMNS).get(k, k)}: " + "; ".join(cells))
    lines += ["", *paired_sections(sc, ranked, labels, per)]
    if trained:
        lines += ["", "## Training", ""]
        for name, by_ds in trained.items():
            for ds, info in by_ds.items():
                lines.append(f"{entries[name].training_line(info)[:-1]} [data set {ds}].")
    lines += ["", f"Wall time {time.perf_counter() - t_start:.0f} s.", ""]
    return "\n".join(lines)


def _settle_text(sc: Scenario) -> str:
    kind, tol = sc.settle
    if kind == "J":
        return f"first step after which J stays ≤ {tol:g} until the noise change"
    if kind == "Jrel":
        return (
            f"first step after which J stays within a factor {tol:g} of its steady level "
            "(the median over the second half of the segment before the change) until the "
            "change"
        )
    return f"first step after which every noise-free output stays within {tol:g} of the reference"


# ----------------------------------------------------------------------------- sweep
def sweep(
    scenario: str | Scenario = "gaussian",
    lambdas: np.ndarray | None = None,
    opts: RunOptions | None = None,
    plots: bool = True,
) -> Path:
    """The paper's Fig. 3: mean window ‖u‖₂ and M against a fixed λ_g, knee marked.

    Files: ``sweep.csv`` (one row per λ_g × seed), ``summary.md``, ``sweep.png``.

    Each λ_g runs as a fixed tuner on every seed; ‖u‖₂, ``M`` and ``J`` are averaged over the
    full windows after control starts, then over seeds, and the knee of the mean ‖u‖₂ curve
    is found with :func:`~deepc_casadi.experiments.knee_index`.

    Parameters
    ----------
    scenario : str or Scenario, optional
        A key of :data:`~deepc_casadi.experiments.SCENARIOS` (default ``"gaussian"``) or a
        scenario (:func:`~deepc_casadi.experiments.load_scenario`).
    lambdas : array_like, optional
        The λ_g values, at least 3, positive and finite; sorted and deduplicated before use.
        Default: 17 values from 1e-3 to 10, evenly spaced on a log scale (9 with the
        ``"quick"`` preset).
    opts : RunOptions, optional
        Output folder, size preset, seeds, run length, parallelism and solver (default
        ``RunOptions()``).
    plots : bool, optional
        Write ``sweep.png`` (default True).

    Returns
    -------
    Path
        ``summary.md``.

    Raises
    ------
    ValueError
        For an unknown scenario, a run too short for a window, invalid ``lambdas``, or an
        output folder that cannot be created or written.
    """
    opts = opts or RunOptions()
    t_start = time.perf_counter()
    sc = opts.scenario(scenario)
    if lambdas is None:
        lambdas = np.geomspace(1e-3, 10.0, 9 if opts.size == "quick" else 17)
    lambdas = np.asarray(lambdas, float)
    if not np.all(np.isfinite(lambdas) & (lambdas > 0)):
        raise ValueError("the sweep needs positive, finite λ_g values")
    lambdas = np.unique(lambdas)
    if lambdas.size < 3:
        raise ValueError(
            f"the sweep needs at least 3 distinct λ_g values, got {lambdas.size} "
            f"({', '.join(f'{v:g}' for v in lambdas)})"
        )
    out = check_out_dir(opts.out)
    tasks = [
        RunTask(
            sc,
            f"{lam!r}",
            TunerSpec("fixed", {"lambda_g": float(lam)}),
            seed,
            opts.data_seed,
            opts.solver,
        )
        for lam in lambdas
        for seed in range(opts.n_seeds)
    ]
    results = opts.run(evaluate, tasks, desc=f"{sc.name}: λ_g sweep")
    rows = []
    nu = np.zeros((lambdas.size, opts.n_seeds))
    mm = np.zeros_like(nu)
    jj = np.zeros_like(nu)
    for task, res in zip(tasks, results, strict=True):
        i = int(np.searchsorted(lambdas, task.spec.info["lambda_g"]))
        a, b = window_features(res["y"], res["u"], res["r"], sc.window)
        start = res["control_start"] + sc.window - 1
        nu[i, task.seed] = np.nanmean(a[start:])
        mm[i, task.seed] = np.nanmean(b[start:])
        jj[i, task.seed] = np.nanmean(np.abs(a - b)[start:])
        fails = sum(o is not None and not o.ok for o in res["outcome"])
        rows.append(
            [
                task.spec.info["lambda_g"],
                task.seed,
                nu[i, task.seed],
                mm[i, task.seed],
                jj[i, task.seed],
                fails,
            ]
        )
    write_csv(out / "sweep.csv", ["lambda_g", "seed", "u_norm", "M", "J", "fallbacks"], rows)
    nu_m, mm_m, jj_m = nu.mean(axis=1), mm.mean(axis=1), jj.mean(axis=1)
    # the knee of the falling branch: with small λ_g the paper's settings can drift (‖u‖
    # grows with λ_g there), so the search starts at the largest ‖u‖
    top = int(np.argmax(nu_m))
    top = top if lambdas.size - top >= 3 else 0
    knee = top + knee_index(lambdas[top:], nu_m[top:])
    lines = [
        f"# λ_g sweep: scenario `{sc.name}`",
        "",
        f"{sc.title}. Fixed λ_g, {sc.steps} steps, seeds 0..{opts.n_seeds - 1}, data seed "
        f"{opts.data_seed}, solver {opts.solver}. Means over the windows after control "
        f"starts and over seeds.",
        "",
    ]
    if opts.command:
        lines += [f"Command: `{opts.command}`", ""]
    lines += ["| λ_g | mean ‖u‖₂ | mean M | mean J |", "|---|---|---|---|"]
    for k, lam in enumerate(lambdas):
        mark = " **(knee)**" if k == knee else ""
        lines.append(f"| {lam:.4g}{mark} | {nu_m[k]:.4g} | {mm_m[k]:.4g} | {jj_m[k]:.4g} |")
    lines += [
        "",
        "Knee of ‖u‖₂(λ_g) (farthest point from the chord on log-log axes"
        + (f", on the falling branch from λ_g = {lambdas[top]:.4g} on" if top else "")
        + f"): λ_g = {lambdas[knee]:.4g}. Lowest mean J at λ_g = "
        + f"{lambdas[int(np.argmin(jj_m))]:.4g}.",
        "",
        f"Wall time {time.perf_counter() - t_start:.0f} s.",
        "",
    ]
    if plots:
        from .plots import plot_sweep

        plot_sweep(out, lambdas, nu_m, mm_m, knee)
    return atomic_write(out / "summary.md", "\n".join(lines))


# ----------------------------------------------------------------------------- train
def train_sarsa(
    scenario: str | Scenario = "gaussian",
    opts: RunOptions | None = None,
    *,
    samples: int | None = None,
    table: str | None = None,
) -> Path:
    """S-DeePC offline training alone (grid mode); saves the Q-table.

    Returns the path of the table (``table`` or ``out/qtable_<scenario>.npz``); a JSON
    file of the same name beside it (suffix ``.json``) records the training figures and the
    scenario.

    Parameters
    ----------
    scenario : str or Scenario, optional
        A key of :data:`~deepc_casadi.experiments.SCENARIOS` (default ``"gaussian"``) or a
        scenario (:func:`~deepc_casadi.experiments.load_scenario`).
    opts : RunOptions, optional
        Output folder, size preset, run length, data seed and solver (default
        ``RunOptions()``); the training is always a single task.
    samples : int, optional
        Training samples per λ_g value (default: the scenario's value for the size preset,
        else the S-DeePC registry entry's); must exceed the scenario's window.
    table : str, optional
        Where to save the table (its folder is created); default
        ``opts.out/qtable_<scenario>.npz``.

    Returns
    -------
    Path
        The table file, loadable with :meth:`tuners.SarsaTuner.load`.

    Raises
    ------
    ValueError
        For an unknown scenario, a run too short for a window, ``samples`` not above the
        window, a folder that cannot be created or written, or a ``table`` that ends in
        ``.json`` or is an existing folder (all checked before the training).
    """
    opts = opts or RunOptions()
    sc = opts.scenario(scenario)
    out = Path(opts.out)
    if samples is None:
        samples = BUILTIN["sarsa"].budget_for(sc, opts.size)
    if samples <= sc.window:
        raise ValueError(f"--samples must exceed the {sc.window}-sample window, got {samples}")
    path = Path(table) if table else out / f"qtable_{sc.name}.npz"
    if path.with_suffix(".json") == path:
        # the run's metadata goes to <table>.json: it would replace the table itself
        raise ValueError(
            f"--table {path}: the table is an .npz archive and its metadata is written beside "
            "it as <name>.json; give a name that does not end in .json (e.g. qtable.npz)"
        )
    if path.is_dir():
        # found here, not by the final rename after the whole training
        raise ValueError(f"--table {str(path)!r} is a folder; give the file to write the table to")
    if not table:
        check_out_dir(out)
    check_out_dir(path.parent)
    task = TrainTask(
        sc, "sarsa", samples, path=str(path), data_seed=opts.data_seed, solver=opts.solver
    )
    info = opts.run(train, [task], desc="S-DeePC training")[0]
    info["scenario"] = asdict(sc)
    write_json(path.with_suffix(".json"), info)
    return path


def __getattr__(name: str):
    # the sensitivity study moved to its own module; the old names still resolve here
    if name in ("sensitivity", "SENSITIVITY_VALUES"):
        import importlib

        return getattr(importlib.import_module(f"{__package__}.studies"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
