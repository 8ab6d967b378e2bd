"""Block-Hankel matrices and the persistency-of-excitation check.

Layout (library-wide, DESIGN §3): time-major blocks, column ``j`` of the depth-``L`` Hankel
matrix of ``w`` (shape ``(T, c)``) is ``[w_j; w_{j+1}; ...; w_{j+L-1}]``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "hankel",
    "check_persistency",
    "as_signal",
    "as_trajectory",
    "clearly_full_rank",
    "gram_full_rank",
]


def as_signal(w: object, name: str, channels: int | None = None) -> np.ndarray:
    """Return ``w`` as a finite 2-D float array ``(time, channels)``.

    Parameters
    ----------
    w : array_like
        The signal, time along the rows; a 1-D array is read as a single channel.
    name : str
        Name used in error messages (e.g. ``"u_data"``).
    channels : int, optional
        Required number of channels (columns); not checked when omitted.

    Returns
    -------
    ndarray, shape (T, channels)
        A float copy (or view) of ``w``.

    Raises
    ------
    TypeError
        If ``w`` is not numeric.
    ValueError
        If ``w`` is not 1-D or 2-D, has the wrong number of channels, or contains NaN/inf
        (the message gives the first bad row and column).

    Examples
    --------
    >>> as_signal([1.0, 2.0, 3.0], "y").shape
    (3, 1)
    """
    if np.iscomplexobj(w):
        # a float cast would drop the imaginary part with only a ComplexWarning
        raise TypeError(f"{name} must be real, got complex values")
    try:
        a = np.asarray(w, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array, got {type(w).__name__}") from exc
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (time, channels), got shape {a.shape}")
    if channels is not None and a.shape[1] != channels:
        raise ValueError(f"{name} must have {channels} channel(s) (columns), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"{name} contains NaN or inf (first at row {bad[0]}, column {bad[1]})")
    return a


def as_trajectory(r: object, horizon: int, channels: int, name: str) -> np.ndarray:
    """A reference over the horizon, ``(horizon, channels)``.

    Parameters
    ----------
    r : array_like
        ``(channels,)`` (held over the horizon), ``(horizon, channels)``, or a scalar when
        ``channels == 1``.
    horizon : int
        Number of steps ``N``.
    channels : int
        Number of channels.
    name : str
        Name used in error messages (e.g. ``"y_ref"``).

    Returns
    -------
    ndarray, shape (horizon, channels)
        The reference at every step (a read-only broadcast view for a held ``r``).

    Raises
    ------
    ValueError
        On any other shape, or NaN/inf entries.

    Examples
    --------
    >>> as_trajectory([1.0, 0.5], 3, 2, "y_ref")
    array([[1. , 0.5],
           [1. , 0.5],
           [1. , 0.5]])
    """
    if r is None:
        raise TypeError(
            f"{name} is required: shape ({channels},) or (horizon={horizon}, {channels})"
        )
    if np.iscomplexobj(r):
        raise TypeError(f"{name} must be real, got complex values")
    try:
        a = np.asarray(r, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array, got {type(r).__name__}") from exc
    if a.ndim == 0 and channels == 1:
        a = a.reshape(1)
    if a.shape == (channels,):
        a = np.broadcast_to(a, (horizon, channels))
    if a.shape != (horizon, channels):
        raise ValueError(
            f"{name} must have shape ({channels},) or (horizon={horizon}, {channels}), "
            f"got {np.shape(r)}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def hankel(w: np.ndarray, depth: int) -> np.ndarray:
    """Block-Hankel matrix of depth ``depth`` of the signal ``w``.

    Parameters
    ----------
    w : array_like, shape (T, c)
        Signal, time along the rows (a 1-D array is one channel).
    depth : int
        Number of block rows ``L``; ``1 <= L <= T``.

    Returns
    -------
    H : ndarray, shape (L*c, T-L+1)
        Column ``j`` is ``[w_j; w_{j+1}; ...; w_{j+L-1}]`` (time-major).

    Examples
    --------
    >>> import numpy as np
    >>> from deepc_casadi import hankel
    >>> hankel(np.arange(5.0), 3)
    array([[0., 1., 2.],
           [1., 2., 3.],
           [2., 3., 4.]])
    """
    a = as_signal(w, "w")
    T, c = a.shape
    if not isinstance(depth, (int, np.integer)) or isinstance(depth, bool):
        raise TypeError(f"depth must be an int, got {type(depth).__name__}")
    if not 1 <= depth <= T:
        raise ValueError(f"depth must satisfy 1 <= depth <= T = {T}, got {depth}")
    cols = T - depth + 1
    # A strided view of the (T, c) array gives (cols, depth, c); its time-major flatten is
    # exactly one Hankel column per row.
    view = np.lib.stride_tricks.sliding_window_view(a, (depth, c))[:, 0]
    # always a copy: with one column or one row the transposed view is already contiguous,
    # and ascontiguousarray would hand back a read-only alias of ``w``
    return np.array(view.reshape(cols, depth * c).T, order="C", copy=True)


def check_persistency(u_data: np.ndarray, depth: int, order: int | None = None) -> int:
    """Check that ``u_data`` is persistently exciting of order ``depth`` (+ ``order``).

    Requires ``rank(H_L(u)) = m·L`` (the rank of ``[Up; Uf]``), and with a known state order
    ``n`` the rank ``m·(L+n)`` of the depth-``L+n`` Hankel matrix instead (Willems'
    fundamental lemma). The rank uses the SVD with NumPy's default tolerance
    (``max(shape)·eps·s_max``).

    Parameters
    ----------
    u_data : array_like, shape (T, m)
        Input data.
    depth : int
        ``L = T_ini + N``.
    order : int, optional
        State order ``n``, when known.

    Returns
    -------
    int
        The rank found (``m·L``, or ``m·(L+n)`` with the order).

    Raises
    ------
    ValueError
        With the rank found, the rank needed and the minimum data length ``(m+1)·L - 1``
        (``(m+1)·(L+n) - 1`` with the order) when the data are too short or not exciting.

    Examples
    --------
    >>> import numpy as np
    >>> u = np.random.default_rng(0).normal(size=(50, 2))
    >>> check_persistency(u, 5)
    10
    >>> check_persistency(np.ones((50, 2)), 5)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: u_data is not persistently exciting ... matrix is 1, needed m·L = 10; ...
    """
    u = as_signal(u_data, "u_data")
    T, m = u.shape
    if order is not None and (
        isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0
    ):
        raise ValueError(f"order must be None or an integer >= 0, got {order!r}")
    L = depth + (order or 0)
    need_T = (m + 1) * L - 1
    label = f"L = {depth}" + (f" + n = {order}" if order else "")
    # the formulas as the user reads them: with a known order the depth is L + n
    sym = "(L+n)" if order else "L"
    if T < L or T - L + 1 < m * L:
        cols = max(T - L + 1, 0)
        raise ValueError(
            f"u_data has {T} samples, too short for persistency of excitation of order {label}: "
            f"its depth-{L} Hankel matrix has {cols} columns, so its rank is at most {cols}, "
            f"needed m·{sym} = {m * L}; use at least T = (m+1)·{sym} - 1 = {need_T} samples"
        )
    H = hankel(u, L)
    if gram_full_rank(H):
        return m * L
    s = np.linalg.svd(H, compute_uv=False)
    tol = max(H.shape) * np.finfo(float).eps * (s[0] if s.size else 0.0)
    rank = int(np.sum(s > tol))
    if rank < m * L:
        raise ValueError(
            f"u_data is not persistently exciting of order {label}: rank of the input Hankel "
            f"matrix is {rank}, needed m·{sym} = {m * L}; use a richer excitation and at least "
            f"T = (m+1)·{sym} - 1 = {need_T} samples (got T = {T})"
        )
    return rank


def clearly_full_rank(X: np.ndarray, rtol: float, R: np.ndarray | None = None) -> bool:
    """Whether the wide ``X`` has full row rank by a wide margin: every singular value above
    ``rtol·s_max`` for sure.

    From the triangular factor ``R`` of ``Xᵀ = Q R`` (computed unless given) and LAPACK's
    estimate of its 1-norm condition number (``trcon``, ``O(k²)``), whose reciprocal must
    exceed ``1e3·k·rtol`` (``cond₂ <= k·cond₁``, and a factor 1e3 for the estimate): a
    cheap test before an SVD, which is needed only when it fails.

    Parameters
    ----------
    X : ndarray, shape (k, c)
        The matrix.
    rtol : float
        The rank's relative cut on the singular values.
    R : ndarray, shape (k, k), optional
        The factor, when already known.

    Returns
    -------
    bool
        False also for ``k > c`` or ``k = 0``.

    Examples
    --------
    >>> import numpy as np
    >>> clearly_full_rank(np.random.default_rng(0).normal(size=(3, 9)), 1e-10)
    True
    >>> clearly_full_rank(np.ones((3, 9)), 1e-10)
    False
    """
    import scipy.linalg
    from scipy.linalg.lapack import dtrcon

    k, c = X.shape
    if k == 0 or k > c:
        return False
    if R is None:
        R = scipy.linalg.qr(np.asarray(X, float).T, mode="r", check_finite=False)[0][:k]
    if not np.all(np.isfinite(R)) or np.any(np.diag(R) == 0.0):
        return False
    rcond, info = dtrcon(np.asfortranarray(R), norm="1", uplo="U", diag="N")
    return info == 0 and rcond > 1e3 * k * rtol


def gram_full_rank(H: np.ndarray) -> bool:
    """Whether ``H`` (wide) has full row rank by a margin no rounding can cross.

    The Cholesky factor of ``H Hᵀ`` exists and LAPACK's estimate of its reciprocal
    condition (``pocon``) exceeds 1e-10, i.e. ``cond(H) <~ 1e5``, far from the
    persistency check's cut (``~1e13``): a Gram product and a small factorization instead
    of an SVD of ``H``. False says nothing (the caller then runs the SVD).

    Parameters
    ----------
    H : ndarray, shape (k, c)
        The matrix.

    Returns
    -------
    bool
        False also for ``k > c`` or ``k = 0``.

    Examples
    --------
    >>> import numpy as np
    >>> gram_full_rank(np.random.default_rng(0).normal(size=(3, 9)))
    True
    >>> gram_full_rank(np.ones((3, 9)))
    False
    """
    from scipy.linalg.lapack import dpocon

    k, c = H.shape
    if k == 0 or k > c:
        return False
    G = H @ H.T
    try:
        U = np.linalg.cholesky(G).T
    except np.linalg.LinAlgError:
        return False
    rcond, info = dpocon(np.asfortranarray(U), np.abs(G).sum(axis=0).max())
    return info == 0 and rcond > 1e-10
