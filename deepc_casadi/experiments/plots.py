"""Figures of the experiments, in the spirit of the paper's (matplotlib, Agg backend)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .output import save_figure

__all__ = ["plot_compare", "plot_sweep", "plot_sensitivity"]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def plot_compare(
    out: Path, scenario, labels: dict, runs: dict, J: dict, colors: dict | None = None
) -> list[Path]:
    """``J.png``, ``lambda.png`` and ``outputs.png`` of a comparison.

    ``runs[tuner]`` is the list of run dicts (one per seed), ``J[tuner]`` the matching
    ``(seeds, steps)`` array of window objectives.

    ``J.png`` shows the median over runs of J against time (with the quartiles as a band
    for more than two runs), ``lambda.png`` the λ_g of each tuner's first run (a λ that
    switches: faint per-step markers and a running median over a window), ``outputs.png``
    that run's outputs (the middle disc of the spring, both outputs otherwise) and every
    input; line styles differ per tuner, the noise or plant change is marked in each.

    Parameters
    ----------
    out : Path
        Existing folder to write the three files into (replaced if present).
    scenario : Scenario
        The scenario of the runs (its ``name``, ``plant``, ``dt``, ``change_step`` and
        ``window`` label the axes).
    labels : dict of str to str
        Legend label per tuner key.
    runs : dict of str to list of dict
        Per tuner key, the results of :func:`~deepc_casadi.experiments.tasks.evaluate`, one
        per seed (only the first is drawn; it needs ``y``, ``u``, ``lambda_g`` and ``seed``).
    J : dict of str to ndarray
        Per tuner key, the ``(seeds, steps)`` window objectives
        (:func:`~deepc_casadi.experiments.window_objective`), NaN before the first full
        window.
    colors : dict of str to str, optional
        Matplotlib colour per tuner key (the registry entries'); a missing or None colour
        takes the next of a fixed cycle.

    Returns
    -------
    list of Path
        The files written: ``out/J.png, ``out/lambda.png``, ``out/outputs.png``.
    """
    plt = _plt()
    colors = _colors(list(J) + [k for k in runs if k not in J], colors or {})
    change = scenario.change_step
    if change is not None and change >= scenario.steps:
        change = None  # the run ends before the noise changes

    args = (plt, out, scenario, labels, colors, change)
    return [_plot_J(*args, J), _plot_lambda(*args, runs), _plot_outputs(*args, runs)]


def _plot_J(plt, out, scenario, labels, colors, change, J) -> Path:
    """``J.png``: the median window objective over runs, quartiles as a band."""
    dt = scenario.dt
    fig, ax = plt.subplots(figsize=(9, 4.2))
    for tu, Jt in J.items():
        t = np.arange(Jt.shape[1]) * dt
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # no full window yet: NaN
            # median and quartiles: a few seeds that blow up must not hide the typical run
            lo, mid, hi = np.nanpercentile(Jt, [25, 50, 75], axis=0)
        ax.semilogy(t, mid, color=colors[tu], ls=_styles(list(J))[tu], lw=1.0, label=labels[tu])
        if Jt.shape[0] > 2:
            ax.fill_between(t, lo, hi, color=colors[tu], alpha=0.15, lw=0)
    if change is not None:
        ax.axvline(
            change * dt, color="0.4", ls="--", lw=0.8, label=f"{scenario.change_kind} change"
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"J = |‖u‖₂ − M| ({scenario.window}-sample windows; plant units)")
    ax.set_title(
        f"{scenario.name}: window objective, median (band: quartiles) over {Jt.shape[0]} runs"
    )
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, out / "J.png")


def _plot_lambda(plt, out, scenario, labels, colors, change, runs) -> Path:
    """``lambda.png``: λ_g of each tuner's first run."""
    dt = scenario.dt
    first = runs[next(iter(runs))][0]
    styles = _styles(list(runs))
    fig, ax = plt.subplots(figsize=(9, 4.0))
    for tu, rs in runs.items():
        lam = np.asarray(rs[0]["lambda_g"], float)
        t = np.arange(lam.size) * dt
        if _switches(lam):
            # a λ that changes every step would paint a solid band over the other traces:
            # the steps as faint markers, the running median over a window as the line
            ax.plot(t, lam, ".", ms=1.5, alpha=0.25, color=colors[tu])
            ax.semilogy(
                t,
                _running_median(lam, scenario.window),
                color=colors[tu],
                ls=styles[tu],
                lw=1.4,
                label=f"{labels[tu]} (dots: per step; line: running median, "
                f"{scenario.window} steps)",
            )
        else:
            ax.semilogy(t, lam, color=colors[tu], ls=styles[tu], lw=1.4, label=labels[tu])
    ax.set_yscale("log")
    if change is not None:
        ax.axvline(
            change * dt, color="0.4", ls="--", lw=0.8, label=f"{scenario.change_kind} change"
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("λ_g (dimensionless weight)")
    ax.set_title(
        f"{scenario.name}: λ_g over time (data set {first.get('data_seed', '?')}, "
        f"seed {first['seed']})"
    )
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, out / "lambda.png")


def _plot_outputs(plt, out, scenario, labels, colors, change, runs) -> Path:
    """``outputs.png``: the first run's outputs and every input."""
    dt = scenario.dt
    styles = _styles(list(runs))
    # the spring's middle disc lags most (the paper plots it); the 2×2 plant: both outputs;
    # every input channel
    r0 = runs[next(iter(runs))][0]
    p, m = r0["y"].shape[1], r0["u"].shape[1]
    channels = [1] if scenario.is_spring else list(range(min(p, 2)))
    unit = " (rad)" if scenario.is_spring else " (plant units)"
    rows = len(channels) + m
    fig, axes = plt.subplots(rows, 1, figsize=(9, 2.1 * rows), sharex=True)
    axes = np.atleast_1d(axes)
    for tu, rs in runs.items():
        r0 = rs[0]
        t = np.arange(r0["y"].shape[0]) * dt
        kw = dict(color=colors[tu], ls=styles[tu], lw=1.0)
        for ax, ch in zip(axes, channels, strict=False):
            ax.plot(t, r0["y"][:, ch], label=labels[tu], **kw)
            ax.set_ylabel(f"y{ch + 1}{unit}")
        for j in range(m):
            ax = axes[len(channels) + j]
            ax.step(t, r0["u"][:, j], where="post", **kw)
            ax.set_ylabel(f"u{j + 1}{unit}")
    for ax in axes:
        ax.grid(alpha=0.3)
        if change is not None:
            ax.axvline(change * dt, color="0.4", ls="--", lw=0.8)
    axes[0].legend(fontsize=7)
    axes[0].set_title(
        f"{scenario.name}: measured outputs and every input (data set "
        f"{r0.get('data_seed', '?')}, seed {r0['seed']})"
    )
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    return save_figure(fig, out / "outputs.png")


def _styles(keys: list[str]) -> dict:
    # distinct dashes: traces that coincide (e.g. two constant λ) stay visible
    cycle = ["-", "--", "-.", ":", (0, (5, 1, 1, 1)), (0, (3, 1, 1, 1, 1, 1))]
    return {k: cycle[i % len(cycle)] for i, k in enumerate(keys)}


def _switches(lam: np.ndarray) -> bool:
    v = lam[np.isfinite(lam)]
    return v.size > 1 and float(np.mean(np.diff(v) != 0)) > 0.05


def _running_median(x: np.ndarray, n: int) -> np.ndarray:
    """Median of the last ``n`` finite values at each step (NaN before the first)."""
    out = np.full(x.shape, np.nan)
    for k in range(x.size):
        w = x[max(0, k - n + 1) : k + 1]
        w = w[np.isfinite(w)]
        if w.size:
            out[k] = np.median(w)
    return out


def _colors(keys: list[str], given: dict) -> dict:
    # tab10 without the built-ins' red, blue and green: a plug-in does not look like them
    cycle = iter(["tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"] * 5)
    return {k: given.get(k) or next(cycle) for k in keys}


def plot_sweep(out: Path, lam: np.ndarray, norm_u: np.ndarray, rmse: np.ndarray, knee: int):
    """``sweep.png``: mean ‖u‖₂ and M against λ_g (the paper's Fig. 3), knee marked.

    Parameters
    ----------
    out : Path
        Existing folder to write ``sweep.png`` into.
    lam : ndarray, shape (n,)
        The fixed λ_g values, positive.
    norm_u : ndarray, shape (n,)
        Mean window ‖u‖₂ per λ_g value (left log axis), positive.
    rmse : ndarray, shape (n,)
        Mean window RMSE ``M`` per λ_g value (right log axis), positive.
    knee : int
        Index into ``lam`` of the knee to mark (:func:`~deepc_casadi.experiments.knee_index`).

    Returns
    -------
    Path
        ``out/sweep.png``.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.loglog(lam, norm_u, "o-", color="tab:red", label="‖u‖₂ (window)")
    ax.set_xlabel("λ_g")
    ax.set_ylabel("‖u‖₂", color="tab:red")
    ax2 = ax.twinx()
    ax2.loglog(lam, rmse, "s-", color="tab:blue", label="M = RMSE (window)")
    ax2.set_ylabel("M", color="tab:blue")
    ax.axvline(lam[knee], color="k", ls=":", lw=1.0)
    ax.annotate(
        f"knee (C): λ_g = {lam[knee]:.3g}",
        (lam[knee], norm_u[knee]),
        xytext=(8, 12),
        textcoords="offset points",
        fontsize=8,
    )
    ax.grid(alpha=0.3, which="both")
    fig.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, out / "sweep.png")


def plot_sensitivity(out: Path, param: str, values: np.ndarray, J: np.ndarray):
    """``sensitivity.png``: mean J of each run (dots) and the mean over seeds (line).

    Parameters
    ----------
    out : Path
        Existing folder to write ``sensitivity.png`` into.
    param : str
        Name of the varied hyperparameter (the x-axis label).
    values : ndarray, shape (n,)
        Its values.
    J : ndarray, shape (n, seeds)
        Mean window objective of each run, one row per value (log axis: positive; NaN
        entries are left out of the mean).

    Returns
    -------
    Path
        ``out/sensitivity.png``.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for k, v in enumerate(values):
        ax.plot(np.full(J.shape[1], v), J[k], ".", color="tab:blue", alpha=0.5)
    ax.plot(values, np.nanmean(J, axis=1), "o-", color="tab:red", label="mean over seeds")
    ax.set_xlabel(param)
    ax.set_ylabel("mean J over the run")
    ax.set_yscale("log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, out / "sensitivity.png")
