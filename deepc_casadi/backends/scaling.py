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

__all__ = ["Equilibration", "SetScaling"]

#: Ruiz passes (each one halves the log-spread of the KKT matrix's row and column norms)
RUIZ_PASSES = 15
#: cost scales kept within [1 / COST_CLAMP, COST_CLAMP]
COST_CLAMP = 1e6
#: a set's cost is scaled only when its scale is at least this factor away from 1: a large
#: one saves proxsuite iterations, a mild one costs them (docs/performance.md)
COST_SCALE_FROM = 8.0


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
            col = np.abs(Ps).max(axis=0, initial=0.0)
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

    def for_set(self, cols, rows, q) -> SetScaling:
        """The scaling of the working set on variables ``cols`` and rows ``rows``: this
        equilibration restricted to it and a cost scale ``1 / max(|D P D|, |D q|)`` (the
        whole Hessian's largest entry, the set's cost; clamped), or 1 when that is within a
        factor :data:`COST_SCALE_FROM` of 1. Further Ruiz passes on the set itself cost more
        than they saved (docs/performance.md).

        Parameters
        ----------
        cols, rows : ndarray of int
            The set's variables and inequality rows (indices into the whole QP's).
        q : ndarray
            The set's linear cost (unscaled).

        Returns
        -------
        SetScaling
        """
        D, e, E = self.D[cols], self.e, self.E[rows]
        top = max(self.p_max, float(np.abs(D * q).max(initial=0.0)))
        c = 1.0 if not (np.isfinite(top) and top > 0.0) else 1.0 / top
        if 1.0 / COST_SCALE_FROM < c < COST_SCALE_FROM:
            c = 1.0
        return SetScaling(D, e, E, float(np.clip(c, 1.0 / COST_CLAMP, COST_CLAMP)))


@dataclass
class SetScaling:
    """The scaling of one working set: ``x = D x̃``, rows ``E C``, equalities ``e A``, cost
    ``c``.

    Attributes
    ----------
    D, e, E : ndarray
        Variable, equality-row and inequality-row scalings.
    c : float
        Cost scale.
    """

    D: np.ndarray
    e: np.ndarray
    E: np.ndarray
    c: float

    def scale(self, P, q, A, b, C, l, u, warm):
        """The set's QP scaled, and its warm start ``(x, y, w)`` (or None) mapped.

        Parameters
        ----------
        P, q, A, b, C, l, u : ndarray
            The set's dense QP ``min ½xᵀPx + qᵀx, Ax = b, l <= Cx <= u``.
        warm : tuple of ndarray or None
            Its warm start ``(x, y, w)``.

        Returns
        -------
        tuple
            ``(P, q, A, b, C, l, u, warm)`` of the scaled set.
        """
        D, E, e, c = self.D, self.E, self.e, self.c
        Ps = (c * D)[:, None] * P * D[None, :]
        As = e[:, None] * A * D[None, :]
        Cs = E[:, None] * C * D[None, :]
        if warm is not None:
            x, y, w = warm
            warm = (x / D, c * y / e, c * w / E)
        return Ps, c * D * q, As, e * b, Cs, E * l, E * u, warm

    def unscale(self, res: BackendResult) -> BackendResult:
        """The scaled set's answer ``res`` in the original variables (in place).

        Parameters
        ----------
        res : BackendResult
            The solver's answer on the scaled set.

        Returns
        -------
        BackendResult
            ``res``, its ``x``, ``y`` and ``w`` mapped back.
        """
        res.x = self.D * res.x
        res.y = self.e * res.y / self.c
        res.w = self.E * res.w / self.c
        return res
