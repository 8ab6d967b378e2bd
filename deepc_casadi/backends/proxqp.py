"""proxsuite's ProxQP (dense), initialised once and updated every step.

(The ℓ1 row screening's working sets, a new problem every round, are initialised and solved
with :meth:`ProxQPBackend.setup_and_solve` instead, one reused object per size.) A
persistent dense solver is 5x faster than the stateless ``qpsolvers`` call on these
problems. Warm start uses ``InitialGuess.WARM_START`` with the previous ``(x, y, z)`` passed
explicitly: ``WARM_START_WITH_PREVIOUS_RESULT`` segfaults or returns wrong answers in
proxsuite 0.8.0 (docs/solver_notes.md).
"""

from __future__ import annotations

import numpy as np
import proxsuite

from ..concurrency import _openmp_runtimes, limit_openmp
from .base import BIG, BackendResult, Option, QPBackend, dense

# proxsuite's OpenMP pool does not survive fork: children get one OpenMP thread
limit_openmp()
# the OpenMP runtimes proxsuite loaded, whose thread count each solve sets (option "threads")
_OMP = tuple(_openmp_runtimes())


class _OmpThreads:
    """``omp_set_num_threads(k)`` for the calling thread within the block, restored after
    (the OpenMP setting is per calling thread: other threads and later code keep theirs)."""

    def __init__(self, k: int | None) -> None:
        self.k, self.old = k, None

    def __enter__(self):
        if self.k is not None and _OMP:
            self.old = _OMP[0].omp_get_max_threads()
            if self.old != self.k:
                for lib in _OMP:
                    lib.omp_set_num_threads(self.k)
        return self

    def __exit__(self, *exc) -> None:
        if self.old is not None and self.old != self.k:
            for lib in _OMP:
                lib.omp_set_num_threads(self.old)


__all__ = ["ProxQPBackend"]


