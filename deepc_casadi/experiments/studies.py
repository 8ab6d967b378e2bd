"""``deepc-casadi sensitivity``: S-DeePC trained and deployed with one choice varied.

The paper's §4.1 studies (window ``n``, ``epsilon``, ``alpha``, ``gamma``) and the choices the
paper leaves open (issue 24): the reward weights ``a``, ``b`` of ``−|a‖u‖ − bM|``, the initial
Q value ``q_init``, the visits before a Q value is trusted ``min_visits``, the table's ``bins``
per feature, and ``train_change`` (1: the training runs see the scenario's noise change, as
``compare`` trains; 0: trained under fixed conditions, the paper's setting). Every value is
trained and deployed on every data set of the run and scored on the same (data set, seed)
pairs, so the values are compared pairwise against the paper's.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .commands import RunOptions, _train_all
from .metrics import mean_ci95, window_objective
from .output import atomic_write, check_out_dir, write_csv
from .registry import BUILTIN
from .report import full_metrics, paired_sections
from .scenarios import Scenario
from .tasks import RunTask, TrainTask, TunerSpec, evaluate

__all__ = ["PAPER_VALUES", "SENSITIVITY_VALUES", "sensitivity"]

#: The values each study tries by default (the paper's value among them).
SENSITIVITY_VALUES = {
    "window": [10, 20, 40, 60, 80, 100],
    "epsilon": [0.0, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0],
    "alpha": [0.1, 0.3, 0.53, 0.7, 0.9],
    "gamma": [0.5, 0.7, 0.86, 0.95],
    "a": [1.0, 0.1, 0.025, 0.01],
    "b": [1.0, 10.0, 40.0, 100.0],
    "q_init": [0.0, -1.0],
    "min_visits": [0, 1, 5],
    "bins": [101, 10],
    "train_change": [1, 0],
}

#: The paper's choice (or the library's default where the paper states none).
PAPER_VALUES = {
    "window": 40,
    "epsilon": 0.35,
    "alpha": 0.53,
    "gamma": 0.86,
    "a": 1.0,
    "b": 1.0,
    "q_init": 0.0,
    "min_visits": 0,
    "bins": 101,
    "train_change": 1,
}

_INTEGER = ("window", "min_visits", "bins", "train_change")

#: Per-run figures written to ``sensitivity.csv`` beside J.
_COLUMNS = ("stage_cost", "tail_rms", "J_after", "switch_rate", "blowup", "lambda_median")


def _values(param: str, values, sc: Scenario) -> list:
    """The checked values, integers where the option is one."""
    if param not in SENSITIVITY_VALUES:
        raise ValueError(f"--param must be one of {', '.join(SENSITIVITY_VALUES)}, got {param!r}")
    values = list(SENSITIVITY_VALUES[param] if values is None else values)
    if not values:
        raise ValueError("--values must name at least one value")
    if param in _INTEGER:
        if any(float(v) != int(v) for v in values):
            raise ValueError(f"--values of {param} must be integers, got {values}")
        values = [int(v) for v in values]
    if param == "window" and (min(values) < 1 or max(values) >= sc.steps - sc.control_start):
        raise ValueError(f"window values must lie in [1, {sc.steps - sc.control_start})")
    if param in ("bins", "min_visits") and min(values) < (1 if param == "bins" else 0):
        raise ValueError(f"--values of {param} must be >= {1 if param == 'bins' else 0}")
    if param == "train_change" and not set(values) <= {0, 1}:
        raise ValueError(f"--values of train_change must be 0 or 1, got {values}")
    return list(dict.fromkeys(values))


def _score(res: dict, sc: Scenario) -> dict:
    """One run's figures: mean J on the scenario's windows, :func:`full_metrics`, λ_g."""
    # one yardstick for every value: the scenario's window (a J over n samples grows like
    # sqrt(n) by itself, which would decide a window study on its own)
    w = sc.window
    Jr = window_objective(res["y"], res["u"], res["r"], w)
    met = full_metrics(res, sc)
    lam = np.asarray(res["lambda_g"], float)
    lam = lam[np.isfinite(lam)]
    met["J"] = float(np.nanmean(Jr[res["control_start"] + w - 1 :]))
    met["lambda_median"] = float(np.median(lam)) if lam.size else math.nan
    met["lambda_low"] = float(np.mean(lam <= 0.03)) if lam.size else math.nan
    met["data_seed"] = res["data_seed"]
    return met


def sensitivity(
    param: str,
    scenario: str | Scenario = "gaussian",
    values: list[float] | None = None,
    opts: RunOptions | None = None,
    *,
    sarsa_samples: int | None = None,
    plots: bool = True,
) -> Path:
    """S-DeePC trained and deployed with one hyperparameter or option varied.

    For each value of ``param`` (the others at :data:`PAPER_VALUES`) a table is trained in
    grid mode on every data set of ``opts.data_seeds`` and deployed (learning on, ε as set)
    on every seed; each run is scored by the mean window J (always on the scenario's own
    ``window``-sample windows, also when ``param="window"``) and by the figures of
    :func:`~deepc_casadi.experiments.report.full_metrics` (stage cost, tail RMS, blow-up),
    with the deployed λ_g's median and its share at or below 0.03 (the drift band of the
    paper's raw data). Files: ``sensitivity.csv`` (one row per value × data set × seed),
    ``summary.md`` (means, medians with bootstrap intervals, blow-up rates, paired Wilcoxon
    tests against the paper's value when it is among the values), ``sensitivity.png``.

    Parameters
    ----------
    param : str
        A key of :data:`SENSITIVITY_VALUES`: ``window``, ``epsilon``, ``alpha``, ``gamma``
        (the paper's §4.1), ``a``, ``b`` (reward weights), ``q_init``, ``min_visits``,
        ``bins`` (:class:`~tuners.SarsaTuner` options) or ``train_change`` (1: training sees
        the noise change, 0: fixed conditions).
    scenario : str or Scenario, optional
        A key of :data:`~deepc_casadi.experiments.SCENARIOS` (default ``"gaussian"``) or a
        scenario (:func:`~deepc_casadi.experiments.load_scenario`).
    values : list of float, optional
        Values of ``param`` (default: :data:`SENSITIVITY_VALUES`); integers for ``window``,
        ``min_visits``, ``bins`` and ``train_change``. Window values must lie in
        ``[1, steps − control_start)``.
    opts : RunOptions, optional
        Output folder, size preset, seeds, data sets, run length, parallelism and solver
        (default ``RunOptions()``).
    sarsa_samples : int, optional
        Training samples per λ_g value (default: the scenario's value for the size preset,
        else the S-DeePC registry entry's); raised to 5 more than the longest window if it
        is shorter.
    plots : bool, optional
        Write ``sensitivity.png`` (default True).

    Returns
    -------
    Path
        ``summary.md``.

    Raises
    ------
    ValueError
        For an unknown ``param`` or scenario, a run too short for a window, values out of
        range, or an output folder that cannot be created or written.
    """
    opts = opts or RunOptions()
    t_start = time.perf_counter()
    sc = opts.scenario(scenario)
    values = _values(param, values, sc)
    if sarsa_samples is not None and sarsa_samples < 1:
        raise ValueError(f"--sarsa-samples must be at least 1, got {sarsa_samples}")
    samples = sarsa_samples or BUILTIN["sarsa"].budget_for(sc, opts.size)
    samples = max(samples, (max(values) if param == "window" else sc.window) + 5)
    out = check_out_dir(opts.out)
    pairs = [(v, ds) for v in values for ds in opts.data_seeds]
    trains = [
        TrainTask(sc, "sarsa", samples, data_seed=ds, solver=opts.solver, options={param: v})
        for v, ds in pairs
    ]
    with opts.shared_pool():
        infos = _train_all(trains, out / "tuners", opts)
        tasks = [
            RunTask(sc, repr(v), TunerSpec("sarsa", {"path": info["path"]}), seed, ds, opts.solver)
            for (v, ds), info in zip(pairs, infos, strict=True)
            for seed in range(opts.n_seeds)
        ]
        results = opts.run(evaluate, tasks, desc=f"{param} sensitivity")
    per = {repr(v): [] for v in values}
    rows = []
    for task, res in zip(tasks, results, strict=True):
        met = _score(res, sc)
        per[task.tuner].append(met)
        rows.append([param, task.tuner, task.data_seed, task.seed, met["J"]])
        rows[-1] += [met[k] for k in _COLUMNS]
    write_csv(
        out / "sensitivity.csv", ["param", "value", "data_seed", "seed", "J", *_COLUMNS], rows
    )
    text = _summary(param, values, per, sc, opts, samples, time.perf_counter() - t_start)
    if plots:
        from .plots import plot_sensitivity

        J = np.array([[m["J"] for m in per[repr(v)]] for v in values])
        plot_sensitivity(out, param, np.asarray(values, float), J)
    return atomic_write(out / "summary.md", text)


def _summary(param, values, per, sc, opts, samples, wall) -> str:
    """``summary.md`` of a study."""
    paper = PAPER_VALUES[param]
    n_runs = len(per[repr(values[0])])
    lines = [
        f"# S-DeePC sensitivity to `{param}`: scenario `{sc.name}`",
        "",
        f"{sc.title}. Grid-mode training with {samples} samples per λ_g value on each of the "
        f"data sets {', '.join(map(str, opts.data_seeds))} (data method `{sc.data_method}`), "
        f"deployed with learning on; {sc.steps} steps, seeds 0..{opts.n_seeds - 1} per data "
        f"set ({n_runs} runs per value). Score: mean window J over the run after control "
        "starts; the stage cost, tail RMS and blow-up of the noise-free output as in "
        "`compare`; λ_g: median of the deployed values and their share ≤ 0.03.",
        "",
    ]
    if opts.command:
        lines += [f"Command: `{opts.command}`", ""]
    lines += [
        f"| {param} | mean J | ± 95 % | median stage cost | median tail RMS | blown up | "
        "median λ_g | λ_g ≤ 0.03 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for v in values:
        ms = per[repr(v)]
        mu, h = mean_ci95([m["J"] for m in ms])
        med = {k: float(np.median([m[k] for m in ms])) for k in ("stage_cost", "tail_rms")}
        blown = int(sum(m["blowup"] for m in ms))
        lam = float(np.nanmedian([m["lambda_median"] for m in ms]))
        low = 100 * float(np.nanmean([m["lambda_low"] for m in ms]))
        lines.append(
            f"| {v:g}{' (paper)' if v == paper else ''} | {mu:.4g} | "
            f"{'—' if math.isnan(h) else f'{h:.2g}'} | {med['stage_cost']:.4g} | "
            f"{med['tail_rms']:.3g} | {blown}/{len(ms)} | {lam:.3g} | {low:.0f} % |"
        )
    best = min(values, key=lambda v: np.mean([m["J"] for m in per[repr(v)]]))
    lines += ["", f"Lowest mean J at {param} = {best:g} (the paper chose {paper:g}).", ""]
    if paper in values and len(values) > 1:
        order = [repr(paper)] + [repr(v) for v in values if v != paper]
        labels = {k: f"{param} = {k}" for k in order}
        lines += paired_sections(sc, order, labels, per)
    lines += [f"Wall time {wall:.0f} s.", ""]
    return "\n".join(lines)
