"""Structured low-rank approximation of the data (the S-DeePC paper's eq. "DeePC").

The paper replaces the data ``w_d = (u_d, y_d)`` by data ``ŵ`` whose depth-``L`` block-Hankel
matrix has the rank of an order-``n`` LTI system, ``rank H_L(ŵ) <= m·L + n`` (Willems'
fundamental lemma, ``L = T_ini + N``), before building the DeePC problem. Finding the
*nearest* such ``ŵ`` is a structured low-rank approximation (SLRA) problem (I. Markovsky,
*Low-Rank Approximation*, 2nd ed., Springer 2019); :func:`low_rank_approximation` computes a
feasible ``ŵ`` near ``w_d`` with Cadzow's iteration (J. A. Cadzow, "Signal enhancement — a
composite property mapping algorithm", IEEE Trans. ASSP 36(1), 1988): alternating projections
between the matrices of rank ``<= r`` (truncated SVD) and the block-Hankel matrices with the
measured inputs (anti-diagonal averaging of the outputs), accelerated by Anderson mixing with
a safeguard that keeps the distance between the two sets monotone.

Layout as in :mod:`deepc_casadi.hankel`: ``H_L(w)`` has ``(m+p)·L`` rows (time-major blocks,
inputs first in each block) and ``T - L + 1`` columns.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .hankel import as_signal

__all__ = ["LowRankResult", "low_rank_approximation", "estimate_order"]


@dataclass(frozen=True)
class LowRankResult:
    """What :func:`low_rank_approximation` returns.

    Attributes
    ----------
    u, y : ndarray, shape (T, m) and (T, p)
        The approximated data ``ŵ`` (``u`` is the measured input when ``fix_inputs``).
    rank : int
        The rank ``r`` imposed on ``H_L(ŵ)``.
    order : int
        The state order ``n``: given, ``rank - m·L`` when only the rank was given, or
        estimated by :func:`estimate_order`.
    order_estimated : bool
        True when ``order`` was estimated from the singular values.
    depth : int
        The Hankel depth ``L``.
    iterations : int
        Projection rounds made.
    converged : bool
        True when ``distance[-1] <= tol·σ_1(H_L(ŵ))`` was reached within ``max_iter``.
    residual : ndarray, shape (iterations + 1,)
        ``‖w_d - ŵ_k‖_F`` (all samples and channels) of each accepted iterate, from
        ``ŵ_0 = w_d``; it grows from 0 (the iteration moves away from the data to reach the
        rank), so it is *not* the monotone quantity.
    distance : ndarray, shape (iterations + 1,)
        ``‖H_L(ŵ_k) - P_r(H_L(ŵ_k))‖_F = (Σ_{i>r} σ_i²)^½``, the distance of each accepted
        iterate's Hankel matrix to the rank-``r`` matrices: non-increasing (the alternating
        projections' invariant, kept by the acceleration's safeguard).
    sv_ratio : float
        ``σ_{r+1}/σ_1`` of ``H_L(ŵ)`` at the end (from a fresh SVD).
    singular_values : ndarray
        The singular values of ``H_L(w_d)``, the raw data's Hankel matrix.
    """

    u: np.ndarray
    y: np.ndarray
    rank: int
    order: int
    order_estimated: bool
    depth: int
    iterations: int
    converged: bool
    residual: np.ndarray
    distance: np.ndarray
    sv_ratio: float
    singular_values: np.ndarray

    def summary(self) -> str:
        """One line for the controller's ``repr``: the rank and the order, and how it was had.

        Returns
        -------
        str
            ``"hankel_rank=r, n=n (estimated|given)"``.
        """
        how = "estimated" if self.order_estimated else "given"
        return f"hankel_rank={self.rank}, n={self.order} ({how})"

    def __repr__(self) -> str:
        how = "estimated" if self.order_estimated else "given"
        return (
            f"LowRankResult(rank={self.rank}, order={self.order} ({how}), depth={self.depth}, "
            f"iterations={self.iterations}, converged={self.converged}, "
            f"residual={self.residual[-1]:.3g}, sv_ratio={self.sv_ratio:.2g})"
        )


def _block_hankel(w: np.ndarray, depth: int) -> np.ndarray:
    """``H_L(w)`` without argument checks (the iteration's inner loop)."""
    T, c = w.shape
    view = np.lib.stride_tricks.sliding_window_view(w, (depth, c))[:, 0]
    return view.reshape(T - depth + 1, depth * c).T


def _hankel_average(M: np.ndarray, T: int, c: int, depth: int) -> np.ndarray:
    """The signal whose Hankel matrix is nearest to ``M`` in Frobenius norm: each sample is
    the mean of the entries of ``M`` that hold it (its anti-diagonal, per channel)."""
    K = M.shape[1]
    blocks = M.reshape(depth, c, K)
    acc = np.zeros((T, c))
    cnt = np.zeros(T)
    for i in range(depth):
        acc[i : i + K] += blocks[i].T
        cnt[i : i + K] += 1.0
    return acc / cnt[:, None]


def estimate_order(u: object, y: object, depth: int) -> tuple[int, np.ndarray]:
    """State order ``n`` of the system behind the data, from the singular values of
    ``H_L(w)``.

    Rule: the largest ratio ``σ_i/σ_{i+1}`` of consecutive singular values (1-based) with
    ``i >= m·L`` gives ``n = i - m·L``. Noise-free data of an order-``n`` system have
    ``rank H_L(w) = m·L + n`` (persistently exciting inputs), so the ratio at ``i = m·L + n``
    is unbounded; with noise it is the gap between the system's directions and the noise
    floor (21 on the paper's 2×2 data set, against ≤ 1.05 for the others). Singular values
    below ``eps·σ_1`` are raised to it, so exact zeros give one finite, largest ratio.

    Parameters
    ----------
    u, y : array_like, shape (T, m) and (T, p)
        Input and output data.
    depth : int
        Hankel depth ``L``; the rule needs ``min((m+p)·L, T-L+1) > m·L``.

    Returns
    -------
    n : int
        The estimated order.
    singular_values : ndarray
        The singular values of ``H_L(w)``, largest first.

    Raises
    ------
    ValueError
        When ``H_L(w)`` has no singular value past the first ``m·L``.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(200, 1)); x = np.zeros(2); y = []
    >>> for uk in u:
    ...     y.append([x[0]]); x = np.array([[0.9, 0.2], [0.0, 0.8]]) @ x + [0.0, uk[0]]
    >>> estimate_order(u, np.array(y), 6)[0]
    2
    """
    u_, y_ = _check_pair(u, y)
    L = _check_depth(depth, u_.shape[0])
    m = u_.shape[1]
    s = np.linalg.svd(_block_hankel(np.hstack([u_, y_]), L), compute_uv=False)
    if s.size <= m * L:
        raise ValueError(
            f"depth = {L}: H_L(w) has {s.size} singular values, none past m·L = {m * L}; "
            f"the order cannot be estimated (use a smaller depth or more data)"
        )
    floor = np.maximum(s, np.finfo(float).eps * s[0]) if s[0] > 0 else np.ones_like(s)
    ratios = floor[m * L - 1 : -1] / floor[m * L :]
    return int(np.argmax(ratios)), s


def _check_pair(u: object, y: object) -> tuple[np.ndarray, np.ndarray]:
    u_ = as_signal(u, "u")
    y_ = as_signal(y, "y")
    if u_.shape[0] != y_.shape[0]:
        raise ValueError(
            f"u and y must have the same number of samples, got {u_.shape[0]} and {y_.shape[0]}"
        )
    return u_, y_


def _check_int(value: object, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_depth(depth: object, T: int) -> int:
    L = _check_int(depth, "depth", 1)
    if L > T:
        raise ValueError(f"depth must satisfy 1 <= depth <= T = {T}, got {L}")
    return L


def low_rank_approximation(
    u: object,
    y: object,
    depth: int,
    rank: int | None = None,
    order: int | None = None,
    *,
    max_iter: int = 5000,
    tol: float = 1e-8,
    fix_inputs: bool = True,
    memory: int = 8,
) -> LowRankResult:
    """Data near ``(u, y)`` whose depth-``depth`` Hankel matrix has rank ``<= rank``.

    Cadzow's iteration (Cadzow 1988; a heuristic for Markovsky's structured low-rank
    approximation, which it does not solve exactly: it finds a point of the intersection
    near the data, not the nearest one). From ``ŵ_0 = (u, y)`` each round

    1. truncates the SVD of ``H = H_L(ŵ_k)`` to its ``r`` largest singular values, ``P_r(H)``;
    2. replaces ``ŵ`` by the signal whose Hankel matrix is nearest to ``P_r(H)`` in
       Frobenius norm (each sample the mean of its anti-diagonal), with the inputs reset to
       the measured ones when ``fix_inputs`` (the nearest Hankel matrix with those inputs).

    Both steps are Frobenius projections (onto the rank-``r`` matrices and onto an affine
    set of Hankel matrices), so the distance ``d_k = ‖H_L(ŵ_k) - P_r(H_L(ŵ_k))‖_F`` never
    increases. Plain rounds converge slowly (about 16 000 rounds to ``d/σ_1 = 1e-8`` on the
    paper's 2×2 data set, T = 600, L = 14); Anderson mixing of the last ``memory`` rounds
    brings that to a few hundred. An extrapolated iterate is kept only when its ``d`` does
    not exceed the last one's; otherwise the plain round is taken and the mixing restarts,
    so ``d_k`` stays non-increasing. The iteration stops at ``d_k <= tol·σ_1(H_L(ŵ_k))``,
    which guarantees ``σ_{r+1}/σ_1 <= tol``. Noise-free data of an order-``n`` system already
    meet it at ``k = 0`` and are returned unchanged.

    Parameters
    ----------
    u : array_like, shape (T, m)
        Input data (a 1-D array is one channel).
    y : array_like, shape (T, p)
        Output data, aligned with ``u``.
    depth : int
        Hankel depth ``L`` (``T_ini + N`` for DeePC).
    rank : int, optional
        The rank ``r``; default ``m·L + order``. At most ``min((m+p)·L, T-L+1)`` (the
        matrix's size), and at least ``m·L`` when ``fix_inputs`` (the inputs' own Hankel
        rows have that rank when persistently exciting).
    order : int, optional
        State order ``n`` (>= 0); estimated by :func:`estimate_order` when neither it nor
        ``rank`` is given.
    max_iter : int
        Largest number of rounds (>= 0); a :class:`RuntimeWarning` says when it was reached
        before ``tol``.
    tol : float
        Stopping tolerance on ``d_k/σ_1`` (>= 0).
    fix_inputs : bool
        Keep the measured inputs (default; DeePC's inputs are known exactly). False changes
        them too.
    memory : int
        Anderson mixing memory (>= 0); 0 gives the plain Cadzow iteration.

    Returns
    -------
    LowRankResult
        The new data, the rank and order used, the rounds made and the residual and distance
        histories.

    Raises
    ------
    TypeError
        For a non-integer ``depth``, ``rank``, ``order``, ``max_iter`` or ``memory``, or a
        non-bool ``fix_inputs``.
    ValueError
        For a value out of range (the message names the argument and its bounds).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> u = rng.normal(size=(200, 1)); x = np.zeros(2); y = []
    >>> for uk in u:
    ...     y.append([x[0]]); x = np.array([[0.9, 0.2], [0.0, 0.8]]) @ x + [0.0, uk[0]]
    >>> y_noisy = np.array(y) + 1e-3 * rng.normal(size=(200, 1))
    >>> res = low_rank_approximation(u, y_noisy, 6)
    >>> res.rank, res.order, res.converged, bool(res.sv_ratio <= 1e-8)
    (8, 2, True, True)
    """
    u_d, y_d = _check_pair(u, y)
    L = _check_depth(depth, u_d.shape[0])
    if not isinstance(fix_inputs, (bool, np.bool_)):
        raise TypeError(f"fix_inputs must be a bool, got {type(fix_inputs).__name__}")
    max_iter = _check_int(max_iter, "max_iter", 0)
    memory = _check_int(memory, "memory", 0)
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating, np.integer)):
        raise TypeError(f"tol must be a float, got {type(tol).__name__}")
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be finite and >= 0, got {tol!r}")
    rank, order, sv = _rank_and_order(u_d, y_d, L, rank, order, fix_inputs)
    estimated = sv is not None
    m = u_d.shape[1]
    w_d = np.hstack([u_d, y_d])
    if sv is None:
        sv = np.linalg.svd(_block_hankel(w_d, L), compute_uv=False)
    # the variables: the outputs only when the inputs are kept
    w, k, d, s1, dist, resid = _cadzow(w_d, L, rank, m if fix_inputs else 0, tol, max_iter, memory)
    converged = bool(d <= tol * s1)
    if not converged:
        warnings.warn(
            f"low_rank_approximation: max_iter = {max_iter} rounds reached with "
            f"d/σ_1 = {d / s1 if s1 else 0.0:.2g} > tol = {tol:g}",
            RuntimeWarning,
            stacklevel=2,
        )
    s = np.linalg.svd(_block_hankel(w, L), compute_uv=False)
    ratio = float(s[rank] / s[0]) if rank < s.size and s[0] > 0 else 0.0
    return LowRankResult(
        u=w[:, :m].copy(),
        y=w[:, m:].copy(),
        rank=int(rank),
        order=int(order),
        order_estimated=estimated,
        depth=L,
        iterations=k,
        converged=converged,
        residual=np.array(resid),
        distance=np.array(dist),
        sv_ratio=ratio,
        singular_values=sv,
    )


