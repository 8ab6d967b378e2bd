"""The active set of a tiny window from its linear-programming limit (``reg_g = "l1"``).

A window ``α·w`` with ``α`` far below the data's scale (a plant at rest on its reference,
``y_ini ~ 1e-12 … 1e-5``) costs ``α²·tracking + α·(λ_g‖g‖₁ + λ_y‖σ‖₁)``: the ℓ1 terms
dominate and the solvers' absolute tolerances (1e-9) are of the window's own size, so the
ℓ1 dual is answered by a ν at which no ``|Mᵀν| <= λ_g`` row is active (``g = 0``, all of
``y_ini`` put into ``σ``, 10²–10⁴ times the optimum). The limit problem
``min λ_g‖g‖₁ + λ_y‖σ‖₁, Up g = u_ini, Yp g - σ = y_ini`` is positively homogeneous, so it is
solved at unit scale (the window divided by ``α``, HiGHS); its support is a guess of the
QP's active set, which the active-set polish turns into the exact KKT point of the full QP
(tracking, bounds and all) and the checks certify or refuse like any other answer.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TINY_WINDOW", "window_scale", "l1_limit"]

#: largest window entry, relative to its channel's data scale, that counts as tiny
TINY_WINDOW = 1e-3


def window_scale(params: np.ndarray, sl: dict, u_sc: np.ndarray, y_sc: np.ndarray) -> float:
    """``max |entry| / channel scale`` over ``u_ini``, ``y_ini``, ``y_ref`` and ``u_ref``.

    Parameters
    ----------
    params : ndarray
        The step's parameter vector; ``sl`` its slices.
    sl : dict
        ``ProblemSpec.param_slices()``.
    u_sc, y_sc : ndarray
        Per-channel data scales (``max|data|`` of each input and output).

    Returns
    -------
    float
    """
    m, p = u_sc.size, y_sc.size
    parts = (("u_ini", u_sc, m), ("y_ini", y_sc, p), ("y_ref", y_sc, p), ("u_ref", u_sc, m))
    return max(
        float(np.abs(params[sl[k]].reshape(-1, n) / sc).max(initial=0.0)) for k, sc, n in parts
    )


def l1_limit(spec, u_ini, y_ini, lam_g: float, lam_y: float):
    """The ℓ1 limit of a window (module docstring), or None when HiGHS fails.

    The sides returned mark the support of ``g`` and ``σ`` and also the entries at zero
    whose dual constraint is tight (``|(Mᵀy)_i| = λ_g``, ``|y_i| = λ_y``): the limit is
    degenerate (fewer nonzeros than equality rows), its dual is then not fixed by the support
    alone, and the tight rows are what pin it in the active-set solve.

    Parameters
    ----------
    spec : ProblemSpec
        The problem (``reg_g = "l1"``); with ``reg_y = "l2"`` the slack is free in the limit.
    u_ini, y_ini : ndarray
        The window, time-major.
    lam_g, lam_y : float
        The weights.

    Returns
    -------
    g, sigma : ndarray
        The limit's point (at the window's scale).
    g_side, sigma_side : ndarray
        ``±1`` on the entries taken as active with that sign (``-1``: ``g_i < 0``), 0 else.
    None
        When HiGHS does not solve the limit.
    """
    from scipy.optimize import linprog  # only on a failed step

    Nc, ku, ks = spec.Up.shape[1], spec.Up.shape[0], spec.Yp.shape[0]
    rhs = np.concatenate([u_ini, y_ini])
    alpha = float(np.abs(rhs).max(initial=0.0))
    if not alpha > 0.0:
        return None  # the window is 0: no direction to scale to
    w_s = lam_y if spec.reg_y == "l1" else 0.0
    c = np.concatenate([np.full(2 * Nc, lam_g), np.full(2 * ks, w_s)])
    I, Z = np.eye(ks), np.zeros((ku, 2 * ks))
    A = np.block([[spec.Up, -spec.Up, Z], [spec.Yp, -spec.Yp, -I, I]])
    out = linprog(c, A_eq=A, b_eq=rhs / alpha, bounds=(0.0, None), method="highs")
    if out.status != 0:
        return None
    x = out.x * alpha
    g, sigma = x[:Nc] - x[Nc : 2 * Nc], x[2 * Nc : 2 * Nc + ks] - x[2 * Nc + ks :]
    y = np.asarray(out.eqlin.marginals)  # the limit's dual: |[Up; Yp]ᵀy| <= λ_g
    r = np.vstack([spec.Up, spec.Yp]).T @ y
    g_side = _side(g, r, lam_g)
    sigma_side = _side(sigma, y[ku:], lam_y) if spec.reg_y == "l1" else np.zeros(ks)
    return g, sigma, g_side, sigma_side


def _side(v: np.ndarray, dual: np.ndarray, lam: float) -> np.ndarray:
    """``sign(v)`` on the support of ``v``; on its zeros ``sign(dual)`` where ``|dual| = λ``
    (HiGHS' dual has the sign of ``v`` on the support)."""
    cut = 1e-9 * max(np.abs(v).max(initial=0.0), 1e-300)
    side = np.where(np.abs(v) > cut, np.sign(v), 0.0)
    tight = (side == 0.0) & (np.abs(dual) >= lam * (1.0 - 1e-7))
    side[tight] = np.sign(dual[tight])
    return side
