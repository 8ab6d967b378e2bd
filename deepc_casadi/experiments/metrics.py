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

__all__ = [
    "window_objective",
    "window_features",
    "run_metrics",
    "mean_ci95",
    "knee_index",
    "stage_cost",
    "tail_rms",
    "input_variation",
    "switching_rate",
    "resettle_steps",
]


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


# ----------------------------------------------------------------- metrics beside J
# J = |a‖u‖ − bM| is small both when the loop regulates and when it does nothing useful
# (a‖u‖ ≈ bM), so these figures rank controllers where J alone cannot.


def _rows(a, name: str) -> np.ndarray:
    """``a`` as a float (steps, channels) array; a 1-D array is one channel over time."""
    x = np.asarray(a, dtype=float)
    if x.ndim == 1:
        x = x.reshape(-1, 1)
    if x.ndim != 2:
        raise ValueError(f"{name} must be a (steps, channels) array, got shape {x.shape}")
    return x


def _weight(w, n: int, name: str) -> np.ndarray:
    """A weight as an (n, n) matrix: None (identity), a scalar, a diagonal or a matrix."""
    if w is None:
        return np.eye(n)
    W = np.asarray(w, dtype=float)
    if W.ndim == 0:
        return float(W) * np.eye(n)
    if W.ndim == 1 and W.size == n:
        return np.diag(W)
    if W.shape == (n, n):
        return W
    raise ValueError(
        f"{name} must be a scalar, a ({n},) diagonal or an ({n}, {n}) matrix, got shape {W.shape}"
    )


def stage_cost(y, u, r=0.0, *, Q=None, R=None, start: int = 0) -> float:
    """The MPC stage cost summed over the run: ``Σ_t ‖y_t − r_t‖²_Q + ‖u_t‖²_R``.

    Parameters
    ----------
    y : array_like, shape (steps, p)
        Outputs (measured or noise-free).
    u : array_like, shape (steps, m)
        Applied inputs, the same number of rows as ``y``.
    r : array_like, optional
        Reference: a constant, a ``(p,)`` vector or a ``(steps, p)`` array (default 0).
    Q : array_like, optional
        Output weight: a scalar, a ``(p,)`` diagonal or a ``(p, p)`` matrix (default I).
    R : array_like, optional
        Input weight: a scalar, an ``(m,)`` diagonal or an ``(m, m)`` matrix (default I).
    start : int, optional
        First step summed (default 0; e.g. the first closed-loop step).

    Returns
    -------
    float
        The sum over steps ``start .. steps − 1``.

    Raises
    ------
    ValueError
        If the shapes disagree or ``start`` is outside ``[0, steps]``.

    Examples
    --------
    >>> stage_cost([[1.0], [2.0]], [[0.5], [0.0]], Q=2.0, R=4.0)  # 2(1 + 4) + 4·0.25
    11.0
    """
    y, u = _rows(y, "y"), _rows(u, "u")
    if len(u) != len(y):
        raise ValueError(f"u and y must have the same number of samples, got {len(u)}, {len(y)}")
    if not 0 <= start <= len(y):
        raise ValueError(f"start must be in [0, {len(y)}], got {start}")
    e = (y - np.broadcast_to(np.asarray(r, float), y.shape))[start:]
    Qm, Rm = _weight(Q, y.shape[1], "Q"), _weight(R, u.shape[1], "R")
    us = u[start:]
    return float(np.einsum("ti,ij,tj->", e, Qm, e) + np.einsum("ti,ij,tj->", us, Rm, us))


def tail_rms(y_true, r=0.0, *, tail: int) -> float:
    """RMS of ``y − r`` over the last ``tail`` samples and every channel.

    Meant for the noise-free output (``ClosedLoopHistory.y_true``): measurement noise would
    otherwise set a floor that hides whether the loop regulates.

    Parameters
    ----------
    y_true : array_like, shape (steps, p)
        Noise-free outputs.
    r : array_like, optional
        Reference (constant, ``(p,)`` or ``(steps, p)``; default 0).
    tail : int
        Samples at the end of the run, in ``[1, steps]``.

    Returns
    -------
    float
        ``sqrt(mean((y − r)²))`` over those samples and channels.

    Raises
    ------
    ValueError
        If ``tail`` is not in ``[1, steps]``.

    Examples
    --------
    >>> tail_rms([[5.0], [3.0], [-4.0]], tail=2)  # sqrt((9 + 16) / 2)
    3.5355339059327378
    """
    y = _rows(y_true, "y_true")
    if not 1 <= tail <= len(y):
        raise ValueError(f"tail must be in [1, {len(y)}] samples, got {tail}")
    e = (y - np.broadcast_to(np.asarray(r, float), y.shape))[-tail:]
    return float(np.sqrt(np.mean(e**2)))


