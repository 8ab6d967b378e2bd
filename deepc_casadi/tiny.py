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
TINY_WINDOW = 1e-5


def window_scale(params: np.ndarray, sl: dict, u_sc: np.ndarray, y_sc: np.ndarray) -> float:
    """``max |entry| / channel scale`` over the past window ``u_ini``, ``y_ini``.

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
    parts = (("u_ini", u_sc, m), ("y_ini", y_sc, p))
    return max(
        float(np.abs(params[sl[k]].reshape(-1, n) / sc).max(initial=0.0)) for k, sc, n in parts
    )


def l1_limit(spec, params: np.ndarray, sl: dict):
    """The ℓ1 limit of a window (module docstring), or None when it is unbounded or HiGHS
    fails.

    The limit keeps the tracking cost's gradient at ``g = 0`` (``-2 Yfᵀ Q y_ref - 2 Ufᵀ R
    u_ref``, linear, so the limit stays homogeneous in the window): a small past window with
    a reference far away (a plant at rest told to move) has a small ``g`` too. The sides
    returned mark the support of ``g`` and ``σ`` and also the entries at zero whose reduced
    cost is 0: the limit is degenerate (fewer nonzeros than equality rows), its dual is then
    not fixed by the support alone, and those tight rows pin it in the active-set solve.

    Parameters
    ----------
    spec : ProblemSpec
        The problem (``reg_g = "l1"``); with ``reg_y = "l2"`` the slack is free in the limit.
    params : ndarray
        The step's parameter vector (window, references, weights); ``sl`` its slices.
    sl : dict
        ``ProblemSpec.param_slices()``.

    Returns
    -------
    g : ndarray
        The limit's ``g`` (at the window's scale).
    g_side, sigma_side : ndarray
        ``±1`` on the entries taken as active with that sign (``-1``: ``g_i < 0``), 0 else.
    None
        When the limit is unbounded or HiGHS does not solve it.
    """
    from scipy.optimize import linprog  # only on a failed step

    lam_g, lam_y = float(params[sl["lambda_g"]][0]), float(params[sl["lambda_y"]][0])
    Nc, ku, ks = spec.Up.shape[1], spec.Up.shape[0], spec.Yp.shape[0]
    rhs = np.concatenate([params[sl["u_ini"]], params[sl["y_ini"]]])
    alpha = float(np.abs(rhs).max(initial=0.0))
    if not alpha > 0.0:
        return None  # a zero past window: no direction to scale to
    N = spec.N
    Qb, Rb = np.kron(np.eye(N), spec.Q), np.kron(np.eye(N), spec.R)
    d = -2.0 * (spec.Yf.T @ (Qb @ params[sl["y_ref"]]) + spec.Uf.T @ (Rb @ params[sl["u_ref"]]))
    w_s = lam_y if spec.reg_y == "l1" else 0.0
    c = np.concatenate([lam_g + d, lam_g - d, np.full(2 * ks, w_s)])
    I, Z = np.eye(ks), np.zeros((ku, 2 * ks))
    A = np.block([[spec.Up, -spec.Up, Z], [spec.Yp, -spec.Yp, -I, I]])
    out = linprog(c, A_eq=A, b_eq=rhs / alpha, bounds=(0.0, None), method="highs")
    if out.status != 0:
        return None  # unbounded: the reference pulls harder than λ_g, curvature matters
    x, rc = out.x * alpha, np.asarray(out.lower.marginals)  # reduced costs: tight where 0
    tight = (x > 1e-9 * max(x.max(initial=0.0), 1e-300)) | (rc <= 1e-7 * (np.abs(c) + lam_g))
    side = tight[:Nc].astype(float) - tight[Nc : 2 * Nc]
    sigma_side = tight[2 * Nc : 2 * Nc + ks].astype(float) - tight[2 * Nc + ks :]
    if spec.reg_y != "l1":
        sigma_side[:] = 0.0
    return x[:Nc] - x[Nc : 2 * Nc], side, sigma_side
