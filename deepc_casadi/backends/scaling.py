"""Diagonal equilibration of a QP computed once, applied to its sub-problems.

The row screening (:mod:`.screening`) solves a working set of rows and variables of the same
QP every step. Ruiz equilibration of the whole QP's KKT matrix, computed when its matrices
change, is restricted to each working set (the scaled rows and columns of a sub-problem are
its rows and columns of the scaled QP), and the cost is scaled per working set. The solver
then runs without its own equilibration, which it would otherwise compute for every set.

Scaling is an exact change of variables ``x = D x̃``, rows ``E C``, equalities ``e A`` and
cost ``c (½xᵀPx + qᵀx)``; answers are mapped back (:meth:`Equilibration.unscale`) and then
judged on the original QP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import BackendResult

__all__ = ["Equilibration"]

#: Ruiz passes (each one halves the log-spread of the KKT matrix's row and column norms)
RUIZ_PASSES = 15
#: cost scales kept within [1 / COST_CLAMP, COST_CLAMP]
COST_CLAMP = 1e6


def _inv_sqrt_norms(M: np.ndarray, axis: int) -> np.ndarray:
    """``1 / sqrt(max |M|)`` along ``axis``; 1 where the line is zero."""
    if M.size == 0:
        return np.ones(M.shape[1 - axis])
    m = np.abs(M).max(axis=axis)
    return 1.0 / np.sqrt(np.where(m > 0.0, m, 1.0))


@dataclass
class Equilibration:
    """Ruiz scaling of ``min ½xᵀPx + qᵀx, Ax = b, l <= Cx <= u`` (the matrices only).

    Attributes
    ----------
    D : ndarray, shape (n,)
        Variable scaling, ``x = D x̃``.
    e : ndarray, shape (n_eq,)
        Equality-row scaling.
    E : ndarray, shape (n_in,)
        Inequality-row scaling.
    p_max : float
        Largest ``|D P D|`` entry (the cost scale's Hessian part).
    """

    D: np.ndarray
    e: np.ndarray
    E: np.ndarray
    p_max: float

    @classmethod
    def of(cls, P: np.ndarray, A: np.ndarray, C: np.ndarray) -> Equilibration:
        """Ruiz equilibration of the KKT matrix ``[[P, Aᵀ, Cᵀ], [A, 0, 0], [C, 0, 0]]``.

        Parameters
        ----------
        P : ndarray, shape (n, n)
            Dense Hessian.
        A : ndarray, shape (n_eq, n)
            Dense equality matrix.
        C : ndarray, shape (n_in, n)
            Dense inequality matrix.

        Returns
        -------
        Equilibration
        """
        P, A, C = (np.asarray(M, dtype=float) for M in (P, A, C))
        n = P.shape[0]
        D, e, E = np.ones(n), np.ones(A.shape[0]), np.ones(C.shape[0])
        Ps, As, Cs = P.copy(), A.copy(), C.copy()
        for _ in range(RUIZ_PASSES):
            col = np.maximum(np.abs(Ps).max(axis=0, initial=0.0), 0.0)
            if As.size:
                col = np.maximum(col, np.abs(As).max(axis=0))
            if Cs.size:
                col = np.maximum(col, np.abs(Cs).max(axis=0))
            d = 1.0 / np.sqrt(np.where(col > 0.0, col, 1.0))
            de, dE = _inv_sqrt_norms(As.T, 0), _inv_sqrt_norms(Cs.T, 0)
            Ps *= d[:, None] * d[None, :]
            As *= de[:, None] * d[None, :]
            Cs *= dE[:, None] * d[None, :]
            D, e, E = D * d, e * de, E * dE
        return cls(D, e, E, float(np.abs(Ps).max(initial=0.0)))

    def cost_scale(self, q: np.ndarray, cols: np.ndarray) -> float:
        """``1 / max(|D P D|, |D q|)`` of a working set (columns ``cols``), clamped.

        Parameters
        ----------
        q : ndarray
            The working set's linear cost.
        cols : ndarray of int
            Its variables (indices into the whole QP's).

        Returns
        -------
        float
        """
        top = max(self.p_max, float(np.abs(self.D[cols] * q).max(initial=0.0)))
        if not np.isfinite(top) or top <= 0.0:
            return 1.0
        return float(np.clip(1.0 / top, 1.0 / COST_CLAMP, COST_CLAMP))

    def scale(self, cols, rows, c, P, q, A, b, C, l, u, warm):
        """The working set ``(P, q, A, b, C, l, u)`` on variables ``cols`` and rows ``rows``
        scaled, and its warm start ``(x, y, w)`` (or None) mapped.

        Returns
        -------
        tuple
            ``(P, q, A, b, C, l, u, warm)`` of the scaled working set.
        """
        D, E, e = self.D[cols], self.E[rows], self.e
        Ps = (c * D)[:, None] * P * D[None, :]
        As = e[:, None] * A * D[None, :]
        Cs = E[:, None] * C * D[None, :]
        if warm is not None:
            x, y, w = warm
            warm = (x / D, c * y / e, c * w / E)
        return Ps, c * D * q, As, e * b, Cs, E * l, E * u, warm

    def unscale(self, cols, rows, c, res: BackendResult) -> BackendResult:
        """A scaled working set's answer ``res`` in the original variables (in place).

        Parameters
        ----------
        cols, rows : ndarray of int
            The working set's variables and rows.
        c : float
            Its cost scale.
        res : BackendResult
            The solver's answer on the scaled working set.

        Returns
        -------
        BackendResult
            ``res``, its ``x``, ``y`` and ``w`` mapped back.
        """
        res.x = self.D[cols] * res.x
        res.y = self.e * res.y / c
        res.w = self.E[rows] * res.w / c
        return res
