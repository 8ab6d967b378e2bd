"""OSQP, set up once and updated every step (``update`` keeps the factorization when ``P``
is unchanged; ``warm_starting`` reuses the previous primal-dual pair).

Tolerances 1e-8 with OSQP's own polishing: the default 1e-3 gives multipliers too inaccurate
to find the active set. On the ℓ1 dual OSQP often stops at its iteration limit; the library's
active-set polish then still certifies the answer when the active set is right.
"""

from __future__ import annotations

import numpy as np
import osqp as _osqp
import scipy.sparse as sp

from .. import clock
from .base import BackendResult, Option, QPBackend

__all__ = ["OSQPBackend"]

_S = _osqp.SolverStatus
#: OSQP's statuses saying the QP has no optimum, and those of them with a ray (unbounded)
_UNBOUNDED = {_S.OSQP_DUAL_INFEASIBLE, _S.OSQP_DUAL_INFEASIBLE_INACCURATE}
_NO_OPTIMUM = _UNBOUNDED | {_S.OSQP_PRIMAL_INFEASIBLE, _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE}

# OSQP.update_settings takes these besides the fields of OSQPSettings (``rho`` updates the
# solver, the other two are translated); "polish" and "warm_start" are OSQP's deprecated
# aliases of polishing/warm_starting, still accepted (with its DeprecationWarning), not listed
_EXTRA_SETTINGS = {"rho", "solver_type", "cg_preconditioner"}
_ALIASES = {"polish", "warm_start"}


def _osqp_setting_names() -> set[str] | None:
    """The settings OSQP.setup accepts, read from the installed osqp (None if it cannot be)."""
    try:
        fields = vars(_osqp.OSQP().ext.OSQPSettings)
    except (AttributeError, TypeError):  # pragma: no cover - an osqp without the 1.x layout
        return None
    return {k for k in fields if not k.startswith("_")} | _EXTRA_SETTINGS