class ProxQPBackend(QPBackend):
    """proxsuite's dense ProxQP, one solver object reused and updated every step.

    Options: ``eps_abs``, ``eps_rel``, ``max_iter`` (outer loop), ``max_iter_in``,
    ``dense_backend`` (a ``proxsuite.proxqp.dense.DenseBackend`` name, or ``"auto"``, the
    default: ``Automatic`` up to 128 rows, ``PrimalDualLDLT`` above), ``preconditioner``
    (Ruiz equilibration at setup), ``mu_in`` (initial inequality penalty, None: proxsuite's
    default 0.1), ``warm_start`` (start from the previous solution) and ``threads`` (OpenMP
    threads of proxsuite's solve, default 1; None: the OpenMP runtime's setting).
    Bounds of magnitude ``>= 1e20`` (and ``±inf``) mean "no bound".

    Parameters
    ----------
    options : dict, optional
        Overrides of :attr:`defaults`, passed to the solver.
    """

    name = "proxqp"
    defaults = {
        "eps_abs": 1e-9,
        "eps_rel": 0.0,
        "max_iter": 1000,
        "max_iter_in": 100,
        "warm_start": True,
        # "auto": proxsuite's "Automatic" up to 128 rows, "PrimalDualLDLT" above. On the ℓ1
        # dual with 56 variables "Automatic" takes 3.1 ms on 192-row working sets and 5.8 ms on
        # the full 591 rows, where PrimalDualLDLT takes 1.7 and 2.9 ms; at <= 128 rows
        # "Automatic" is 10-20 % faster (docs/performance.md)
        "dense_backend": "auto",
        # Ruiz equilibration in init: 1.6 ms of a 2.9 ms cold init + solve of the ℓ1 dual;
        # the screened working sets (re-initialised every step) skip it
        "preconditioner": True,
        # proxsuite's default (0.1); the screened ℓ1 working sets get 1e-3
        "mu_in": None,
        # one OpenMP thread: the runtime's default (one per core) is slower on these small QPs
        "threads": 1,
    }

    #: proxsuite's primal infeasibility test on (:meth:`detect_primal_infeasibility`)
    _detect_primal_inf = True

    option_checks = {
        "eps_abs": Option("real", low=0.0),
        "eps_rel": Option("real", low=0.0),
        "max_iter": Option("int", low=1),
        "max_iter_in": Option("int", low=1),
        "warm_start": Option("bool"),
        "dense_backend": Option(
            "choice", choices=("auto", *proxsuite.proxqp.dense.DenseBackend.__members__)
        ),
        "preconditioner": Option("bool"),
        "mu_in": Option("real", low=0.0, low_open=True, none=True),
        "threads": Option("int", low=1, none=True),
    }

    def setup(self, P, q, A, b, C, l, u) -> None:
        """Create (or reuse, same sizes) the dense QP object and initialise it.

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The QP ``min ½zᵀPz + qᵀz, A z = b, l <= C z <= u`` as in :meth:`QPBackend.setup`
            (shapes ``(n, n)``, ``(n,)``, ``(n_eq, n)``, ``(n_eq,)``, ``(n_in, n)``,
            ``(n_in,)``).
        """
        # rows with l == u go to proxsuite as equalities: as two-sided rows of zero width its
        # primal infeasibility detection does not fire (docs/performance.md)
        self._Pd, self._Ad, self._Cd = dense(P), dense(A), dense(C)
        self._pinned = _pinned(l, u)
        self._init(q, b, l, u)

    def update_matrices(self, P, q, A, b, C, l, u, x_map=None) -> None:
        """New matrices of the same sizes: ``update(H, A, C, ...)`` on the same proxsuite
        object (the preconditioner recomputed when it is on), the warm start kept with its
        primal point mapped by ``x_map`` (None: dropped). Other pinned rows than before: a
        :meth:`setup`.

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The new QP, as in :meth:`setup`.
        x_map : callable, optional
            ``z_old -> z_new``.
        """
        pin = _pinned(l, u)
        dims = getattr(self, "_dims", None)
        if dims is None or not np.array_equal(pin, self._pinned) or dims[0] != P.shape[0]:
            self.setup(P, q, A, b, C, l, u)
            return
        Pd, Ad, Cd = dense(P), dense(A), dense(C)
        if Ad.shape != self._Ad.shape or Cd.shape != self._Cd.shape:
            self.setup(P, q, A, b, C, l, u)
            return
        self._Pd, self._Ad, self._Cd = Pd, Ad, Cd
        if pin.any():
            Ad, Cd = np.vstack([Ad, Cd[pin]]), Cd[~pin]
            b = np.concatenate([b, u[pin]])
            l, u = l[~pin], u[~pin]
        self._A = Ad if self._n_eq else None
        self._C = Cd if self._n_in else None
        self._qp.update(
            H=Pd,
            g=q,
            A=self._A,
            b=b if self._n_eq else None,
            C=self._C,
            l=np.clip(l, -BIG, BIG) if self._n_in else None,
            u=np.clip(u, -BIG, BIG) if self._n_in else None,
            update_preconditioner=bool(self.options["preconditioner"]),
        )
        warm = self._warm
        self._warm = None if warm is None or x_map is None else (x_map(warm[0]), *warm[1:])

    def _init(self, q, b, l, u) -> None:
        P, pin = self._Pd, self._pinned
        A = np.vstack([self._Ad, self._Cd[pin]]) if pin.any() else self._Ad
        C = self._Cd[~pin] if pin.any() else self._Cd
        if pin.any():
            b = np.concatenate([b, u[pin]])
            l, u = l[~pin], u[~pin]
        n, n_eq, n_in = P.shape[0], A.shape[0], C.shape[0]
        pq = proxsuite.proxqp.dense
        choice = self.options["dense_backend"]
        if choice == "auto":
            choice = "PrimalDualLDLT" if C.shape[0] > 128 else "Automatic"
        backend = getattr(pq.DenseBackend, choice)
        if getattr(self, "_dims", None) != (n, n_eq, n_in, choice):
            # a setup with the same sizes (the screened ℓ1 dual's working sets) reuses the object
            self._qp = pq.QP(n, n_eq, n_in, False, pq.HessianType.Dense, backend)
            self._dims = (n, n_eq, n_in, choice)
            s = self._qp.settings
            s.eps_abs = self.options["eps_abs"]
            s.eps_rel = self.options["eps_rel"]
            # max_iter bounds the outer (proximal) loop only; without a small bound a degenerate
            # problem ran 356 505 inner iterations (60 s) at λ_g = 1e-5; the fallback solver
            # takes over
            s.max_iter = self.options["max_iter"]
            s.max_iter_in = self.options["max_iter_in"]
            s.verbose = False
            if self.options["mu_in"] is not None:
                # a setting, not an argument of init: proxsuite keeps the previous solve's
                # μ_eq and ρ when init is given a proximal parameter (and no update follows,
                # as in setup_and_solve); with the setting every init starts from the defaults
                s.default_mu_in = float(self.options["mu_in"])
        self._A = A if n_eq else None
        self._C = C if n_in else None
        self._n_eq, self._n_in = n_eq, n_in
        with _OmpThreads(self.options["threads"]):
            self._qp.init(
                P,
                q,
                self._A,
                b if n_eq else None,
                self._C,
                np.clip(l, -BIG, BIG) if n_in else None,
                np.clip(u, -BIG, BIG) if n_in else None,
                compute_preconditioner=bool(self.options["preconditioner"]),
            )
        self._warm = None

    def set_tolerance(self, eps_abs: float) -> float:
        """Use ``eps_abs`` from the next solve on (the working sets' crossover).

        Parameters
        ----------
        eps_abs : float
            Absolute tolerance, > 0.

        Returns
        -------
        float
            The tolerance it replaces.
        """
        old = float(self.options["eps_abs"])
        self.options["eps_abs"] = float(eps_abs)
        if getattr(self, "_qp", None) is not None:
            self._qp.settings.eps_abs = float(eps_abs)
        return old

    def detect_primal_infeasibility(self, on: bool) -> None:
        """Switch proxsuite's primal infeasibility test on (its default) or off from the next
        solve on.

        The row screening's working sets and full problem of the ℓ1 dual are feasible (its
        origin is), yet proxsuite called such sets infeasible after 10-25 iterations
        (docs/performance.md, "the tail of unstable-2x2"), and a feasible full problem from
        a cold start; off, a solve runs to its solution or its iteration limit.

        Parameters
        ----------
        on : bool
            True: proxsuite's test with its default tolerance; False: never fires.
        """
        self._detect_primal_inf = bool(on)

    def reset(self) -> None:
        """Forget the warm start: the next solve starts without an initial guess."""
        self._warm = None

    def warm_start(self, x, y, w) -> None:
        """Start the next solve from ``(x, y, w)``.

        Parameters
        ----------
        x, y, w : ndarray
            Primal point ``(n,)``, equality multipliers ``(n_eq,)`` and row multipliers
            ``(n_in,)`` (upper side positive).
        """
        y, w = np.asarray(y, float), np.asarray(w, float)
        pin = self._pinned
        if pin.any():  # the pinned rows' multipliers are proxsuite's equality multipliers
            y, w = np.concatenate([y, w[pin]]), w[~pin]
        self._warm = (np.asarray(x, float), y, w)

    def solve(self, P, P_changed, q, b, l, u) -> BackendResult:
        """Update the QP's numbers and solve, warm-started from the last successful solve.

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
        if P_changed:
            self._Pd = P.toarray()
        pin = _pinned(l, u)
        if not np.array_equal(pin, self._pinned):
            # other rows pinned than at setup: another split, initialised anew
            warm = None if self._warm is None else self._unsplit(*self._warm)
            self._pinned = pin
            self._init(q, b, l, u)
            if warm is not None:
                self.warm_start(*warm)
            return self._run()
        qp = self._qp
        kw = {"g": q}
        if pin.any():
            b = np.concatenate([b, u[pin]])
            l, u = l[~pin], u[~pin]
        if P_changed:
            kw["H"] = self._Pd
        if self._n_eq:
            kw["b"] = b
        if self._n_in:
            kw["l"] = np.clip(l, -BIG, BIG)
            kw["u"] = np.clip(u, -BIG, BIG)
        with _OmpThreads(self.options["threads"]):
            qp.update(**kw)
        return self._run()

    def _solve_set_up(self, P, q, b, l, u) -> BackendResult:
        # init has just copied these data: no update (the screening's working sets)
        return self._run()

    def _run(self) -> BackendResult:
        qp = self._qp
        # a tolerance no ray's residual reaches: the test never fires
        qp.settings.eps_primal_inf = _EPS_INF if self._detect_primal_inf else 1e-300
        with _OmpThreads(self.options["threads"]):
            if self.options["warm_start"] and self._warm is not None:
                qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
                qp.solve(*self._warm)
            else:
                qp.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
                qp.solve()
        r = qp.results
        status = r.info.status
        out = proxsuite.proxqp.QPSolverOutput
        ok = status == out.PROXQP_SOLVED
        x, y, w = np.array(r.x), np.array(r.y), np.array(r.z)
        if ok:
            self._warm = (x, y, w)
        else:
            self._warm = None
        y, w = self._unsplit(x, y, w)[1:]
        no_optimum = status in (out.PROXQP_PRIMAL_INFEASIBLE, out.PROXQP_DUAL_INFEASIBLE)
        return BackendResult(x, y, w, ok, str(status).split(".")[-1], int(r.info.iter), no_optimum)

    def _unsplit(self, x, y, w):
        """``(x, y, w)`` of proxsuite's split (pinned rows as equalities) on the rows given."""
        pin = self._pinned
        if not pin.any():
            return x, y, w
        n_eq = self._Ad.shape[0]
        full = np.empty(pin.size)
        full[pin], full[~pin] = y[n_eq:], w
        return x, y[:n_eq], full


#: proxsuite's default tolerance of its infeasibility tests
_EPS_INF = 1e-4


def _pinned(l, u) -> np.ndarray:
    """Rows whose two finite bounds are equal."""
    return (np.asarray(l) == np.asarray(u)) & np.isfinite(u)
