"""Exact working-set screening of rows that are mostly inactive at the solution.

The ℓ1 dual has ``Nc`` two-sided rows ``|Mᵀν| <= λ_g`` (one per Hankel column) of which only
the support of ``g`` (a few dozen) is active. Dropping rows gives a relaxation of the QP: if
its solution satisfies every dropped row, it is feasible for the full QP and optimal for a
problem with a larger feasible set, hence optimal for the full QP, with zero multipliers on
the dropped rows (they are inactive). So the backend solves with a working set only,

1. the rows active at the previous solution, and the rows the predicted solution violates
   or comes closest to (the controller predicts with the KKT point of the previous active
   set and this step's data; without a prediction the previous solution is used), padded
   to one of a few fixed sizes so that a dense solver object per size is reused;
2. checks all rows at the reduced solution and, if any is violated, adds the violated rows
   and solves again (warm-started), up to ``max_rounds`` times;
3. solves the full problem when that does not settle it or the reduced solve fails.

Variables bounded by a row ``0 <= c·x_j`` alone (the ℓ1 dual's bound multipliers μ, most
of them 0: the bounds of the plan that are not reached) are screened too: a working set
fixes them at 0 (their columns and rows left out) except those nonzero at, or near a wrong
sign of their row multiplier at, the previous solution or the prediction. Fixing is a
restriction, exact when every fixed variable's row multiplier — minus its reduced gradient
``(Px + q + Aᵀy + Cᵀw)_j / c`` — has the sign of a lower bound; a variable whose multiplier
has the wrong sign (a bound of the plan violated) is freed in the next round. Without a
previous solution the first round keeps every row and fixes every such variable.

The first round's warm start is the previous solution; its row multipliers are dropped
(started at 0) when the active set moves much (:attr:`restart`; judged by the prediction:
the rows it violates and the active rows whose multiplier it flips, else by the change at
the last step): another active set's multipliers cost the solver iterations to undo, while
those of a slowly moving set (a closed loop on low-noise data) save them.

The answer (``x`` and the multipliers scattered onto all rows) is then judged by the
controller's checks exactly like an answer of the full problem.
"""

from __future__ import annotations

import numpy as np

from .base import BIG, BackendResult, QPBackend, dense
from .crossover import Crossover
from .scaling import Equilibration

__all__ = ["ScreenedBackend"]

_all, _any = np.logical_and.reduce, np.logical_or.reduce

#: after steps answered by every row (or the full problem), a step's first working set is
#: every row too, but every WIDE_RETRY-th such step, which tries a smaller set again, and as
#: long as such wide starts took no more iterations than those smaller ones
WIDE_RETRY = 4


def _active(w: np.ndarray) -> np.ndarray:
    """Rows with a multiplier that is not round-off (proxsuite leaves ~1e-12 on inactive rows;
    the same relative threshold as the polish's active set)."""
    return np.abs(w) > 1e-9 * max(np.abs(w).max(initial=0.0), 1e-300)