def input_variation(u, *, start: int = 0) -> float:
    """``Σ_t ‖u_t − u_{t−1}‖²`` over ``t = start + 1 .. steps − 1`` (the input's chatter).

    Parameters
    ----------
    u : array_like, shape (steps, m)
        Applied inputs.
    start : int, optional
        First sample of the differences (default 0).

    Returns
    -------
    float
        The sum of squared input increments (0 for fewer than 2 samples).

    Raises
    ------
    ValueError
        If ``start`` is negative.

    Examples
    --------
    >>> input_variation([[0.0, 0.0], [1.0, 2.0], [1.0, 0.0]])  # (1 + 4) + 4
    9.0
    """
    if start < 0:
        raise ValueError(f"start must be >= 0, got {start}")
    d = np.diff(_rows(u, "u")[start:], axis=0)
    return float(np.sum(d**2))


def switching_rate(lambda_g, *, rtol: float = 1e-9) -> float:
    """Fraction of consecutive steps at which λ_g changes.

    A change is ``|λ_t − λ_{t−1}| > rtol·max(|λ_t|, |λ_{t−1}|)``. A fixed λ gives 0; a tuner
    that draws a new grid value every step gives about ``1 − 1/(grid size)``.

    Parameters
    ----------
    lambda_g : array_like, shape (steps,)
        λ_g used at each controlled step (NaN entries, e.g. open-loop steps, are dropped).
    rtol : float, optional
        Relative tolerance of "the same λ" (default 1e-9).

    Returns
    -------
    float
        Changes divided by the ``n − 1`` consecutive pairs of the ``n`` finite values; NaN
        for fewer than 2 values.

    Examples
    --------
    >>> switching_rate([0.1, 0.1, 0.2, 0.2, 0.1])  # 2 changes in 4 pairs
    0.5
    """
    lam = np.asarray(lambda_g, dtype=float).ravel()
    lam = lam[np.isfinite(lam)]
    if lam.size < 2:
        return math.nan
    a, b = lam[1:], lam[:-1]
    changed = np.abs(a - b) > rtol * np.maximum(np.abs(a), np.abs(b))
    return float(np.mean(changed))


def resettle_steps(
    y_true,
    r=0.0,
    *,
    change_step: int,
    band: float | None = None,
    factor: float = 2.0,
    window: int = 100,
) -> float:
    """Steps from a change until ``max_i |y_i − r_i|`` re-enters its band for good.

    The band is ``band`` when given; otherwise ``factor`` times the largest deviation
    ``max_i |y_i − r_i|`` over the ``window`` samples just before ``change_step`` (the loop's
    own pre-change level; a loop that was not settled before gets a wide band). The result
    is ``k − change_step`` for the first ``k ≥ change_step`` after which every sample stays
    inside the band to the end of the run: 0 if the change never pushed it out, NaN if it is
    still outside at the last sample.

    Parameters
    ----------
    y_true : array_like, shape (steps, p)
        Noise-free outputs (measurement noise would widen every band).
    r : array_like, optional
        Reference (constant, ``(p,)`` or ``(steps, p)``; default 0).
    change_step : int
        First sample of the changed plant or noise, in ``[1, steps)``.
    band : float, optional
        Absolute band (> 0); default: ``factor`` times the pre-change peak.
    factor : float, optional
        Width of the default band relative to the pre-change peak (default 2, > 0).
    window : int, optional
        Samples before the change that set the default band (default 100; fewer if the
        run has fewer).

    Returns
    -------
    float
        Steps to re-settle (NaN: not re-settled by the end).

    Raises
    ------
    ValueError
        If ``change_step`` is not in ``[1, steps)``, ``band`` or ``factor`` is not > 0, or
        ``window < 1``.

    Examples
    --------
    >>> y = [0.1, -0.1, 0.1, 2.0, 1.0, 0.15, 0.1, 0.1]
    >>> resettle_steps(y, change_step=3)          # band 0.2: inside again from sample 5
    2.0
    """
    y = _rows(y_true, "y_true")
    steps = len(y)
    if not 1 <= change_step < steps:
        raise ValueError(f"change_step must be in [1, {steps}), got {change_step}")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    if not factor > 0:
        raise ValueError(f"factor must be > 0, got {factor}")
    dev = np.abs(y - np.broadcast_to(np.asarray(r, float), y.shape)).max(axis=1)
    if band is None:
        band = factor * float(dev[max(0, change_step - window) : change_step].max())
    elif not band > 0:
        raise ValueError(f"band must be > 0, got {band}")
    outside = np.flatnonzero(~(dev[change_step:] <= band))  # NaN counts as outside
    if outside.size == 0:
        return 0.0
    k = int(outside[-1]) + 1
    return float(k) if change_step + k < steps else math.nan