def _rank_and_order(u_d, y_d, L: int, rank, order, fix_inputs: bool):
    """The checked ``(rank, order, singular values or None)`` of :func:`low_rank_approximation`
    (the singular values when the order was estimated from them)."""
    T, m = u_d.shape
    q = m + y_d.shape[1]
    full = min(q * L, T - L + 1)
    sv = None
    if order is not None:
        order = _check_int(order, "order", 0)
    if rank is None:
        if order is None:
            order, sv = estimate_order(u_d, y_d, L)
        rank = m * L + order
        name = f"m·L + order = {m}·{L} + {order}"
    else:
        rank = _check_int(rank, "rank", 1)
        name = "rank"
        if order is None:
            order = max(rank - m * L, 0)
    if rank > full:
        raise ValueError(
            f"{name} = {rank} is larger than the data allow: H_L(w) with L = {L} is "
            f"{q * L} x {T - L + 1}, so its rank is at most {full}"
        )
    if fix_inputs and rank < m * L:
        raise ValueError(
            f"{name} = {rank} is below m·L = {m * L}, the rank of the inputs' own Hankel rows "
            f"(kept with fix_inputs=True): no data with these inputs have it"
        )
    return rank, order, sv


def _cadzow(w_d: np.ndarray, L: int, rank: int, lo: int, tol: float, max_iter: int, memory: int):
    """Cadzow's rounds on the columns ``lo:`` of ``w_d`` with the safeguarded Anderson mixing
    of :func:`low_rank_approximation`: ``(w, rounds, d, σ_1, distances, residuals)``."""
    T, q = w_d.shape

    def project(x: np.ndarray) -> tuple[np.ndarray, float, float]:
        """(the plain round from x, d(x), σ_1(H(x)))."""
        w = w_d.copy()
        w[:, lo:] = x.reshape(T, q - lo)
        U, s, Vt = np.linalg.svd(_block_hankel(w, L), full_matrices=False)
        d = float(np.sqrt(np.sum(s[rank:] ** 2)))
        nxt = _hankel_average((U[:, :rank] * s[:rank]) @ Vt[:rank], T, q, L)
        return nxt[:, lo:].ravel(), d, float(s[0]) if s.size else 0.0

    x = w_d[:, lo:].ravel().copy()
    x0 = x.copy()
    gx, d, s1 = project(x)
    dist, resid = [d], [0.0]
    xs: list[np.ndarray] = []
    fs: list[np.ndarray] = []
    k = 0
    while d > tol * s1 and k < max_iter:
        cand = gx
        xs.append(x)
        fs.append(gx - x)
        if len(xs) > memory + 1:
            xs.pop(0)
            fs.pop(0)
        if len(xs) >= 2:
            # Anderson (type II): the combination of recent residuals of least norm
            dF = np.diff(np.array(fs), axis=0).T
            dG = dF + np.diff(np.array(xs), axis=0).T
            gamma = np.linalg.lstsq(dF, fs[-1], rcond=None)[0]
            cand = gx - dG @ gamma
        g_c, d_c, s1_c = project(cand)
        if cand is not gx and d_c > d:
            # the safeguard: the plain round's distance is at most d, by the projections
            cand, (g_c, d_c, s1_c) = gx, project(gx)
            xs.clear()
            fs.clear()
        x, gx, d, s1 = cand, g_c, d_c, s1_c
        k += 1
        dist.append(d)
        resid.append(float(np.linalg.norm(x - x0)))
    w = w_d.copy()
    w[:, lo:] = x.reshape(T, q - lo)
    return w, k, d, s1, dist, resid


