"""KKT solves of an active set a few rows away from one already factored.

The KKT matrix of an active set ``S`` is ``K = [[P, Eᵀ], [E, 0]]`` with ``E`` the equality
rows, then the rows of ``S`` active at their upper bound, then those at their lower bound
(:class:`~deepc_casadi.polish.ActiveSetPolisher`). When a new set ``S'`` keeps most rows of a
factored ``S``, its system is that of ``S`` bordered by ``k`` columns: one ``[cᵢᵀ; 0]`` per
row that joined (its multiplier a new unknown, its equation a new row) and one unit column
``e_pos`` per row that left (its equation relaxed by a free unknown, its multiplier held at
0 by the new row). The bordered system

    [K  B] [z]   [r]
    [Bᵀ 0] [μ] = [s]

is solved with ``K``'s factorization and the ``k x k`` Schur complement ``S = Bᵀ K⁻¹ B``:
``k + 1`` solves with ``K``'s LU per factorization instead of a new LU of ``K'``. In a closed
loop the active sets of consecutive steps often differ by a few rows out of hundreds.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgetrf, dgetrs

__all__ = ["BorderedLU", "positions"]


def positions(up: np.ndarray, dn: np.ndarray, first: int) -> tuple[np.ndarray, np.ndarray]:
    """KKT positions of the rows of ``C`` active at their upper / lower bound (``-1`` where
    inactive): upper rows from ``first`` on in row order, then the lower rows.

    Parameters
    ----------
    up, dn : ndarray of bool
        Row masks of the active set.
    first : int
        Position of the first active row (``n + n_eq``).

    Returns
    -------
    pos_up, pos_dn : ndarray of int
    """
    n_up = int(np.count_nonzero(up))
    pos_up = np.where(up, first + np.cumsum(up) - 1, -1)
    pos_dn = np.where(dn, first + n_up + np.cumsum(dn) - 1, -1)
    return pos_up, pos_dn


class BorderedLU:
    """Solves with the KKT matrix of ``(up, dn)`` from the factorization of a nearby set.

    Parameters
    ----------
    base : object
        Factorization of the base set's KKT matrix, with ``solve(rhs)`` for one right-hand
        side or several (columns), exact (not regularized).
    base_sets : tuple of ndarray
        The base set's ``(up, dn)`` row masks.
    up, dn : ndarray of bool
        The new set's row masks.
    C : ndarray, shape (n_in, n)
        Constraint rows.
    n, n_eq : int
        Numbers of variables and equalities.

    Raises
    ------
    numpy.linalg.LinAlgError
        If the Schur complement is singular (the new KKT matrix is, or the base's
        factorization cannot tell): factor the new matrix instead.
    """

    #: the unit-row variables are not set exactly by a solve (the polisher sets them)
    sets_unit_rows = False
    #: not a base for further bordering (its solves are not one LU's)
    sets = None

    def __init__(self, base, base_sets, up, dn, C: np.ndarray, n: int, n_eq: int) -> None:
        up0, dn0 = base_sets
        nf = n + n_eq
        p0_up, p0_dn = positions(up0, dn0, nf)
        p1_up, p1_dn = positions(up, dn, nf)
        keep_up, keep_dn = up & up0, dn & dn0
        self.kept0 = np.concatenate([p0_up[keep_up], p0_dn[keep_dn]])
        self.kept1 = np.concatenate([p1_up[keep_up], p1_dn[keep_dn]])
        self.freed = np.concatenate([p0_up[up0 & ~up], p0_dn[dn0 & ~dn]])
        add_up, add_dn = up & ~up0, dn & ~dn0
        self.added1 = np.concatenate([p1_up[add_up], p1_dn[add_dn]])
        self.E_add = np.vstack([C[add_up], C[add_dn]])
        self.base, self.nf, self.n = base, nf, n
        self.d0 = nf + int(np.count_nonzero(up0) + np.count_nonzero(dn0))
        self.d1 = nf + int(np.count_nonzero(up) + np.count_nonzero(dn))
        k_free, k = self.freed.size, self.freed.size + self.added1.size
        B = np.zeros((self.d0, k))
        B[self.freed, np.arange(k_free)] = 1.0
        B[:n, k_free:] = self.E_add.T
        self.Y = Y = base.solve(B)
        S = np.vstack([Y[self.freed], self.E_add.dot(Y[:n])])
        lu, piv, info = dgetrf(S)
        # against the scale of the products Bᵢᵀ K⁻¹ Bᵢ could have (a row joining that a kept
        # row spans gives a Schur complement of round-off, not a small pivot)
        scale = np.max(np.linalg.norm(B, axis=0) * np.linalg.norm(Y, axis=0), initial=0.0)
        if info != 0 or not np.abs(np.diag(lu)).min(initial=np.inf) > 1e-12 * scale:
            raise np.linalg.LinAlgError("singular Schur complement of the bordered KKT matrix")
        self.lu, self.piv = lu, piv

    @property
    def moved(self) -> int:
        """Rows that joined or left the base set."""
        return int(self.freed.size + self.added1.size)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """The new KKT matrix's solution of ``rhs``.

        Parameters
        ----------
        rhs : ndarray, shape (d,) or (d, k)
            One right-hand side or several (columns), in the new set's positions.

        Returns
        -------
        ndarray
            The solution, of ``rhs``'s shape.
        """
        nf, n = self.nf, self.n
        r = np.zeros((self.d0,) + rhs.shape[1:])
        r[:nf] = rhs[:nf]
        r[self.kept0] = rhs[self.kept1]
        z0 = self.base.solve(r)
        t = np.concatenate([z0[self.freed], self.E_add.dot(z0[:n]) - rhs[self.added1]])
        mu = dgetrs(self.lu, self.piv, t)[0]
        z = z0 - self.Y.dot(mu)
        out = np.empty((self.d1,) + rhs.shape[1:])
        out[:nf] = z[:nf]
        out[self.kept1] = z[self.kept0]
        out[self.added1] = mu[self.freed.size :]
        return out
