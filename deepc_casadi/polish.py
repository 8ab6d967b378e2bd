"""Active-set polishing of an approximate QP solution.

First-order solvers stop at residuals of 1e-9..1e-5, which on the ℓ1 dual and on ℓ1 slacks
with λ_y = 1e4 still moves the cost by up to a few per cent (docs/performance.md, "No polish").
Given the active set read from the multipliers, the exact solution solves one linear KKT
system; it is accepted only when it is primal feasible and its multipliers have the right signs
(then it is the optimum of the convex QP), otherwise the solver's answer is kept and judged by
the checks as it is.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
import scipy.linalg as sla
from scipy.linalg.lapack import dgetrf, dgetrs

from .kkt_update import BorderedLU

__all__ = ["ActiveSetPolisher"]

#: an active set at most this fraction of its KKT size away from a factored one is solved
#: by bordering that factorization (:mod:`.kkt_update`) instead of a new LU
BORDER_MAX_MOVE = 0.125
#: ... when its KKT matrix has at least this many rows: below, a new LU costs less than the
#: bordering's gathers and extra solves (docs/performance.md, session 31)
BORDER_MIN_SIZE = 200

# the ufuncs' reductions called directly (axis=None: over every element): ndarray.max and
# np.all add a Python frame per call on the step's path
_max, _min, _all, _any, _sum = (
    np.maximum.reduce,
    np.minimum.reduce,
    np.logical_and.reduce,
    np.logical_or.reduce,
    np.add.reduce,
)


def _relative_excess(Cx: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """``(Cx - hi, lo - Cx)`` per row, each relative to ``1 + |its bound|``; a missing side
    gives -inf (``inf - finite``, divided by 1, not by inf)."""
    dh = 1.0 + np.abs(np.where(np.isfinite(hi), hi, 0.0))
    dl = 1.0 + np.abs(np.where(np.isfinite(lo), lo, 0.0))
    return (Cx - hi) / dh, (lo - Cx) / dl


# no eliminated variable: positions, rows, coefficients (empty, shared: never written)
_NOTHING = (np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros(0))


class _ReducedLU:
    """LU solves of a KKT matrix ``K`` with the variables fixed by active unit rows
    (``c·x_j = rhs``) eliminated: the LU is of the other rows and columns only, the fixed
    variables and their rows' multipliers are recovered from their own equations (exact).

    The ℓ1 dual's bound multipliers at 0 are most of its active rows: its KKT systems are
    ~2-3x smaller this way (docs/performance.md, "The zoo").
    """

    #: ``(up, dn)`` of an exact factorization that nearby sets are bordered from (the
    #: polisher sets it), None otherwise
    sets = None

    def __init__(self, K, n, ev, er, ce, Kmax) -> None:
        self.ev, self.er, self.ce = ev, er, ce
        if ev.size:
            # unit coefficients (x_j >= 0): a division by 1 changes no bit and is skipped
            self.scaled = not _all(ce == 1.0, axis=None)
            keep = np.ones(K.shape[0], dtype=bool)
            keep[ev], keep[er] = False, False
            self.R = R = np.flatnonzero(keep)
            # the blocks the solves use, cut once per factorization (row then column
            # gathers: np.ix_'s 2-d fancy index costs 3x more on these sizes)
            K_R = K[R]
            KR, self.K_Re = K_R[:, R], K_R[:, ev]
            K_e = K[ev]
            self.K_eR, self.K_ee = K_e[:, R], K_e[:, ev]
            # a zero block (the ℓ1 slacks' Hessian) adds exact zeros: its product is skipped
            if not _any(self.K_ee, axis=None):
                self.K_ee = None
        else:
            # nothing eliminated: the LU of K itself (no copy of it first)
            self.R, KR = None, K
        if not KR.shape[0]:
            # every variable fixed by its own row, no other row: nothing left to factor
            self.lu = self.piv = None
            self.regularized = False
            return
        # plain LU when the KKT matrix is regular (LICQ holds on the active set); a regularized
        # one (OSQP's polish) plus iterative refinement on the exact system otherwise. A fixed
        # regularization is not harmless: with λ = 1e2 and λ_y = 1e4 it left equality
        # residuals that refinement could not remove.
        # LAPACK's getrf directly (scipy's wrapper costs more than these small factorizations);
        # a singular K is expected (degenerate active sets) and handled just below
        lu, piv, _ = dgetrf(KR)
        #: a regularized LU solves a nearby matrix (refined against the exact one)
        self.regularized = not _min(np.abs(np.diag(lu)), axis=None, initial=np.inf) >= 1e-13 * Kmax
        if self.regularized:
            delta = 1e-11 * Kmax
            m = KR.shape[0]
            sign = np.where((self.R if ev.size else np.arange(m)) < n, 1.0, -1.0)
            Kreg = KR.copy()
            Kreg[np.arange(m), np.arange(m)] += delta * sign
            lu, piv, info = dgetrf(Kreg)
            if info != 0:
                raise sla.LinAlgError("singular regularized KKT matrix")
        self.lu, self.piv = lu, piv

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """``K⁻¹ rhs`` (one right-hand side or several, as columns)."""
        if not self.ev.size:
            return dgetrs(self.lu, self.piv, rhs)[0]
        R, ev, er = self.R, self.ev, self.er
        # ndarray.dot: the same BLAS product as @ (same bits) at half its call overhead
        ce = self.ce if rhs.ndim == 1 else self.ce[:, None]
        x_e = rhs[er] / ce if self.scaled else rhs[er]
        z = rhs[R] if self.lu is None else dgetrs(self.lu, self.piv, rhs[R] - self.K_Re.dot(x_e))[0]
        out = np.empty(rhs.shape)
        out[R], out[ev] = z, x_e
        w_e = rhs[ev] - self.K_eR.dot(z)
        if self.K_ee is not None:
            w_e -= self.K_ee.dot(x_e)
        out[er] = w_e / ce if self.scaled else w_e
        return out


class _KKTProducts:
    """Products with the KKT matrix ``[[P, Eᵀ], [E, 0]]`` of an active set (``E``: the
    equalities, then the rows active at their upper, then at their lower bound) from ``P``,
    ``A`` and ``C`` themselves, without forming it."""

    def __init__(self, P, A, C, up, dn) -> None:
        self.P, self.A, self.C, self.up, self.dn = P, A, C, up, dn
        self.n_up = int(np.count_nonzero(up))

    def dot(self, v: np.ndarray) -> np.ndarray:
        """``K v`` for one vector or several (columns)."""
        P, A, C = self.P, self.A, self.C
        n, n_eq = P.shape[0], A.shape[0]
        x, y, lam = v[:n], v[n : n + n_eq], v[n + n_eq :]
        w = np.zeros((C.shape[0],) + v.shape[1:])
        w[self.up] = lam[: self.n_up]
        w[self.dn] = lam[self.n_up :]
        top = P.dot(x) + C.T.dot(w)
        if n_eq:
            top += A.T.dot(y)
        Cx = C.dot(x)
        return np.concatenate([top, A.dot(x), Cx[self.up], Cx[self.dn]])

    __matmul__ = dot


class ActiveSetPolisher:
    """Exact KKT solve on the active set of ``min ½xᵀPx + qᵀx, Ax = b, lo <= Cx <= hi``.

    The factorization is cached per (Hessian version, active set): in a closed loop the
    active set of consecutive steps is often the same, and then a polish is two triangular
    solves.

    Parameters
    ----------
    A, C : ndarray
        Dense constraint matrices (constant).
    unit_rows : tuple of ndarray, optional
        ``(rows, cols, coefs)`` of rows of ``C`` that bound one variable
        (``C[row] = coef·e_col``): active ones are set exactly on their bound, so that an ℓ1
        slack at zero is exactly zero and not 1e-13 (which λ_y = 1e4 would turn into cost).
    tol : float
        Relative tolerance of the verification.
    cache_size : int
        Number of factorizations kept (least recently used dropped first).
    """

    def __init__(
        self, A: np.ndarray, C: np.ndarray, unit_rows=None, tol: float = 1e-9, cache_size: int = 8
    ) -> None:
        self.A, self.C = A, C
        self.unit_rows = unit_rows
        self.tol = tol
        self._cache: OrderedDict = OrderedDict()
        self._cache_size = cache_size
        self.last_reason = ""
        #: ``(x, y, w)`` of the last KKT solve that was finite, verified or not
        self.last_point = None

    def _factor(self, key, P: np.ndarray, up: np.ndarray, dn: np.ndarray):
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        n = P.shape[0]
        k = self.A.shape[0] + int(np.count_nonzero(up)) + int(np.count_nonzero(dn))
        lu = self._bordered(key[0], n, up, dn, n + k)
        if lu is not None:
            # its solves need only products with the KKT matrix: writing the dense matrix
            # cost more than the bordered factorization
            return self._keep(key, (_KKTProducts(P, self.A, self.C, up, dn), lu))
        E = np.vstack([self.A, self.C[up], self.C[dn]])
        K = np.zeros((n + k, n + k))
        K[:n, :n] = P
        K[:n, n:] = E.T
        K[n:, :n] = E
        # plain LU when the KKT matrix is regular (LICQ holds on the active set); a regularized
        # one (OSQP's polish) plus iterative refinement on the exact system otherwise. A fixed
        # regularization is not harmless: with λ = 1e2 and λ_y = 1e4 it left equality
        # residuals that refinement could not remove.
        Kmax = max(_max(np.abs(K), axis=None, initial=0.0), 1.0)
        ev, er, ce, n_act = self._eliminated(up, dn, n)
        lu = _ReducedLU(K, n, ev, er, ce, Kmax)
        # every active unit row's variable eliminated: an unrefined solve has set them all
        # exactly on their bounds already
        lu.sets_unit_rows = ev.size == n_act
        # an exact factorization the next sets a few rows away are bordered from
        lu.sets = None if lu.regularized or _any(up & dn) else (up.copy(), dn.copy())
        return self._keep(key, (K, lu))

    def _keep(self, key, entry):
        self._cache[key] = entry
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return entry

    def reset(self) -> None:
        """Drop the cached factorizations: a bordered solve depends on which nearby set was
        factored before (its last digits), and a run must not depend on earlier ones."""
        self._cache.clear()
        self.last_point = None

    def _bordered(self, version, n: int, up: np.ndarray, dn: np.ndarray, d: int):
        """The KKT solves of ``(up, dn)`` bordered from the cached exact factorization of the
        nearest set (:mod:`.kkt_update`), when one is at most ``BORDER_MAX_MOVE·d`` rows away
        and ``d >= BORDER_MIN_SIZE``; None otherwise (or when the bordered system is
        singular)."""
        if d < BORDER_MIN_SIZE:
            return None
        best, moved = None, None
        for key, (_, lu0) in self._cache.items():
            sets = lu0.sets
            if key[0] != version or sets is None or sets[0].size != up.size:
                continue
            k = int(np.count_nonzero(sets[0] ^ up) + np.count_nonzero(sets[1] ^ dn))
            if best is None or k < moved:
                best, moved = lu0, k
        if best is None or not 0 < moved <= BORDER_MAX_MOVE * d or _any(up & dn):
            return None
        try:
            return BorderedLU(best, best.sets, up, dn, self.C, n, self.A.shape[0])
        except np.linalg.LinAlgError:
            return None

    def _eliminated(self, up: np.ndarray, dn: np.ndarray, n: int):
        """Positions in the KKT matrix of the variables fixed by an active unit row and of
        those rows, the rows' coefficients (a variable with two active rows is kept), and the
        number of active unit rows."""
        if self.unit_rows is None:
            return (*_NOTHING, 0)
        rows, cols, coefs = self.unit_rows
        up_r, dn_r = up[rows], dn[rows]
        n_act = int(np.count_nonzero(up_r | dn_r))
        if not n_act:
            return (*_NOTHING, 0)
        on = up_r ^ dn_r  # a row on both sides (pinned) is kept
        # the KKT's row of each active C row: equalities first, then up, then dn rows
        pos = np.empty(up.size, dtype=int)
        n_up = int(np.count_nonzero(up))
        pos[up] = n + self.A.shape[0] + np.arange(n_up)
        pos[dn] = n + self.A.shape[0] + n_up + np.arange(int(np.count_nonzero(dn)))
        r, c, k = rows[on], cols[on], coefs[on]
        once = np.bincount(c, minlength=n)[c] == 1
        return c[once], pos[r[once]], k[once], n_act

    def __call__(self, P, q, b, lo, hi, x, w, P_version: int = 0, active=None, repair=True):
        """Polished ``(x, y, w)``, or None when it does not verify (reason in ``last_reason``).

        ``active`` is an optional ``(up, dn)`` pair of boolean row masks to use instead of the
        active set read from ``w`` (e.g. the previous step's): a verified KKT point of the
        convex QP is its optimum whichever way the active set was guessed. Without it, the
        set read from the multipliers is tried first and, when that does not verify, the
        rows whose multiplier exceeds their slack (:meth:`complementarity_sets`), unless that
        set is :meth:`degenerate`; when that fails too and ``repair`` is True, up to three
        primal-dual active-set steps (:meth:`_repair`). ``repair`` may also be a callable,
        asked before each step whether to take it (a time budget).
        """
        first = active if active is not None else self.active_sets(w, lo, hi)
        out = self._solve(P, q, b, lo, hi, P_version, first)
        if out is not None or active is not None or x is None:
            return out
        alt = self.complementarity_sets(x, w, lo, hi)
        if self.degenerate(alt, P.shape[0]):
            return None
        reason = self.last_reason
        out = self._solve(P, q, b, lo, hi, P_version, alt)
        if out is None:
            self.last_reason = f"{reason}; rows with multiplier > slack: {self.last_reason}"
            if repair:
                go = repair if callable(repair) else None
                out = self._repair(P, q, b, lo, hi, P_version, alt, go=go)
        return out

    def from_guess(
        self, P, q, b, lo, hi, P_version: int, active, steps: int = 3, max_move: float = np.inf
    ):
        """Polished ``(x, y, w)`` from a guessed active set ``(up, dn)``, with up to ``steps``
        active-set steps (:meth:`_repair`) when the guess itself does not verify; None
        otherwise (reason in ``last_reason``).

        Parameters
        ----------
        P : ndarray
            Dense Hessian.
        q, b, lo, hi : ndarray
            The QP vectors.
        P_version : int
            Tag of ``P``'s values (the factorization cache).
        active : tuple of ndarray
            ``(up, dn)`` boolean row masks.
        steps : int
            Active-set steps at most.
        max_move : float
            No step that would move more rows in or out than this fraction of the guess's
            rows (at least one row): such a set is far from the optimum's.

        Returns
        -------
        tuple of ndarray or None
        """
        out = self._solve(P, q, b, lo, hi, P_version, active)
        if out is None and steps:
            n_rows = np.count_nonzero(active[0]) + np.count_nonzero(active[1])
            limit = max(max_move * n_rows, 1.0)
            out = self._repair(P, q, b, lo, hi, P_version, active, steps=steps, max_moved=limit)
        return out

    def _repair(
        self, P, q, b, lo, hi, P_version, active, steps: int = 3, go=None, max_moved=np.inf
    ):
        """Up to ``steps`` primal-dual active-set steps from the last KKT point: rows whose
        multiplier has the wrong sign leave the set, violated rows join it (none when more
        than ``max_moved`` rows would).

        An answer stopped a little short of its optimum (a DAQP proximal-point answer with a
        stationarity residual of 3e-7, certified by the gap) can carry a row or two too many
        in its active set; both guesses then fail on a multiplier sign, and the plan kept
        was 1.9e-4 away from the unique optimum. A repaired set is accepted only when it
        verifies, like any other.
        """
        up, dn = active
        reason, taken = self.last_reason, 0
        for _ in range(steps):
            if self.last_point is None:
                break
            if go is not None and not go():
                self.last_reason = f"{reason}; active-set steps ({taken}): stopped, no time left"
                return None
            xp, _, wp = self.last_point
            over, under = (e > self.tol for e in _relative_excess(self.C @ xp, lo, hi))
            new_up = (up & (wp >= 0.0)) | (over & ~dn)
            new_dn = (dn & (wp <= 0.0)) | (under & ~up)
            moved = np.count_nonzero(new_up ^ up) + np.count_nonzero(new_dn ^ dn)
            if not moved or moved > max_moved or self.degenerate((new_up, new_dn), P.shape[0]):
                break
            up, dn = new_up, new_dn
            taken += 1
            out = self._solve(P, q, b, lo, hi, P_version, (up, dn))
            if out is not None:
                return out
        # no step taken: the reason stays that of the last guess, said once
        self.last_reason = (
            f"{reason}; active-set steps ({taken}): {self.last_reason}" if taken else reason
        )
        return None

    def degenerate(self, active, n: int) -> bool:
        """Whether an active set has more rows, equalities included, than there are variables.

        Its KKT matrix is then singular, and the regularized LU of up to all rows is costly
        for a point that seldom verifies (docs/performance.md, "Figures behind the code").

        Parameters
        ----------
        active : tuple of ndarray
            ``(up, dn)`` boolean row masks (:meth:`active_sets`).
        n : int
            Number of variables of the QP.

        Returns
        -------
        bool
            True when the rows outnumber the variables.
        """
        up, dn = active
        return self.A.shape[0] + np.count_nonzero(up) + np.count_nonzero(dn) > n

    def complementarity_sets(self, x, w, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """Rows active at their upper / lower bound by complementarity: multiplier > slack.

        An interior-point answer (Clarabel's, say) leaves small multipliers on inactive
        rows, which the relative threshold of :meth:`active_sets` counts as active. Near the
        end of the central path ``w_i s_i ≈ μ`` on every row, so an active row has a slack
        far below its multiplier and an inactive one the reverse.

        Parameters
        ----------
        x : ndarray, shape (n,)
            Primal point.
        w : ndarray, shape (n_in,)
            Multipliers of the rows of ``C`` (upper side positive).
        lo, hi : ndarray, shape (n_in,)
            Row bounds (``±inf`` for a missing side).

        Returns
        -------
        up, dn : ndarray of bool, shape (n_in,)
            Masks of the rows taken as active at the upper and at the lower bound.
        """
        Cx = self.C @ x
        with np.errstate(invalid="ignore"):  # inf - inf cannot occur: the sides are masked
            up = np.isfinite(hi) & (w > 0) & (w > hi - Cx)
            dn = np.isfinite(lo) & (w < 0) & (-w > Cx - lo)
        return up, dn

    def _solve(self, P, q, b, lo, hi, P_version, active):
        """The KKT solve and its verification on the row masks ``active = (up, dn)``."""
        A, C, tol = self.A, self.C, self.tol
        n = P.shape[0]
        self.last_point = None
        up, dn = active
        rhs = np.concatenate([-q, b, hi[up], lo[dn]])
        # a reused active set may name a row whose side this call leaves unbounded (±inf);
        # one sum is the cheapest test on this per-step path
        if not math.isfinite(_sum(rhs, axis=None)):
            return self._fail("an active row has no bound in this call")
        try:
            K, lu = self._factor((P_version, up.tobytes(), dn.tobytes()), P, up, dn)
        except (ValueError, sla.LinAlgError):
            return self._fail("singular KKT system")
        # LAPACK's getrs directly: scipy's lu_solve wrapper costs more than the solve here
        sol = lu.solve(rhs)
        rscale = 1e-14 * (1.0 + _max(np.abs(rhs), axis=None, initial=0.0))
        # iterative refinement on the exact system, whose last residual verifies stationarity
        # and the active rows; it stops at round-off (a stalled residual gains nothing) and
        # otherwise goes on while the residual falls, keeping the best iterate
        res = rhs - K.dot(sol)
        refined = False
        rmax = _max(np.abs(res), axis=None, initial=0.0)
        for _ in range(5):
            if not rmax > rscale:  # also leaves the loop on NaN, caught just below
                break
            step = sol + lu.solve(res)
            res_step = rhs - K.dot(step)
            r_step = _max(np.abs(res_step), axis=None, initial=0.0)
            if not r_step < rmax:  # no progress (or NaN): keep the best iterate
                break
            stalled = r_step > 0.5 * rmax and r_step < 1e3 * rscale
            sol, res, rmax, refined = step, res_step, r_step, True
            if stalled:
                break
        if not _all(np.isfinite(sol), axis=None):
            return self._fail("non-finite KKT solution")
        xp, lam = sol[:n], sol[n:]
        if self.unit_rows is not None and (refined or not lu.sets_unit_rows):
            rows, cols, coefs = self.unit_rows
            at_hi, at_lo = up[rows], dn[rows]
            xp[cols[at_hi]] = hi[rows[at_hi]] / coefs[at_hi]
            xp[cols[at_lo]] = lo[rows[at_lo]] / coefs[at_lo]
        n_eq, n_up = A.shape[0], int(np.count_nonzero(up))
        y = lam[:n_eq]
        wp = np.zeros(C.shape[0])
        wp[up] = lam[n_eq : n_eq + n_up]
        wp[dn] = lam[n_eq + n_up :]
        # kept even when it does not verify: with a guessed active set it predicts this
        # step's solution (the row screening picks its working set from it)
        self.last_point = (xp, y, wp)
        # stationarity of the returned point is checked again by the caller; here the KKT
        # residual only has to show that the linear solve is accurate
        gscale = 1.0 + _max(np.abs(rhs), axis=None, initial=0.0)
        stat = _max(np.abs(res[:n]), axis=None, initial=0.0)
        if stat > tol * gscale:
            return self._fail(f"stationarity {stat:.2e}")
        fin_hi, fin_lo = np.isfinite(hi), np.isfinite(lo)
        bscale = 1.0 + max(
            _max(np.abs(hi[fin_hi]), axis=None, initial=0.0),
            _max(np.abs(lo[fin_lo]), axis=None, initial=0.0),
            _max(np.abs(b), axis=None, initial=0.0),
        )
        if _max(np.abs(res[n:]), axis=None, initial=0.0) > tol * bscale:
            return self._fail("equality / active-row residual")
        # primal feasibility of every row against its own bound (inf - finite stays inf: no
        # masks needed): one scale for all rows let λ_y = 1e4 rows admit violations of 1e-5
        # on the λ_g = 0.03 rows of the ℓ1 dual, which made its certificate invalid
        Cx = C @ xp
        over, under = Cx - hi, lo - Cx
        viol = _max(np.maximum(over, under), axis=None, initial=-np.inf)
        if viol > tol:  # below it, every row's relative violation is below too
            if np.maximum(*_relative_excess(Cx, lo, hi)).max() > tol:
                return self._fail(f"row violation {viol:.2e}")
        wmax = max(_max(np.abs(lam[n_eq:]), axis=None, initial=0.0), 1e-300)
        if _any(wp[up] < -tol * wmax, axis=None) or _any(wp[dn] > tol * wmax, axis=None):
            return self._fail("multiplier sign")
        return xp, y, wp

    def active_sets(self, w, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """Rows active at their upper / lower bound, read from the multipliers ``w``.

        A row is active when its multiplier exceeds ``1e-9`` times the largest in magnitude,
        with the sign of the side (upper positive), and that side is finite.

        Parameters
        ----------
        w : ndarray, shape (n_in,)
            Multipliers of the rows of ``C``.
        lo, hi : ndarray, shape (n_in,)
            Row bounds (``±inf`` for a missing side).

        Returns
        -------
        up, dn : ndarray of bool, shape (n_in,)
            Masks of the rows active at the upper and at the lower bound.
        """
        wmax = max(_max(np.abs(w), axis=None, initial=0.0), 1e-300)
        return (w > 1e-9 * wmax) & np.isfinite(hi), (w < -1e-9 * wmax) & np.isfinite(lo)

    def kkt_solve(self, P, w, lo, hi, rhs: np.ndarray, P_version: int = 0):
        """Solve the KKT system of the active set of ``w`` for several right-hand sides.

        ``rhs`` has ``n + n_eq + n_active`` rows (stationarity, equalities, active rows in the
        order upper then lower). Returns ``(dx, dy, dw)`` with ``dw`` scattered back onto all
        rows of ``C`` (zero on inactive rows). Used for the sensitivities of the solution.

        Parameters
        ----------
        P : ndarray, shape (n, n)
            Dense Hessian.
        w : ndarray, shape (n_in,)
            Multipliers that define the active set (:meth:`active_sets`).
        lo, hi : ndarray, shape (n_in,)
            Row bounds.
        rhs : ndarray, shape (n + n_eq + n_active,) or (n + n_eq + n_active, k)
            Right-hand side(s).
        P_version : int
            Tag of ``P``'s values for the factorization cache: change it whenever ``P``
            changes (default 0).

        Returns
        -------
        dx : ndarray, shape (n,) or (n, k)
            Primal part of the solution.
        dy : ndarray, shape (n_eq,) or (n_eq, k)
            Equality-multiplier part.
        dw : ndarray, shape (n_in,) or (n_in, k)
            Row-multiplier part, zero on the inactive rows.

        Raises
        ------
        scipy.linalg.LinAlgError
            If even the regularized KKT matrix is singular.
        """
        up, dn = self.active_sets(w, lo, hi)
        K, lu = self._factor((P_version, up.tobytes(), dn.tobytes()), P, up, dn)
        sol = lu.solve(rhs)
        for _ in range(3):
            sol += lu.solve(rhs - K @ sol)
        n, n_eq, n_up = P.shape[0], self.A.shape[0], int(up.sum())
        dw = np.zeros((self.C.shape[0],) + rhs.shape[1:])
        dw[up] = sol[n + n_eq : n + n_eq + n_up]
        dw[dn] = sol[n + n_eq + n_up :]
        return sol[:n], sol[n : n + n_eq], dw

    def _fail(self, reason: str) -> None:
        self.last_reason = reason
        return None
