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

The answer (``x`` and the multipliers scattered onto all rows) is then judged by the
controller's checks exactly like an answer of the full problem.
"""

from __future__ import annotations

import numpy as np

from .base import BackendResult, QPBackend

__all__ = ["ScreenedBackend"]


def _active(w: np.ndarray) -> np.ndarray:
    """Rows with a multiplier that is not round-off (proxsuite leaves ~1e-12 on inactive rows;
    the same relative threshold as the polish's active set)."""
    return np.abs(w) > 1e-9 * max(np.abs(w).max(initial=0.0), 1e-300)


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
        Absolute (scaled by ``1 + |bound|``) violation that sends a dropped row back in.
    full : QPBackend, optional
        Backend for the full problem (default ``factory(None)``).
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

    def reset(self) -> None:
        """Forget the previous solution (the next solve is a full one); reset the full backend."""
        self._prev = None
        self._hint = None
        self._full.reset()

    def _closeness(self, x, l, u) -> np.ndarray:
        lo, hi = l[self._rows], u[self._rows]
        mid, half = 0.5 * (hi + lo), np.maximum(0.5 * (hi - lo), 1e-300)
        return np.abs(self._Cs @ x - mid) / half

    def _pick(self, score: np.ndarray, must: np.ndarray, margin: float) -> np.ndarray | None:
        """Working set: kept rows, ``must`` rows and the highest scores, padded to a size."""
        n_need = self._always.size + must.size + int(np.count_nonzero(score >= margin))
        size = next((s for s in self.sizes if n_need + 4 <= s < self._n_in), None)
        if size is None:
            return None
        s = score.copy()
        s[must] = np.inf
        k = size - self._always.size
        top = np.argpartition(-s, k - 1)[:k]
        return np.concatenate([np.sort(self._rows[top]), self._always])

    def _solve_full(self, P, P_changed, q, b, l, u, rounds, reason):
        if self._full_update is not None:  # the matrices of the last update_matrices
            self._full.update_matrices(P, *self._full_update)
            self._full_update, P_changed = None, True
        if self._prev is not None:
            self._full.warm_start(*self._prev)
        res = self._full.solve(P, P_changed or self._P_dirty, q, b, l, u)
        self._P_dirty = False
        self.last_info = {"rounds": rounds, "rows": self._Cd.shape[0], "full": reason}
        return res

    def _out_of_time(self, x, y, w, rounds: int, iters: int) -> BackendResult:
        """The last reduced solution as a failed result: the deadline stopped the rounds."""
        self.last_info = {"rounds": rounds, "time limit": True}
        return BackendResult(x, y, w, False, f"time limit reached after {rounds} round(s)", iters)

    def solve(self, P, P_changed, q, b, l, u) -> BackendResult:
        """Solve on working sets of rows, falling back to the full problem (module docstring).

        The first solve after :meth:`setup` or :meth:`reset` is a full one. ``last_info`` records
        the rounds and the working-set size (or why the full problem was solved).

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
        # a prediction is for this step only, whichever branch solves it
        hint, self._hint = self._hint, None
        if self._prev is None:
            res = self._solve_full(P, False, q, b, l, u, 0, "no previous solution")
            self._prev = (res.x, res.y, res.w) if res.ok else None
            return res
        x0, y0, w0 = self._prev
        if hint is not None and np.isfinite(hint[0]).all():
            # the warm start stays the previous solution (feasible, right signs): starting
            # from the prediction measured no faster
            score, margin = self._closeness(hint[0], l, u), self.margin
        else:
            score, margin = self._closeness(x0, l, u), self.margin_previous
        must = np.flatnonzero(_active(w0[self._rows]))
        iters, solved_any = 0, False
        for rounds in range(1, self.max_rounds + 1):
            if solved_any and self._late():
                return self._out_of_time(x0, y0, w0, rounds - 1, iters)
            W = self._pick(score, must, margin)
            if W is None:
                break
            be = self._by_size.get(W.size)
            if be is None:
                be = self._by_size[W.size] = self._factory(W.size)
            r = be.setup_and_solve(P, q, self._A, b, self._Cd[W], l[W], u[W], (x0, y0, w0[W]))
            solved_any = True
            iters += r.iterations
            if not (r.ok and np.isfinite(r.x).all()):
                break
            Cx = self._Cd @ r.x
            slack = self.tol * (1.0 + np.abs(np.where(np.isfinite(u), u, l)))
            bad = (Cx > u + slack) | (Cx < l - slack)
            w = np.zeros(self._Cd.shape[0])
            w[W] = r.w
            if not bad.any():
                self._prev = (r.x, r.y, w)
                self.last_info = {"rounds": rounds, "rows": int(W.size)}
                return BackendResult(r.x, r.y, w, True, r.status, iters)
            # violated rows (and the active ones) must be in the next working set
            in_rows = np.zeros(self._Cd.shape[0], dtype=bool)
            in_rows[W[_active(r.w)]] = True
            in_rows |= bad
            must = np.flatnonzero(in_rows[self._rows])
            score = self._closeness(r.x, l, u)
            x0, y0, w0 = r.x, r.y, w
        else:
            rounds = self.max_rounds
        self._prev = (x0, y0, w0)
        if solved_any and self._late():
            return self._out_of_time(x0, y0, w0, rounds, iters)
        res = self._solve_full(P, False, q, b, l, u, rounds, "working set did not settle")
        res.iterations += iters
        self._prev = (res.x, res.y, res.w) if res.ok else None
        return res