class OSQPBackend(QPBackend):
    """OSQP, set up once; each step updates the vectors (and ``P``'s values if changed).

    Options are OSQP settings (defaults: tolerances 1e-8, polishing on, warm starting on,
    not verbose).

    Parameters
    ----------
    options : dict, optional
        Overrides of :attr:`defaults`, passed to the solver.

    Raises
    ------
    ValueError
        For an option OSQP does not have (checked here rather than in OSQP's setup, whose
        "Unrecognized settings" lists neither the solver nor the accepted names).
    """

    name = "osqp"
    defaults = {
        "eps_abs": 1e-8,
        "eps_rel": 1e-8,
        "max_iter": 20000,
        "polishing": True,
        "polish_refine_iter": 10,
        "warm_starting": True,
        "adaptive_rho": True,
        "verbose": False,
    }

    option_aliases = frozenset(_ALIASES)
    # OSQP's own refusal of these is an "OSQPException: '2'" (and a line on stderr)
    option_checks = {
        "eps_abs": Option("real", low=0.0),
        "eps_rel": Option("real", low=0.0),
        "eps_prim_inf": Option("real", low=0.0),
        "eps_dual_inf": Option("real", low=0.0),
        "max_iter": Option("int", low=1),
        "polishing": Option("bool"),
        "polish": Option("bool"),
        "polish_refine_iter": Option("int", low=0),
        "warm_starting": Option("bool"),
        "warm_start": Option("bool"),
        "adaptive_rho": Option("bool"),
        "verbose": Option("bool"),
        "rho": Option("real", low=0.0, low_open=True),
        "sigma": Option("real", low=0.0, low_open=True),
        "alpha": Option("real", low=0.0, high=2.0, low_open=True),
        "delta": Option("real", low=0.0, low_open=True),
        "scaling": Option("int", low=0),
        "check_termination": Option("int", low=0),
        "time_limit": Option("real", low=0.0),
    }

    @classmethod
    def option_names(cls) -> set[str] | None:
        """OSQP's settings, read from the installed osqp (checked here rather than in OSQP's
        setup, whose "Unrecognized settings" lists neither the solver nor the accepted names).

        Returns
        -------
        set of str or None
            The settings; None if osqp does not list them.
        """
        return _osqp_setting_names()

    def setup(self, P, q, A, b, C, l, u) -> None:
        """Run OSQP's setup with ``P``'s upper triangle and the stacked rows ``[A; C]``.

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The QP ``min ½zᵀPz + qᵀz, A z = b, l <= C z <= u`` as in :meth:`QPBackend.setup`
            (shapes ``(n, n)``, ``(n,)``, ``(n_eq, n)``, ``(n_eq,)``, ``(n_in, n)``,
            ``(n_in,)``).
        """
        n = P.shape[0]
        self._n_eq = A.shape[0]
        # positions in P.data of the upper-triangular nonzeros, in the order OSQP stores them
        tag = sp.csc_matrix((np.arange(1, P.nnz + 1, dtype=float), P.indices, P.indptr), P.shape)
        Pu = sp.triu(tag, format="csc")
        self._triu = Pu.data.astype(int) - 1
        Pt = sp.csc_matrix((P.data[self._triu], Pu.indices, Pu.indptr), shape=(n, n))
        K = sp.vstack([A, C], format="csc")
        self._setup_data = (Pt, K)
        self._P_stale = False  # True after reset: the next solve sends P's values again
        self._start(Pt, q, K, np.concatenate([b, l]), np.concatenate([b, u]))

    def update_matrices(self, P, q, A, b, C, l, u, x_map=None) -> None:
        """New matrices of the same sparsity: ``update(Px, Ax, ...)`` on the same OSQP
        object, warm-started from the last answer with its primal point mapped by ``x_map``
        (None: from zero). Another sparsity pattern: a :meth:`setup`.

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The new QP, as in :meth:`setup`.
        x_map : callable, optional
            ``z_old -> z_new``.
        """
        Pt0, K0 = self._setup_data
        n = P.shape[0]
        tag = sp.csc_matrix((np.arange(1, P.nnz + 1, dtype=float), P.indices, P.indptr), P.shape)
        Pu = sp.triu(tag, format="csc")
        K = sp.vstack([A, C], format="csc")
        same = A.shape[0] == self._n_eq and _same_pattern(Pu, Pt0) and _same_pattern(K, K0)
        if not same:
            self.setup(P, q, A, b, C, l, u)
            return
        self._triu = Pu.data.astype(int) - 1
        Pt = sp.csc_matrix((P.data[self._triu], Pu.indices, Pu.indptr), shape=(n, n))
        self._setup_data = (Pt, K)
        self._solver.update(
            Px=Pt.data, Ax=K.data, q=q, l=np.concatenate([b, l]), u=np.concatenate([b, u])
        )
        last = self._last
        if x_map is not None and last is not None:
            self._solver.warm_start(x=x_map(last[0]), y=last[1])
        else:
            self._solver.warm_start(x=np.zeros(n), y=np.zeros(K.shape[0]))

    def _start(self, Pt, q, K, lk, uk) -> None:
        self._last = None
        self._solver = _osqp.OSQP()
        # verbose is one of the options (default False): passing it here too made a user's
        # {"verbose": True} a TypeError (keyword given twice)
        self._solver.setup(P=Pt, q=q, A=K, l=lk, u=uk, **self.options)

    def reset(self) -> None:
        """Start OSQP afresh: no warm start and its initial ρ again.

        A failed solve leaves OSQP's iterate and adapted ρ behind; warm-started from them, a
        controller failed again on problems a fresh one solved. The next :meth:`solve`
        updates all vectors (and ``P``'s values), as after :meth:`setup`.
        """
        Pt, K = self._setup_data
        zeros = np.zeros(K.shape[0])
        self._start(Pt, np.zeros(Pt.shape[0]), K, zeros, zeros)
        self._P_stale = True

    def set_deadline(self, deadline: float | None) -> None:
        """Give the next solves the time left until ``deadline`` as OSQP's ``time_limit``.

        Parameters
        ----------
        deadline : float or None
            As in :meth:`QPBackend.set_deadline` (None: OSQP's own ``time_limit`` again).
        """
        if deadline is None and self._deadline is not None:
            self._solver.update_settings(time_limit=self._own_time_limit)
        self._deadline = deadline

    @property
    def _own_time_limit(self) -> float:
        # OSQP's default, 1e10 s, is "no limit" (it must be positive)
        return self.options.get("time_limit", 1e10)

    def solve(self, P, P_changed, q, b, l, u) -> BackendResult:
        """Update OSQP's vectors (and ``P``'s values when changed) and solve.

        Only OSQP's "solved" status counts as success.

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
        kw = {"q": q, "l": np.concatenate([b, l]), "u": np.concatenate([b, u])}
        if P_changed or self._P_stale:
            kw["Px"] = P.data[self._triu]
            self._P_stale = False
        self._solver.update(**kw)
        if self._deadline is not None:
            left = max(self._deadline - clock.now(), 1e-6)
            self._solver.update_settings(time_limit=min(left, self._own_time_limit))
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        ok = res.info.status_val == _osqp.SolverStatus.OSQP_SOLVED
        y_all = np.array(res.y)
        x = np.array(res.x)
        # OSQP's own next start (update_matrices maps it into new variables)
        self._last = (x, y_all) if ok else None
        sv = res.info.status_val
        no_optimum = sv in _NO_OPTIMUM
        if sv in _UNBOUNDED and getattr(res, "dual_inf_cert", None) is not None:
            x = np.array(res.dual_inf_cert)  # the ray of the unbounded QP
        return BackendResult(
            x,
            y_all[: self._n_eq],
            y_all[self._n_eq :],
            ok,
            status,
            int(res.info.iter),
            no_optimum,
        )


def _same_pattern(a: sp.csc_matrix, b: sp.csc_matrix) -> bool:
    """Whether two CSC matrices have the same shape and nonzero pattern."""
    return (
        a.shape == b.shape
        and np.array_equal(a.indptr, b.indptr)
        and np.array_equal(a.indices, b.indices)
    )
