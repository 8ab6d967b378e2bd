"""Scores of a closed-loop run: the paper's window objective and the summary figures.

The S-DeePC paper scores a run by ``J_t = |a‖u‖₂ − b·M|`` on the window of the last ``n``
samples (``a = b = 1``, ``n = 40``), with ``‖u‖₂`` the 2-norm of the stacked inputs of the
window and ``M`` the RMSE of ``y − r`` over its samples and channels.

>>> import numpy as np
>>> y = np.zeros((5, 1)); u = np.ones((5, 1)); r = np.zeros((5, 1))
>>> window_objective(y, u, r, window=4)[3:]      # ‖(1, 1, 1, 1)‖₂ = 2, M = 0
array([2., 2.])
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

__all__ = ["window_objective", "window_features", "run_metrics", "mean_ci95", "knee_index"]


def window_features(
    y: np.ndarray, u: np.ndarray, r: np.ndarray, window: int = 40
) -> tuple[np.ndarray, np.ndarray]:
    """``‖u‖₂`` and ``M`` on the window of ``window`` samples ending at each step.

    Both are NaN for the first ``window - 1`` steps (no full window yet).

    Parameters
    ----------
    y : array_like, shape (steps, p)
        Measured outputs, one row per sample (a 1-D array is one channel over time).
    u : array_like, shape (steps, m)
        Applied inputs, the same number of rows as ``y``.
    r : array_like, shape (steps, p)
        References of ``y``: a constant, a ``(p,)`` vector or a ``(steps, p)`` array.
    window : int, optional
        Samples per window (default 40, the paper's ``n``), in ``[1, steps]``.

    Returns
    -------
    norm_u : ndarray, shape (steps,)
        2-norm of the stacked inputs of the window ending at each step.
    rmse : ndarray, shape (steps,)
        RMSE ``M`` of ``y − r`` over the samples and the ``p`` channels of that window.

    Raises
    ------
    ValueError
        If ``window`` is not in ``[1, steps]``.

    Examples
    --------
    >>> import numpy as np
    >>> norm_u, rmse = window_features(np.ones((3, 1)), np.ones((3, 1)), np.zeros((3, 1)), 2)
    >>> norm_u**2, rmse          # ‖(1, 1)‖₂² = 2; M = 1
    (array([nan,  2.,  2.]), array([nan,  1.,  1.]))
    """
    # a 1-D signal is one channel over time
    y, u = (np.asarray(a, float).reshape(len(a), -1) for a in (y, u))
    if len(u) != len(y):
        raise ValueError(f"u and y must have the same number of samples, got {len(u)}, {len(y)}")
    r = np.asarray(r, float)
    r = r.reshape(len(r), -1) if r.ndim == 1 and len(r) == len(y) and y.shape[1] == 1 else r
    r = np.broadcast_to(r, y.shape)  # a constant or per-channel reference broadcasts
    steps, p = y.shape
    if window < 1 or window > steps:
        raise ValueError(f"window must be in [1, {steps}] samples, got {window}")
    # cumulative sums: every window in O(steps)
    ce = np.concatenate([[0.0], np.cumsum(np.sum((y - r) ** 2, axis=1))])
    cu = np.concatenate([[0.0], np.cumsum(np.sum(u**2, axis=1))])
    norm_u = np.full(steps, np.nan)
    rmse = np.full(steps, np.nan)
    t = np.arange(window - 1, steps)
    norm_u[t] = np.sqrt(np.maximum(cu[t + 1] - cu[t + 1 - window], 0.0))
    rmse[t] = np.sqrt(np.maximum(ce[t + 1] - ce[t + 1 - window], 0.0) / (window * p))
    return norm_u, rmse


def window_objective(
    y: np.ndarray, u: np.ndarray, r: np.ndarray, window: int = 40, a: float = 1.0, b: float = 1.0
) -> np.ndarray:
    """The paper's ``J_t = |a‖u‖₂ − b·M|`` per step (NaN before the first full window).

    Parameters
    ----------
    y : array_like, shape (steps, p)
        Measured outputs, one row per sample.
    u : array_like, shape (steps, m)
        Applied inputs, the same number of rows as ``y``.
    r : array_like, shape (steps, p)
        References of ``y``.
    window : int, optional
        Samples per window (default 40), in ``[1, steps]``.
    a : float, optional
        Weight of the input norm ``‖u‖₂`` (default 1, as in the paper).
    b : float, optional
        Weight of the tracking RMSE ``M`` (default 1, as in the paper).

    Returns
    -------
    ndarray, shape (steps,)
        ``J_t`` of the window ending at step ``t``; NaN for ``t < window - 1``.

    Raises
    ------
    ValueError
        If ``window`` is not in ``[1, steps]``.

    See Also
    --------
    window_features : The two terms ``‖u‖₂`` and ``M`` separately.
    """
    norm_u, rmse = window_features(y, u, r, window)
    return np.abs(a * norm_u - b * rmse)


def _settling_step(values: np.ndarray, tol: float, end: int) -> float:
    """First step ``k`` with ``values[k:end] <= tol`` (NaN: never, or not before ``end``)."""
    v = values[:end]
    bad = np.flatnonzero(~(v <= tol))  # NaN counts as not settled
    if bad.size == 0:
        return 0.0
    k = bad[-1] + 1
    return float(k) if k < end else math.nan


def run_metrics(
    y: np.ndarray,
    u: np.ndarray,
    r: np.ndarray,
    *,
    window: int,
    change_step: int | None,
    settle: tuple,
    y_true: np.ndarray | None = None,
    control_start: int = 0,
) -> dict:
    """The summary figures of one run.

    Parameters
    ----------
    y : array_like, shape (steps, p)
        Measured outputs of the run.
    u : array_like, shape (steps, m)
        Applied inputs.
    r : array_like, shape (steps, p)
        References.
    window : int
        Samples per window of the objective ``J`` (:func:`window_objective`), in
        ``[1, steps]``.
    change_step : int or None
        Index of the first sample with the changed noise (``Scenario.change_step``); ``None``:
        no change, every full window counts as 'before'.
    settle : tuple
        ``(kind, tol)`` of the settling rule, ``kind`` one of ``"J"``, ``"Jrel"`` (``tol``
        a factor > 1) or ``"y"``, as described in :class:`~deepc_casadi.experiments.Scenario`.
        The ``"J"`` and ``"Jrel"`` rules look only at the steps before the noise change.
    y_true : array_like, shape (steps, p), optional
        Noise-free outputs, used by the ``"y"`` rule instead of ``y`` when given.
    control_start : int, optional
        First step counted in ``rmse`` (default 0); earlier, open-loop samples are left out.

    Returns
    -------
    dict
        ``J_mean_before``, ``J_peak_before`` (windows that end before the noise change),
        ``J_mean_after``, ``J_peak_after`` (windows lying entirely after it; NaN without a
        change), ``rmse`` (of ``y − r`` from ``control_start`` on), ``u_norm`` (‖u‖₂ of the
        whole stacked input sequence), ``settling_step`` (see
        :attr:`Scenario.settle <deepc_casadi.experiments.Scenario>`; NaN if it never settles).
        All values are Python floats.

    Raises
    ------
    ValueError
        If the settle kind is unknown or ``window`` is not in ``[1, steps]``.
    """
    J = window_objective(y, u, r, window)
    steps = len(J)
    change = steps if change_step is None else min(int(change_step), steps)
    before = J[window - 1 : change]
    after = J[change + window - 1 :] if change_step is not None else np.array([])

    def _stat(v, fn):
        v = v[np.isfinite(v)]
        return float(fn(v)) if v.size else math.nan

    kind, tol = settle
    if kind == "J":
        settling = _settling_step(np.where(np.arange(steps) < window - 1, np.inf, J), tol, change)
    elif kind == "Jrel":
        # J within a factor `tol` of the run's own steady level (the median J of the second
        # half of the segment before the noise change), from below or above: a run that
        # drifts to a higher level settles when the drift ends
        tail = J[max(window - 1, change // 2) : change]
        tail = tail[np.isfinite(tail)]
        level = float(np.median(tail)) if tail.size else math.nan
        dev = np.abs(np.log(np.maximum(J, 1e-300) / level))
        dev[: window - 1] = np.inf
        settling = _settling_step(dev, math.log(tol), change)
    elif kind == "y":
        dev = np.abs((y if y_true is None else y_true) - r).max(axis=1)
        settling = _settling_step(dev, tol, steps)
    else:
        raise ValueError(f"settle kind must be 'J', 'Jrel' or 'y', got {kind!r}")
    e = (y - r)[control_start:]
    return dict(
        J_mean_before=_stat(before, np.mean),
        J_peak_before=_stat(before, np.max),
        J_mean_after=_stat(after, np.mean),
        J_peak_after=_stat(after, np.max),
        rmse=float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
        u_norm=float(np.linalg.norm(u)),
        settling_step=settling,
    )


def mean_ci95(values) -> tuple[float, float]:
    """Mean and half-width of the 95 % Student-t interval (NaN half-width for < 2 values).

    Parameters
    ----------
    values : array_like of float
        The sample, e.g. one figure over seeds. NaN and infinite entries are dropped first.

    Returns
    -------
    mean : float
        Mean of the finite values (NaN if there are none).
    half_width : float
        Half-width ``t₀.₉₇₅(n − 1)·s/√n`` of the two-sided 95 % interval of the mean, with
        ``s`` the sample standard deviation of the ``n`` finite values (NaN for ``n < 2``).

    Examples
    --------
    >>> mean_ci95([1.0, 2.0, 3.0])[0]
    2.0
    """
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan
    if x.size < 2:
        return float(x.mean()), math.nan
    h = stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size)
    return float(x.mean()), float(h)


def knee_index(x: np.ndarray, y: np.ndarray) -> int:
    """Index of the knee of a decreasing curve ``y(x)`` on log-log axes.

    The point farthest from the chord joining the first and the last point (after scaling
    both log axes to [0, 1]): where the steep fall turns into the flat tail (the paper's
    point C in its Fig. 3).

    Parameters
    ----------
    x : array_like, shape (n,)
        Abscissae, positive and finite, ordered (the first and the last span the curve).
    y : array_like, shape (n,)
        Ordinates, positive and finite.

    Returns
    -------
    int
        Index into ``x`` of the knee, in ``[0, n)``.

    Raises
    ------
    ValueError
        With fewer than 3 points or a value whose logarithm is not finite (zero, negative,
        NaN or infinite).

    Examples
    --------
    >>> import numpy as np
    >>> x = np.logspace(-3, 1, 41)
    >>> k = knee_index(x, 1.0 / (1.0 + (x / 0.01) ** 2) + 1e-3)
    >>> k, round(float(x[k]), 2)  # where the x⁻² fall meets the 1e-3 floor (near x = 0.32)
    (26, 0.4)
    """
    lx, ly = np.log10(np.asarray(x, float)), np.log10(np.asarray(y, float))
    if lx.size < 3 or not (np.all(np.isfinite(lx)) and np.all(np.isfinite(ly))):
        raise ValueError("knee_index needs at least 3 positive, finite points")
    sx = (lx - lx[0]) / (lx[-1] - lx[0])
    span = ly.max() - ly.min()
    sy = (ly - ly.min()) / span if span > 0 else np.zeros_like(ly)
    dx, dy = sx[-1] - sx[0], sy[-1] - sy[0]
    dist = np.abs(dy * (sx - sx[0]) - dx * (sy - sy[0])) / math.hypot(dx, dy)
    return int(np.argmax(dist))
