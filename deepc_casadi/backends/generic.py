"""Any other solver known to ``qpsolvers`` (stateless call per step).

Two-sided rows ``l <= Cz <= u`` become ``G z <= h`` rows for their finite sides; the
multipliers are mapped back to the library's convention (upper side positive).
"""

from __future__ import annotations

import numpy as np
import qpsolvers
import scipy.sparse as sp

from .base import BackendResult, QPBackend, check_named_options

__all__ = ["QpsolversBackend"]

# keyword arguments of qpsolvers.solve_problem itself, accepted for every solver
_COMMON = {"initvals", "verbose"}


def _setting_names(solver: str) -> set[str] | None:
    """The option names ``solver`` accepts through qpsolvers, or None (the solver checks)."""
    if solver == "clarabel":
        try:
            import clarabel

            return {k for k in dir(clarabel.DefaultSettings()) if not k.startswith("_")} - {
                "default"
            } | _COMMON
        except (ImportError, AttributeError):  # pragma: no cover - clarabel's API changed
            return None
    return None


# solvers whose qpsolvers interface wants dense matrices
_DENSE = {"daqp", "quadprog", "qpoases", "cvxopt", "ecos", "hpipm"}


class QpsolversBackend(QPBackend):
    """Any solver of ``qpsolvers``, called statelessly with ``qpsolvers.solve_problem``.

    Parameters
    ----------
    solver : str
        A name in ``qpsolvers.available_solvers``; also the backend's :attr:`name`.
    options : dict, optional
        Keyword arguments passed to the solver through ``solve_problem``.
    """

    name = "qpsolvers"
    defaults: dict = {}

    def __init__(self, solver: str, options: dict | None = None) -> None:
        self.solver = solver
        self.name = solver
        self.options = self.check_options(options, solver)

    @classmethod
    def check_options(cls, options, solver: str | None = None) -> dict:
        """Check option names where the solver's settings can be listed (clarabel: its
        ``DefaultSettings``; it would otherwise ignore a misspelt name), NaNs everywhere.

        Parameters
        ----------
        options : dict or None
            Keyword arguments for ``qpsolvers.solve_problem``.
        solver : str, optional
            The qpsolvers name.

        Returns
        -------
        dict
            A copy of ``options``.
        """
        return check_named_options(options, _setting_names(solver or ""), {}, solver or cls.name)

    def setup(self, P, q, A, b, C, l, u) -> None:
        """Keep the constraint matrices (``qpsolvers`` has no persistent setup).

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The QP ``min ½zᵀPz + qᵀz, A z = b, l <= C z <= u`` as in :meth:`QPBackend.setup`
            (shapes ``(n, n)``, ``(n,)``, ``(n_eq, n)``, ``(n_eq,)``, ``(n_in, n)``,
            ``(n_in,)``).
        """
        self._A, self._C = A, C
        self._dense = self.solver in _DENSE

    def solve(self, P, P_changed, q, b, l, u) -> BackendResult:
        """Solve with ``qpsolvers``; an exception or "not found" is a failed result.

        Finite sides of ``l <= Cz <= u`` become rows of ``G z <= h``; their multipliers are
        mapped back onto the rows of ``C``.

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
        C = self._C
        hi = np.flatnonzero(np.isfinite(u))
        lo = np.flatnonzero(np.isfinite(l))
        G = sp.vstack([C[hi], -C[lo]], format="csc")
        h = np.concatenate([u[hi], -l[lo]])
        A = self._A if self._A.shape[0] else None
        mats = [P, G, A]
        if self._dense:
            mats = [None if M is None else M.toarray() for M in mats]
        prob = qpsolvers.Problem(
            mats[0],
            q,
            mats[1] if h.size else None,
            h if h.size else None,
            mats[2],
            b if A is not None else None,
        )
        try:
            sol = qpsolvers.solve_problem(prob, solver=self.solver, **self.options)
        except Exception as exc:  # noqa: BLE001 - any solver error is a failed step
            n = P.shape[0]
            return BackendResult(
                np.full(n, np.nan),
                np.zeros(len(b)),
                np.zeros(C.shape[0]),
                False,
                f"{type(exc).__name__}: {exc}",
            )
        n = P.shape[0]
        if not sol.found or sol.x is None:
            # qpsolvers reports no reason: say what "not found" can mean
            why = f"{self.solver} found no solution (infeasible, unbounded or failed)"
            extra = getattr(sol, "extras", None) or {}
            status = extra.get("status") if isinstance(extra, dict) else None
            if status is not None:
                why += f"; its status: {status}"
            return BackendResult(
                np.full(n, np.nan), np.zeros(len(b)), np.zeros(C.shape[0]), False, why
            )
        w = np.zeros(C.shape[0])
        z = np.zeros(h.size) if sol.z is None else np.asarray(sol.z)
        np.add.at(w, hi, z[: hi.size])
        np.add.at(w, lo, -z[hi.size :])
        y = np.zeros(len(b)) if sol.y is None else np.asarray(sol.y)
        return BackendResult(np.asarray(sol.x), y, w, True, "solved")