def _deepc_low_rank(
    u: np.ndarray, y: np.ndarray, depth: int, hankel_rank: object, order: int | None
) -> LowRankResult | None:
    """DeePC's ``hankel_rank`` argument: None, an int rank or ``"auto"`` (``m·L + n``, ``n``
    from ``order`` or estimated); the inputs are kept. Errors name ``hankel_rank``."""
    if hankel_rank is None:
        return None
    m, q = u.shape[1], u.shape[1] + y.shape[1]
    full = min(q * depth, u.shape[0] - depth + 1)
    if isinstance(hankel_rank, str):
        if hankel_rank != "auto":
            raise ValueError(f"hankel_rank must be None, an int or 'auto', got {hankel_rank!r}")
        rank = None if order is None else m * depth + order
        what = f"hankel_rank='auto' (m·L + order = {m}·{depth} + {order} = {rank})"
    elif isinstance(hankel_rank, (int, np.integer)) and not isinstance(hankel_rank, bool):
        rank = int(hankel_rank)
        what = f"hankel_rank = {rank}"
        if rank < 1:
            raise ValueError(f"hankel_rank must be None, 'auto' or an int >= 1, got {rank}")
    else:
        raise TypeError(
            f"hankel_rank must be None, an int or 'auto', got {type(hankel_rank).__name__}"
        )
    if rank is not None and rank > full:
        raise ValueError(
            f"{what} is larger than the data allow: H_L(w) with L = T_ini + horizon = {depth} "
            f"is {q * depth} x {u.shape[0] - depth + 1}, so its rank is at most {full}"
        )
    if rank is not None and rank < m * depth:
        raise ValueError(
            f"{what} is below m·L = {m}·{depth} = {m * depth}, the rank of the inputs' own "
            f"Hankel rows: the approximation keeps the measured inputs, so no data have it"
        )
    return low_rank_approximation(u, y, depth, rank, order)
