"""Time plots of a closed-loop run (:meth:`deepc_casadi.SimulationResult.plot`).

matplotlib is imported only when a plot is drawn, so that building and running controllers
never pays for it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from .simulate import SimulationResult

__all__ = ["plot_result", "fallback_intervals", "plan_steps", "MAX_PLANS"]

#: Most plans drawn by ``plot(predictions=True)``: more hide the run they are drawn over.
MAX_PLANS = 25


def plan_steps(y_plan: np.ndarray, most: int = MAX_PLANS) -> np.ndarray:
    """The steps whose plans are drawn: up to ``most`` evenly spaced solved steps.

    Parameters
    ----------
    y_plan : ndarray, shape (steps, horizon, p)
        Predicted outputs per step, NaN for steps without a plan.
    most : int
        Largest number of steps returned.

    Returns
    -------
    ndarray of int
        Increasing step indices, each with a plan; all of them when there are at most
        ``most``.

    Examples
    --------
    >>> import numpy as np
    >>> y = np.zeros((10, 3, 1)); y[:4] = np.nan
    >>> plan_steps(y, most=3).tolist()
    [4, 6, 9]
    """
    have = np.flatnonzero(np.all(np.isfinite(y_plan.reshape(len(y_plan), -1)), axis=1))
    if have.size <= most:
        return have
    return have[np.unique(np.round(np.linspace(0, have.size - 1, most)).astype(int))]


def _draw_plans(ax_y, ax_u, res, dt: float, y_colors: list, u_colors: list) -> None:
    N = res.y_plan.shape[1]
    for k, t0 in enumerate(plan_steps(res.y_plan)):
        tt = (t0 + np.arange(N)) * dt
        for i, c in enumerate(y_colors):
            label = "plans" if (k == 0 and i == 0) else None
            ax_y.plot(tt, res.y_plan[t0, :, i], lw=0.7, alpha=0.45, color=c, label=label)
            ax_y.plot(tt[0], res.y_plan[t0, 0, i], ".", ms=3, color=c, alpha=0.6)
        for i, c in enumerate(u_colors):
            ax_u.step(tt, res.u_plan[t0, :, i], where="post", lw=0.7, alpha=0.45, color=c)


def fallback_intervals(fallback: np.ndarray, time: np.ndarray, dt: float) -> list[tuple]:
    """``(start, end)`` times of the runs of consecutive fallback steps.

    A step ``t`` covers ``[time[t], time[t] + dt)``: its input is held for one sample.

    Parameters
    ----------
    fallback : ndarray of bool, shape (steps,)
        True where the controller's answer was not used.
    time : ndarray, shape (steps,)
        Time of each step.
    dt : float
        Sample time.

    Returns
    -------
    list of tuple
        One ``(start, end)`` pair per run, in time order.

    Examples
    --------
    >>> import numpy as np
    >>> fallback_intervals(np.array([0, 1, 1, 0, 1], bool), np.arange(5) * 0.5, 0.5)
    [(0.5, 1.5), (2.0, 2.5)]
    """
    f = np.concatenate([[False], np.asarray(fallback, bool), [False]])
    starts = np.flatnonzero(~f[:-1] & f[1:])
    ends = np.flatnonzero(f[:-1] & ~f[1:])
    return [(float(time[a]), float(time[b - 1] + dt)) for a, b in zip(starts, ends, strict=True)]


def plot_result(
    res: SimulationResult,
    axes=None,
    *,
    lambda_g: bool | None = None,
    title: str | None = None,
    predictions: bool = False,
) -> Figure:
    """Outputs with their references, inputs and λ_g of a closed-loop run against time.

    What :meth:`deepc_casadi.SimulationResult.plot` calls; the panels and marks are
    described there.

    Parameters
    ----------
    res : SimulationResult
        The run.
    axes : sequence of matplotlib Axes, optional
        One per panel (outputs, inputs, and λ_g when drawn); default a new pyplot figure.
    lambda_g : bool, optional
        Draw the λ_g panel; default only when λ_g changed during the run.
    title : str, optional
        Figure title (default: steps not solved, and λ_g when constant; ``""`` for none).
    predictions : bool, optional
        Draw the plans of up to :data:`MAX_PLANS` evenly spaced solved steps (needs a run
        with ``keep_plans=True``).

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into.

    Raises
    ------
    ValueError
        If ``axes`` does not hold one Axes per panel, or ``predictions`` is asked of a run
        without plans.
    """
    if predictions and (res.y_plan is None or res.u_plan is None):
        raise ValueError("predictions=True needs the plans: run simulate(..., keep_plans=True)")
    lam = np.asarray(res.lambda_g, float)
    controlled = lam[np.isfinite(lam)]
    if lambda_g is None:
        # a panel only when a tuner moved λ_g: a constant one is better said in the title
        lambda_g = controlled.size > 0 and np.ptp(controlled) > 0.0
    n_panels = 3 if lambda_g else 2
    if axes is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(
            n_panels, 1, sharex=True, figsize=(7.5, 2.2 * n_panels + 0.8), squeeze=False
        )
        axes = axes[:, 0]
    else:
        axes = np.ravel(np.asarray(axes, dtype=object))
        if axes.size != n_panels:
            raise ValueError(
                f"axes must hold {n_panels} matplotlib Axes (outputs, inputs"
                + (", lambda_g" if lambda_g else "")
                + f"), got {axes.size}"
            )
        fig = axes[0].figure
    ax_y, ax_u = axes[0], axes[1]
    t = np.asarray(res.time, float)
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    y_colors, u_colors = [], []
    for i in range(res.y.shape[1]):
        (line,) = ax_y.plot(t, res.y[:, i], lw=1.2, label=f"$y_{{{i + 1}}}$")
        y_colors.append(line.get_color())
        ax_y.plot(t, res.r[:, i], "--", lw=0.9, color=line.get_color(), label=f"$r_{{{i + 1}}}$")
    ax_y.set_ylabel("output")
    for i in range(res.u.shape[1]):
        (line,) = ax_u.step(t, res.u[:, i], where="post", lw=1.2, label=f"$u_{{{i + 1}}}$")
        u_colors.append(line.get_color())
    ax_u.set_ylabel("input")
    if predictions:
        _draw_plans(ax_y, ax_u, res, dt, y_colors, u_colors)
    if lambda_g:
        ax_l = axes[2]
        ax_l.step(t, lam, where="post", color="k", lw=1.2, label=r"$\lambda_g$")
        if controlled.size and controlled.min() > 0.0:
            ax_l.set_yscale("log")
        ax_l.set_ylabel(r"$\lambda_g$")
    spans = fallback_intervals(res.fallback, t, dt)
    for ax in axes:
        if res.control_start > 0 and res.control_start < t.size:
            ax.axvline(t[res.control_start], color="0.5", lw=0.8, ls=":")
        for k, (a, b) in enumerate(spans):
            # one legend entry for all of them, on the input panel (whose values they mark)
            label = "fallback input" if (ax is ax_u and k == 0) else None
            ax.axvspan(a, b, color="tab:red", alpha=0.15, lw=0, label=label)
    for ax in axes:
        ax.legend(loc="best", fontsize="small", ncol=2)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    if title is None:
        n_ctrl = int(np.count_nonzero(np.isfinite(lam)))
        title = f"closed loop: {res.n_failed} of {n_ctrl} controlled steps not solved"
        if not lambda_g and controlled.size:
            title += rf", $\lambda_g$ = {controlled[0]:.3g}"
    if title:
        fig.suptitle(title)
    return fig
