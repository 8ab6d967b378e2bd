"""Active-set polishing of an approximate QP solution.

First-order solvers stop at residuals of 1e-9..1e-5, which on the ℓ1 dual and on ℓ1 slacks
with λ_y = 1e4 still moves the cost by up to 1 % (CASADI-NOTES). Given the active set read from
the multipliers, the exact solution solves one linear KKT system; it is accepted only when it
is primal feasible and its multipliers have the right signs, otherwise the solver's answer is
kept (and judged by the checks as it is).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

__all__ = ["polish"]

DEBUG = False


def _fail(reason: str) -> None:
    if DEBUG:
        print("polish rejected:", reason)
    return None


def polish(
    P: np.ndarray,
    q: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    C: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    x: np.ndarray,
    w: np.ndarray,
    tol: float = 1e-9,
    unit_rows: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Exact solution on the active set of ``(x, w)``, or None when it does not verify.

    Problem: ``min ½xᵀPx + qᵀx  s.t.  Ax = b,  lo <= Cx <= hi`` (dense arrays); ``w`` are the
    row multipliers of the approximate solution (upper side positive). Returns ``(x, y, w)``.
    ``unit_rows = (rows, cols, coefs)`` lists rows of ``C`` that bound one variable
    (``C[row] = coef·e_col``): active ones are set exactly on their bound, so that e.g. an
    ℓ1 slack at zero is exactly zero and not 1e-13 (which λ_y = 1e4 would turn into cost).
    """
    n = P.shape[0]
    wmax = max(np.abs(w).max(initial=0.0), 1e-300)
    up = (w > 1e-9 * wmax) & np.isfinite(hi)
    dn = (w < -1e-9 * wmax) & np.isfinite(lo)
    Cu, Cd = C[up], C[dn]
    E = np.vstack([A, Cu, Cd])
    rhs_e = np.concatenate([b, hi[up], lo[dn]])
    k = E.shape[0]
    K = np.zeros((n + k, n + k))
    K[:n, :n] = P
    K[:n, n:] = E.T
    K[n:, :n] = E
    rhs = np.concatenate([-q, rhs_e])
    # regularized factorization + iterative refinement on the exact system (OSQP's polish)
    scale = max(np.abs(K).max(initial=0.0), 1.0)
    delta = 1e-11 * scale
    Kreg = K.copy()
    Kreg[:n, :n] += delta * np.eye(n)
    Kreg[n:, n:] -= delta * np.eye(k)
    try:
        lu = sla.lu_factor(Kreg, check_finite=False)
    except (ValueError, sla.LinAlgError):
        return None
    sol = sla.lu_solve(lu, rhs, check_finite=False)
    for _ in range(5):
        res = rhs - K @ sol
        if np.abs(res).max() <= 1e-14 * (1.0 + np.abs(rhs).max()):
            break
        sol = sol + sla.lu_solve(lu, res, check_finite=False)
    if not np.all(np.isfinite(sol)):
        return _fail("non-finite KKT solution")
    xp = sol[:n]
    lam = sol[n:]
    if unit_rows is not None:
        rows, cols, coefs = unit_rows
        at_hi, at_lo = up[rows], dn[rows]
        xp[cols[at_hi]] = hi[rows[at_hi]] / coefs[at_hi]
        xp[cols[at_lo]] = lo[rows[at_lo]] / coefs[at_lo]
    y = lam[: A.shape[0]]
    lu_, ld_ = lam[A.shape[0] : A.shape[0] + Cu.shape[0]], lam[A.shape[0] + Cu.shape[0] :]
    wp = np.zeros(C.shape[0])
    wp[up] = lu_
    wp[dn] = ld_
    # verification: stationarity, primal feasibility, multiplier signs
    grad = P @ xp + q
    stat = grad + A.T @ y + C.T @ wp
    gscale = 1.0 + np.abs(grad).max(initial=0.0) + np.abs(q).max(initial=0.0)
    if np.abs(stat).max(initial=0.0) > tol * gscale:
        return _fail(f"stationarity {np.abs(stat).max():.2e}")
    Cx = C @ xp
    bscale = 1.0 + max(
        np.abs(np.where(np.isfinite(hi), hi, 0)).max(initial=0.0),
        np.abs(np.where(np.isfinite(lo), lo, 0)).max(initial=0.0),
        np.abs(b).max(initial=0.0),
    )
    if A.shape[0] and np.abs(A @ xp - b).max() > tol * bscale:
        return _fail("equality residual")
    if np.any(Cx > hi + tol * bscale) or np.any(Cx < lo - tol * bscale):
        return _fail(f"row violation {max(np.max(Cx - hi), np.max(lo - Cx)):.2e}")
    if np.any(lu_ < -tol * wmax) or np.any(ld_ > tol * wmax):
        return _fail("multiplier sign")
    return xp, y, wp
