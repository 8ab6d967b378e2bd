"""A crossover for the row screening's working sets: a loose solve, then active-set steps.

As interior-point LP/QP codes do, a working set is first solved to a loose tolerance; the
active set read from that answer (rows whose multiplier exceeds their slack) gives a KKT
system, and up to ``steps`` corrections follow, each moving at most one row out (the most
wrong-signed multiplier) and one in (the most violated row). A point is accepted only when
it verifies (:class:`~deepc_casadi.polish.ActiveSetPolisher`: primal feasible, multipliers
of the right signs: the exact optimum of the set); otherwise the set is solved as before,
to the full tolerance. Moving all changes at once (plain primal-dual active-set steps)
settled fewer sets: the ℓ1 dual is LP-like and those steps cycle (docs/performance.md).

The crossover pays on some duals and not on others, so it is adaptive: after
``max_misses`` sets in a row that it did not settle it is tried only every
``retry_every``-th set.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..polish import ActiveSetPolisher, _relative_excess
from .base import BIG, BackendResult

__all__ = ["Crossover"]


@dataclass
class Crossover:
    """Settings and state of the working sets' crossover.

    Attributes
    ----------
    eps_abs : float
        Tolerance of the loose solve.
    steps : int
        Active-set corrections at most after the loose solve's own active set.
    max_misses : int
        Sets in a row not settled after which the crossover is only tried every
        ``retry_every``-th set.
    retry_every : int
        See ``max_misses``.
    misses : int
        State: sets in a row the crossover did not settle.
    seen : int
        State: sets seen (:meth:`wanted` calls).
    """

    eps_abs: float = 1e-2
    steps: int = 8
    max_misses: int = 2
    retry_every: int = 10
    misses: int = field(default=0, repr=False)
    seen: int = field(default=0, repr=False)

    def wanted(self) -> bool:
        """Whether to try the crossover on the next set (counts the set).

        Returns
        -------
        bool
            True while fewer than ``max_misses`` sets in a row were missed, and on every
            ``retry_every``-th set.
        """
        self.seen += 1
        return self.misses < self.max_misses or self.seen % self.retry_every == 0

    def solve(self, be, qp, warm) -> BackendResult | None:
        """The set ``qp = (P, q, A, b, C, l, u)`` solved by the crossover with backend ``be``
        (one that has ``set_tolerance``); None when it did not settle (``be`` is left at
        its own tolerance).

        Parameters
        ----------
        be : QPBackend
            The set's backend.
        qp : tuple
            Dense ``(P, q, A, b, C, l, u)`` of the set.
        warm : tuple or None
            Warm start ``(x, y, w)``.

        Returns
        -------
        BackendResult or None
        """
        tight = be.set_tolerance(self.eps_abs)
        try:
            res = be.setup_and_solve(*qp, warm)
        finally:
            be.set_tolerance(tight)
        out = None
        if np.isfinite(res.x).all() and np.isfinite(res.w).all():
            out = settle(qp, res.x, res.w, self.steps)
        if out is None:
            self.misses += 1
            return None
        self.misses = 0
        return BackendResult(*out, True, "crossover", res.iterations)


def settle(qp, x, w, steps: int):
    """The verified optimum ``(x, y, w)`` of ``qp`` reached from the active set of
    ``(x, w)`` (multiplier > slack) in up to ``steps`` corrections; None otherwise.

    Parameters
    ----------
    qp : tuple
        Dense ``(P, q, A, b, C, l, u)``; bounds of magnitude ``>= 1e20`` mean none.
    x, w : ndarray
        An approximate solution and its row multipliers (upper side positive).
    steps : int
        Corrections at most.

    Returns
    -------
    tuple of ndarray or None
    """
    P, q, A, b, C, l, u = qp
    lo, hi = np.where(l <= -BIG, -np.inf, l), np.where(u >= BIG, np.inf, u)
    pol = ActiveSetPolisher(A, C)
    up, dn = pol.complementarity_sets(x, w, lo, hi)
    steps = steps if lo.size else 0  # no row to move
    for k in range(steps + 1):
        out = pol._solve(P, q, b, lo, hi, 0, (up, dn))
        if out is not None or pol.last_point is None or k == steps:
            return out
        if not correct(pol, C, lo, hi, up, dn, one=True):
            return None  # a KKT point that failed on its residuals: no step to take
    return None


def correct(pol, C, lo, hi, up, dn, one: bool = True) -> bool:
    """One active-set correction of ``(up, dn)`` in place from the polisher's last KKT point:
    rows with wrong-signed multipliers leave, violated rows join (the worst one of each
    with ``one``, else all); False when there is nothing to move.

    Parameters
    ----------
    pol : ActiveSetPolisher
        Its ``last_point`` is the KKT point of ``(up, dn)``.
    C, lo, hi : ndarray
        Rows and their bounds (``±inf``: none).
    up, dn : ndarray of bool
        The active set (upper, lower side), changed in place.
    one : bool
        One row out and one in per correction instead of every one.

    Returns
    -------
    bool
    """
    xk, _, wk = pol.last_point
    over, under = _relative_excess(C @ xk, lo, hi)
    wmax = max(np.abs(wk).max(initial=0.0), 1e-300)
    wrong = np.where(up, -wk, 0.0) + np.where(dn, wk, 0.0)
    viol = np.where(up | dn, -np.inf, np.maximum(over, under))
    out_rows = np.flatnonzero(wrong > 1e-9 * wmax)
    in_rows = np.flatnonzero(viol > pol.tol)
    if one:
        out_rows = out_rows[np.argsort(-wrong[out_rows])][:1]
        in_rows = in_rows[np.argsort(-viol[in_rows])][:1]
    if not (out_rows.size or in_rows.size):
        return False
    up[out_rows], dn[out_rows] = False, False
    up[in_rows[over[in_rows] >= under[in_rows]]] = True
    dn[in_rows[over[in_rows] < under[in_rows]]] = True
    return True