def _signed(w: np.ndarray, l: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Multipliers with the sign their rows allow (0 toward a missing side): proxsuite
    accepts a warm start whose residuals are small as solved, whatever its signs."""
    return np.clip(w, np.where(l > -BIG, -np.inf, 0.0), np.where(u < BIG, np.inf, 0.0))


class ScreenedBackend(QPBackend):
    """Wrap a backend factory so that only a working set of ``rows`` reaches the solver.

    Parameters
    ----------
    factory : callable
        ``factory(rows) -> QPBackend``, a fresh backend of the solver to use for working sets
        of ``rows`` rows (one per working-set size).
    rows : ndarray of int
        Indices of the rows of ``C`` that may be left out (two-sided, finite bounds); the
        other rows are always kept.
    margin : float
        A screenable row must join the working set when its value at the predicted solution
        (:meth:`predict`) is at least this fraction of its half-width from the middle
        (``|Cx - mid| >= margin·half-width``); the default 1.02 takes the rows the
        prediction violates by more than 2 %, the padding to the next size adds the rows
        closest to their bounds.
    margin_previous : float
        The same without a prediction, at the previous solution (which violates no row).
    sizes : sequence of int, optional
        Working-set sizes (counting the kept rows too); larger sets go to the full problem.
    max_rounds : int
        Reduced solves per step before the full problem is solved.
    tol : float
        Absolute (scaled by ``1 + |bound|``) violation that sends a dropped row back in;
        the same for a fixed variable's wrong-signed multiplier (scaled by ``1 + |q_j|``).
    full : QPBackend, optional
        Backend for the full problem (default ``factory(None)``).
    screen_vars : bool
        Also fix the variables bounded by a row ``0 <= c·x_j`` at 0 in the working sets; the
        factory is then called ``factory(rows, bounded=True)``.
    margin_vars : float
        A fixable variable is kept free when its reduced gradient ``r`` at the previous
        solution (or prediction) is at most ``margin_vars·(|q_j| + |q_j - r|)`` (its bound
        of the plan within this fraction of being reached).
    scale : bool
        On a QP with variables to fix (``screen_vars``), solve the working sets scaled by
        the whole QP's Ruiz equilibration (computed when its matrices change,
        :class:`~.scaling.Equilibration`) and a cost scale per set; the factory's backends
        of such sets (``bounded=True``) should then not equilibrate themselves.
    crossover : Crossover, optional
        Solve each working set loosely first and settle it by active-set steps
        (:mod:`.crossover`); the factory's backends must have ``set_tolerance``.
    restart : float
        When the prediction's move of the active set (the screenable rows it violates and
        the active ones whose multiplier it flips; without a prediction, the rows that changed
        between the last two solutions) exceeds this fraction of the active rows, the step's
        first solve starts its row multipliers at 0 instead of the previous ones (``inf``:
        never).
    """

    def __init__(
        self,
        factory,
        rows: np.ndarray,
        *,
        margin: float = 1.02,
        margin_previous: float = 0.95,
        sizes=(32, 40, 48, 56, 64, 80, 96, 128, 160, 192, 256),
        max_rounds: int = 6,
        tol: float = 1e-9,
        full: QPBackend | None = None,
        screen_vars: bool = True,
        margin_vars: float = 0.05,
        scale: bool = False,
        crossover: Crossover | None = None,
        restart: float = 0.25,
    ) -> None:
        super().__init__(None)
        self._factory = factory
        self._rows = np.asarray(rows, dtype=int)
        self.margin = float(margin)
        self.margin_previous = float(margin_previous)
        #: working-set sizes, ascending (a set needing more rows than the largest one, or
        #: than the problem has, goes to the full problem)
        self.sizes = tuple(sorted(int(s) for s in sizes))
        self.max_rounds = int(max_rounds)
        self.tol = float(tol)
        #: fix the variables bounded by a row ``0 <= c·x_j`` at 0 in the working sets
        self.screen_vars = bool(screen_vars)
        self.margin_vars = float(margin_vars)
        #: scale the working sets by the whole QP's equilibration
        self.scale = bool(scale)
        self._eq: Equilibration | None = None
        #: the working sets' crossover (None: each set solved to the full tolerance)
        self.crossover = crossover
        #: fraction of moving active rows above which a step's first solve drops the
        #: previous row multipliers from its warm start
        self.restart = float(restart)
        self._last_active = None  # active rows of the solution the last step started from
        self._moving = False
        self._wide_steps = 0  # steps in a row answered by every row (or the full problem)
        # mean iterations of the steps after such a step, started small [0] or wide [1]
        self._start_iters: list[float | None] = [None, None]
        self._full = factory(None) if full is None else full
        self.name = self._full.name
        self._by_size: dict[int, QPBackend] = {}
        self._prev = None
        self._hint = None
        self._full_update = None  # update_matrices' arguments, applied before a full solve
        self.last_info: dict = {}

    uses_prediction = True

    def predict(self, x, y, w) -> None:
        """Pick the next working set around ``x`` instead of the previous solution.

        The controller passes the KKT point of the previous step's active set with this
        step's data: the rows it violates or nearly reaches are the likely new active rows.

        Parameters
        ----------
        x, y, w : ndarray
            Guess of the solution, equality and row multipliers (sizes of :meth:`setup`).
        """
        x, y, w = (np.asarray(v, dtype=float) for v in (x, y, w))
        # a guess of other sizes (not from this problem) is ignored, not an error
        self._hint = (x, y, w) if self._fits(x, w) else None

    def set_deadline(self, deadline: float | None) -> None:
        """Start no further working-set round or full-problem solve after ``deadline``.

        The first round of a step always runs; a step stopped by the deadline returns the
        last reduced solution as a failed result (the controller may still certify it by its
        polish).

        Parameters
        ----------
        deadline : float or None
            As in :meth:`QPBackend.set_deadline`.
        """
        self._deadline = deadline
        self._full.set_deadline(deadline)

    def warm_start(self, x, y, w) -> None:
        """Take ``(x, y, w)`` as the previous solution (the next working set is built from it).

        The controller passes every certified step, also those answered without this
        backend (the reused active set, the fallback solver), so that the working set
        follows the latest solution.

        Parameters
        ----------
        x, y, w : ndarray
            Solution, equality and row multipliers (sizes of :meth:`setup`).
        """
        x, y, w = (np.array(v, dtype=float) for v in (x, y, w))
        if self._fits(x, w) and np.isfinite(x).all():
            self._prev = (x, y, w)

    def _fits(self, x: np.ndarray, w: np.ndarray) -> bool:
        """Whether ``x`` and ``w`` have this problem's sizes."""
        n_in, n = self._Cd.shape
        return x.shape == (n,) and w.shape == (n_in,)

    def setup(self, P, q, A, b, C, l, u) -> None:
        """Split the rows into screenable and kept ones and set up the full-problem backend.

        The working-set backends are set up at each solve.

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The QP ``min ½zᵀPz + qᵀz, A z = b, l <= C z <= u`` as in :meth:`QPBackend.setup`
            (shapes ``(n, n)``, ``(n,)``, ``(n_eq, n)``, ``(n_eq,)``, ``(n_in, n)``,
            ``(n_in,)``).
        """
        self._set_rows(A, C)
        self._find_vars(l, u)
        self._full.setup(P, q, A, b, C, l, u)
        self._full_update = None
        self._P_dirty = False
        self._prev = None

    def update_matrices(self, P, q, A, b, C, l, u, x_map=None) -> None:
        """New matrices of the same sizes: the rows split again, the previous solution kept
        (mapped by ``x_map``; None: dropped), and the full-problem backend updated in place
        before its next solve (most steps solve working sets only).

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The new QP, as in :meth:`setup`.
        x_map : callable, optional
            ``z_old -> z_new``.
        """
        prev = self._prev
        self._set_rows(A, C)
        self._find_vars(l, u)
        self._full_update = (q, A, b, C, l, u, x_map)
        self._P_dirty = False
        self._prev = None if prev is None or x_map is None else (x_map(prev[0]), *prev[1:])

    def _set_rows(self, A, C) -> None:
        """The dense rows, the screened ones and the rows always kept."""
        self._Cd = np.ascontiguousarray(C.toarray() if hasattr(C, "toarray") else C)
        self._A = A
        n_in = self._Cd.shape[0]
        keep = np.ones(n_in, dtype=bool)
        keep[self._rows] = False
        self._always = np.flatnonzero(keep)
        r = self._rows
        contiguous = bool(r.size) and r[0] >= 0
        contiguous = contiguous and np.array_equal(r, np.arange(r[0], r[0] + r.size))
        # a view when the rows are a range (the ℓ1 dual's): one copy less of a 587 x 56 matrix
        # to keep in the cache (1.02x per step, interleaved A/B)
        self._Cs = self._Cd[r[0] : r[0] + r.size] if contiguous else self._Cd[r]
        self._n_in = n_in
        self._Ad = np.zeros((0, self._Cd.shape[1])) if A is None else dense(A)
        self._n_eq = self._Ad.shape[0]
        self._Pfull = None
        self._eq = None

    def _find_vars(self, l, u) -> None:
        """The variables with a row ``0 <= c·x_j`` (c > 0) among the kept rows: the ones the
        working sets may fix at 0 (the ℓ1 dual's bound multipliers μ)."""
        n_in, n = self._Cd.shape
        cand = np.zeros(n_in, dtype=bool)
        if self.screen_vars:
            cand[self._always] = True
            cand &= np.count_nonzero(self._Cd, axis=1) == 1
            cand &= (np.asarray(l) == 0.0) & ~(np.asarray(u) < BIG)
        rows = np.flatnonzero(cand)
        cols = np.argmax(np.abs(self._Cd[rows]), axis=1) if rows.size else rows
        coef = self._Cd[rows, cols]
        # one row per variable, a positive coefficient (a lower bound of x_j itself)
        ok = coef > 0.0
        rows, cols, coef = rows[ok], cols[ok], coef[ok]
        cols, first = np.unique(cols, return_index=True)
        self._vars, self._vrow, self._vcoef = cols, rows[first], coef[first]
        self._free = np.setdiff1d(np.arange(n), self._vars)
        self._always_free = np.setdiff1d(self._always, self._vrow)

    def reset(self) -> None:
        """Forget the previous solution (the next solve is a full one); reset the full backend."""
        self._prev = None
        self._hint = None
        self._last_active = None
        self._wide_steps = 0
        self._start_iters = [None, None]
        self._full.reset()

    def _closeness(self, x, l, u) -> np.ndarray:
        lo, hi = l[self._rows], u[self._rows]
        mid, half = 0.5 * (hi + lo), np.maximum(0.5 * (hi - lo), 1e-300)
        return np.abs(self._Cs @ x - mid) / half

    def _pick(self, score, must: np.ndarray, margin: float, keep_v: np.ndarray):
        """Working set: kept rows (but those of fixed variables), ``must`` rows and the highest
        scores, padded to a size; every row when ``score`` is None or no size fits and some
        variable is fixed; None when no size fits otherwise (the full problem)."""
        always = np.concatenate([self._always_free, self._vrow[keep_v]])
        n_all = always.size + self._rows.size
        size = None
        if score is not None:
            n_need = always.size + must.size + int(np.count_nonzero(score >= margin))
            size = next((s for s in self.sizes if n_need + 4 <= s < n_all), None)
        if size is None:
            if keep_v.all():
                return None
            return np.sort(np.concatenate([self._rows, always]))
        s = score.copy()
        s[must] = np.inf
        k = size - always.size
        top = np.argpartition(-s, k - 1)[:k]
        return np.concatenate([np.sort(self._rows[top]), np.sort(always)])

    def _reduced_gradient(self, x, y, w, q) -> np.ndarray:
        """``(Px + q + Aᵀy + Cᵀw)_j`` of the fixable variables without their own rows' terms:
        a fixed variable's row multiplier is minus this over its coefficient."""
        g = self._Pfull @ x + q + self._Cd.T @ w
        if self._n_eq:
            g += self._Ad.T @ y
        return g[self._vars] - self._vcoef * w[self._vrow]

    def _near_vars(self, x, y, w, q) -> np.ndarray:
        """Fixable variables to keep free: nonzero at ``(x, y, w)``, or whose row multiplier
        would have the wrong sign or lie within ``margin_vars`` of it (relative)."""
        if not self._vars.size:
            return np.zeros(0, dtype=bool)
        xv = x[self._vars]
        r = self._reduced_gradient(x, y, w, q)
        qv = q[self._vars]
        near = r <= self.margin_vars * (np.abs(qv) + np.abs(qv - r))
        # nonzero against the whole point's scale (all μ may be round-off, ~1e-12)
        big = np.abs(xv) > 1e-9 * max(np.abs(x).max(initial=0.0), 1e-300)
        return near | big | ~np.isfinite(r)

    def _fixed_multipliers(self, x, y, w, q, keep_v) -> np.ndarray:
        """Give each fixed variable's row the multiplier that makes the point stationary
        (in ``w``); True where it has the wrong sign beyond ``tol``: that variable must be
        free in the next working set."""
        fixed = ~keep_v
        if not fixed.any():
            return np.zeros(keep_v.size, dtype=bool)
        r = self._reduced_gradient(x, y, w, q)
        bad = np.zeros(keep_v.size, dtype=bool)
        bad[fixed] = r[fixed] < -self.tol * (1.0 + np.abs(q[self._vars[fixed]]))
        # a wrong sign is left at 0: the point may seed a warm start
        good = fixed & ~bad
        w[self._vrow[good]] = -r[good] / self._vcoef[good]
        return bad

    def _active_set_moved(self) -> bool:
        """Whether the active rows of the solution this step starts from differ from those of
        the last step's start in more than :attr:`restart` of their count (False without
        both)."""
        now = None if self._prev is None else _active(self._prev[2])
        last, self._last_active = self._last_active, now
        if now is None or last is None or last.size != now.size:
            return False
        moved = np.count_nonzero(now ^ last)
        return moved > self.restart * max(np.count_nonzero(now), 1)

    def _predicted_move(self, pred_score, w_pred, w_prev, act) -> bool:
        """Whether the screenable rows the prediction violates (``pred_score`` > 1, not active
        now) and the active ones (``act``, of the screenable rows) whose predicted multiplier
        changes sign outnumber :attr:`restart` of the active ones."""
        r = self._rows
        joins = np.count_nonzero((pred_score > 1.0 + 1e-9) & ~act)
        leaves = np.count_nonzero(act & (w_pred[r] * w_prev[r] <= 0.0))
        return joins + leaves > self.restart * max(np.count_nonzero(act), 1)

    def _solve_full(self, P, P_changed, q, b, l, u, rounds, reason, first=True):
        if self._full_update is not None:  # the matrices of the last update_matrices
            self._full.update_matrices(P, *self._full_update)
            self._full_update, P_changed = None, True
        warm = None
        if self._prev is not None:
            x, y, w = self._prev
            # the step's first solve (no working set solved before it) starts as a first set would
            restart = self._moving and first
            warm = (x, y, np.zeros_like(w) if restart else w)
            self._full.warm_start(*warm)
        # proxsuite called a feasible full problem infeasible from a cold start too
        self._trust_infeasibility(self._full, (P, q, self._Ad, b, self._Cd, l, u), warm)
        res = self._full.solve(P, P_changed or self._P_dirty, q, b, l, u)
        self._P_dirty = False
        self.last_info = {"rounds": rounds, "rows": self._Cd.shape[0], "full": reason}
        return res

    def _start_wide(self) -> bool:
        """Whether this step's first working set is every row: after steps that needed every
        row, but every WIDE_RETRY-th one, and while such wide starts took no more iterations
        on average than the small ones."""
        small, wide = self._start_iters
        return self._wide_steps % WIDE_RETRY != 0 and (
            small is None or wide is None or wide <= small
        )

    def _count_start(self, wide: bool, iters: int) -> None:
        """A step after one that needed every row took ``iters`` iterations, started wide or
        small: the running mean of its kind (halved weight per step)."""
        old = self._start_iters[wide]
        self._start_iters[wide] = float(iters) if old is None else 0.5 * (old + iters)

    def _out_of_time(self, x, y, w, rounds: int, iters: int) -> BackendResult:
        """The last reduced solution as a failed result: the deadline stopped the rounds."""
        self.last_info = {"rounds": rounds, "time limit": True}
        return BackendResult(x, y, w, False, f"time limit reached after {rounds} round(s)", iters)

    def solve(self, P, P_changed, q, b, l, u) -> BackendResult:
        """Solve on working sets of rows (and variables), falling back to the full problem
        (module docstring).

        The first solve after :meth:`setup` or :meth:`reset` keeps every row (a full solve
        when no variable can be fixed). ``last_info`` records the rounds and the working-set
        size (or why the full problem was solved).

        Parameters
        ----------
        P : scipy.sparse.csc_matrix, shape (n, n)
            Hessian with the sparsity pattern given to :meth:`setup`.
        P_changed : bool
            Whether the values of ``P`` changed since the previous call.
        q, b, l, u : ndarray
            New linear cost ``(n,)``, equality right-hand side ``(n_eq,)`` and row bounds
            ``(n_in,)``.

        Returns
        -------
        BackendResult
            Solution and multipliers (upper side positive); ``ok=False`` when the solver fails.
        """
        self._P_dirty |= P_changed
        if P_changed or self._Pfull is None:
            self._Pfull = dense(P)
            self._eq = None
        if self.scale and self._vars.size and self._eq is None:
            self._eq = Equilibration.of(self._Pfull, self._Ad, self._Cd)
        # a prediction is for this step only, whichever branch solves it
        hint, self._hint = self._hint, None
        self._moving = self._active_set_moved()
        vr = self._vrow
        fixable = bool(vr.size) and _all(l[vr] == 0.0) and not _any(u[vr] < BIG)
        if self._prev is None and not fixable:
            res = self._solve_full(P, False, q, b, l, u, 0, "no previous solution")
            self._prev = (res.x, res.y, res.w) if res.ok else None
            return res
        if self._prev is None:
            # no solution to pick rows around: every row, the bound variables fixed at 0
            # (a cold start)
            n_in, n = self._Cd.shape
            x0, y0, w0 = np.zeros(n), np.zeros(self._n_eq), np.zeros(n_in)
            score, margin, must = None, 0.0, np.zeros(0, dtype=int)
            keep_v = np.zeros(vr.size, dtype=bool)
        else:
            x0, y0, w0 = self._prev
            act = _active(w0[self._rows])
            if hint is not None and np.isfinite(hint[0]).all():
                # the warm start stays the previous solution (feasible, right signs); with
                # fixable variables (a dual with bounds) the rows near the previous solution
                # join the predicted ones, since the set moves less than the prediction says
                score, margin = self._closeness(hint[0], l, u), self.margin
                self._moving = self._predicted_move(score, hint[2], w0, act)
                if fixable:
                    prev = self._closeness(x0, l, u) * (self.margin / self.margin_previous)
                    score = np.maximum(score, prev)
                keep_v = self._near_vars(*hint, q) | self._near_vars(x0, y0, w0, q)
            else:
                score, margin = self._closeness(x0, l, u), self.margin_previous
                keep_v = self._near_vars(x0, y0, w0, q)
            must = np.flatnonzero(act)
            if not fixable:
                keep_v = np.ones(vr.size, dtype=bool)
        return self._rounds(P, q, b, l, u, (x0, y0, w0), score, margin, must, keep_v, fixable)

    def _solve_set(self, be, Vs, W, qp, warm) -> BackendResult:
        """One working set's solve (scaled when :attr:`scale`), its answer in the original
        variables."""
        # only a dual with bounds (variables to fix): its sets were equilibrated one by one
        # by proxqp; the sets of one without were not, and scaling them gained nothing on the
        # paper system (docs/performance.md)
        eq = self._eq if self.scale and self._vars.size else None
        if eq is None:
            return self._solve_qp(be, qp, warm)
        sc = eq.for_set(Vs, W, qp[1])
        *sqp, warm = sc.scale(*qp, warm)
        return sc.unscale(self._solve_qp(be, sqp, warm))

    def _feasible_start(self, qp, warm) -> bool:
        """Whether a QP's warm start (when given) or the origin satisfies its rows and
        equalities to ``1e-6·(1 + |bound|)``: the QP is then feasible (to that accuracy), and
        a solver's claim of primal infeasibility on it false (the ℓ1 dual's origin is always
        feasible)."""
        _, _, A, b, C, l, u = qp
        tol = 1e-6 * (1.0 + np.abs(np.where(np.isfinite(u), u, l)))
        tol_b = 1e-6 * (1.0 + np.abs(b))
        if _all(l <= tol) and _all(u >= -tol) and _all(np.abs(b) <= tol_b):
            return True
        if warm is None:
            return False
        x = warm[0]
        Cx = C @ x
        if _any(Cx > u + tol) or _any(Cx < l - tol):
            return False
        return not b.size or bool(_all(np.abs(A @ x - b) <= tol_b))

    def _trust_infeasibility(self, be, qp, warm) -> None:
        """The backend's primal infeasibility test off for a QP known feasible
        (:meth:`_feasible_start`), on otherwise (backends without the switch: nothing)."""
        switch = getattr(be, "detect_primal_infeasibility", None)
        if switch is not None:
            switch(not self._feasible_start(qp, warm))

    def _solve_qp(self, be, qp, warm) -> BackendResult:
        """A set's QP by the crossover when it is on and wanted, else to the tolerance."""
        self._trust_infeasibility(be, qp, warm)
        xo = self.crossover
        if xo is not None and xo.wanted():
            res = xo.solve(be, qp, warm)
            if res is not None:
                return res
        return be.setup_and_solve(*qp, warm)

    def _rounds(self, P, q, b, l, u, start, score, margin, must, keep_v, grow) -> BackendResult:
        """The working-set rounds from ``start`` (module docstring), then the full problem;
        with ``grow`` each round keeps the rows of the previous one."""
        x0, y0, w0 = start
        if not self._free.size and not keep_v.any():
            keep_v = np.ones_like(keep_v)  # a QP of no variable is not one for the solver
        iters, solved_any = 0, False
        cold = score is None  # the first round without a warm start
        after_wide, start_wide = self._wide_steps > 0, self._start_wide()
        for rounds in range(1, self.max_rounds + 1):
            if solved_any and self._late():
                return self._out_of_time(x0, y0, w0, rounds - 1, iters)
            V = np.concatenate([self._free, self._vars[keep_v]])
            # after a step that needed every row, the first round may take them all (WIDE_RETRY)
            W = self._pick(None if rounds == 1 and start_wide else score, must, margin, keep_v)
            if W is None:
                break
            be = self._by_size.get(W.size)
            if be is None:
                # (a factory of one argument where no variable can be fixed)
                made = self._factory(W.size, bounded=True) if self._vars.size else None
                be = self._by_size[W.size] = made or self._factory(W.size)
            Vs = np.sort(V)
            fixed = Vs.size < x0.size
            # row then column gathers: np.ix_'s 2-d fancy index is slower on these sizes
            Pw = self._Pfull[Vs][:, Vs] if fixed else self._Pfull
            Aw = self._Ad[:, Vs] if fixed else self._Ad
            Cw = self._Cd[W][:, Vs] if fixed else self._Cd[W]
            warm = None
            if not cold:
                restart = rounds == 1 and self._moving
                w_warm = np.zeros(W.size) if restart else _signed(w0[W], l[W], u[W])
                warm = (x0[Vs], y0, w_warm)
            r = self._solve_set(be, Vs, W, (Pw, q[Vs], Aw, b, Cw, l[W], u[W]), warm)
            solved_any, cold = True, False
            iters += r.iterations
            if not (r.ok and np.isfinite(r.x).all()):
                break
            x = np.zeros(x0.size)
            x[Vs] = r.x
            w = np.zeros(self._Cd.shape[0])
            w[W] = r.w
            Cx = self._Cd @ x
            slack = self.tol * (1.0 + np.abs(np.where(np.isfinite(u), u, l)))
            bad = (Cx > u + slack) | (Cx < l - slack)
            # a set's own rows hold to the solver's tolerance (of the scaled set, when scaled):
            # only rows left out can join, and the polish makes the set's rows exact
            bad[W] = False
            bad_v = self._fixed_multipliers(x, r.y, w, q, keep_v)
            if not (bad.any() or bad_v.any()):
                self._prev = (x, r.y, w)
                every = W.size == self._rows.size + self._always_free.size + int(keep_v.sum())
                self._wide_steps = self._wide_steps + 1 if every else 0
                if after_wide:
                    self._count_start(start_wide, iters)
                info = {"rounds": rounds, "rows": int(W.size)}
                if self._vars.size:
                    info["variables"] = int(Vs.size)
                self.last_info = info
                return BackendResult(x, r.y, w, True, r.status, iters)
            # the next working set keeps this one's active rows, or all its rows on a dual
            # with bounds (re-picked from the new scores, the sets shrank and grew back there:
            # more rounds; on the unbounded pulley's dual they shrink back to 32 rows), and
            # adds the violated rows; the fixed variables of wrong sign become free
            in_rows = np.zeros(self._Cd.shape[0], dtype=bool)
            in_rows[W if grow else W[_active(r.w)]] = True
            in_rows |= bad
            must = np.flatnonzero(in_rows[self._rows])
            if score is not None:
                score = self._closeness(x, l, u)
            keep_v = keep_v | bad_v
            x0, y0, w0 = x, r.y, w
        else:
            rounds = self.max_rounds
        self._prev = (x0, y0, w0)
        if solved_any and self._late():
            return self._out_of_time(x0, y0, w0, rounds, iters)
        reason = "working set did not settle"
        if start_wide and not solved_any:
            reason = "every row, as the last step needed"
        res = self._solve_full(P, False, q, b, l, u, rounds, reason, first=not solved_any)
        res.iterations += iters
        # without variables to fix the full problem is every row; with them, sets that did
        # not settle say nothing of the next step's (docs/performance.md, session 32)
        self._wide_steps = 0 if self._vars.size else self._wide_steps + 1
        if after_wide:
            self._count_start(start_wide, res.iterations)
        self._prev = (res.x, res.y, res.w) if res.ok else None
        return res
