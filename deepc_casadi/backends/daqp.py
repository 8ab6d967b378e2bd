"""DAQP (dual active-set), called natively with the previous multipliers as warm start.

An active-set method suits the ℓ1 dual: of its ~600 rows only a few dozen are active, and
the active set moves little between control steps. The dual's Hessian is singular (its ν and
μ blocks have no curvature), so DAQP runs proximal-point iterations there: with a fixed
``eps_prox`` (fast on the paper system) and, when that cycles, once more with DAQP's own
choice (``eps_prox < 0``). A positive definite Hessian (the ℓ2 and projection forms with an
ℓ2 slack) is solved without them.
"""

from __future__ import annotations

import inspect

import daqp as _daqp
import numpy as np
from scipy.linalg import solve_triangular as _triangular

from .. import clock
from .base import BackendResult, Option, QPBackend, dense

__all__ = ["DAQPBackend"]

_EQUALITY = 5
_MESSAGES = {
    1: "solved",
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "non convex",
    -6: "overdetermined initial active set",
    -7: "time limit reached",
}
_TIME_LIMIT_FLAG = -7
_CYCLING = -2

#: ``eps_prox`` for a singular Hessian. Proximal-point iterations with a fixed weight: on the
#: paper system 0.4 ms per ℓ1 step against 13 ms with DAQP's automatic choice (-1); their
#: fixed point is the exact solution. On a positive definite but ill-conditioned Hessian they
#: converge at the rate ``eps/(eps + λ_min)``: the spring's ℓ2 form at λ_g = 1e-5 took a
#: median 538 iterations (45 ms per step) with it against 1 without, and at λ_g <= 1e-7 it
#: hit the 2000-iteration limit (130 ms) where the plain solve answers in 5 ms or fails at
#: once.
PROX_WEIGHT = 1e-6

#: ``eta_prox`` of a second, warm-started solve when the first one's Lagrangian gap is above
#: :data:`GAP_TOLERANCE`. DAQP ends its proximal iterations when a step moves no variable by
#: more than ``eta_prox / eps_prox``; its own choice (1e-6) with :data:`PROX_WEIGHT` stops at
#: steps of 1, where the ℓ1 dual's multipliers reach λ_y = 1e4: "solved" 1e-4..3e-3 above
#: the optimum on the paper's low-rank data (a degenerate dual). 1e-12 stops at steps of 1e-6.
#: Not the first solve's: on the ℓ2 form with an ℓ1 slack it made steps 40 times slower.
PROX_TOLERANCE = 1e-12

#: Lagrangian gap (complementarity plus stationarity residual times the point) relative to the
#: objective above which a proximal solve is finished with :data:`PROX_TOLERANCE`: between the
#: 1e-7..1.3e-5 of the paper data's ℓ1 and ℓ2 answers (certified, after the polish) and the
#: 1e-4..1.6e-3 of the low-rank dual's answers stopped short.
GAP_TOLERANCE = 3e-5


def _takes_time_limit() -> bool:
    """Whether this DAQP's ``solve`` has the ``time_limit`` setting (daqp >= 0.6)."""
    try:
        return "time_limit" in inspect.signature(_daqp.solve).parameters
    except (TypeError, ValueError):  # pragma: no cover - a solve without a signature
        return False


_TIME_LIMIT = _takes_time_limit()


class DAQPBackend(QPBackend):
    """DAQP's dual active-set method on dense matrices, warm-started with the last multipliers.

    Equalities are passed as DAQP rows of sense 5 stacked above the rows of ``C``. Options are
    DAQP settings (``eps_prox``, ``primal_tol``, ``dual_tol``, ``iter_limit``) plus
    ``warm_start`` (pass the previous multipliers as ``dual_start``). Unless ``eta_prox`` is
    given, a proximal solve whose Lagrangian gap is above :data:`GAP_TOLERANCE` is finished
    from its answer with ``eta_prox =`` :data:`PROX_TOLERANCE`. ``eps_prox=None`` (the
    default) chooses per Hessian, whenever its values change: a positive definite one is
    factorized once, ``P = L Lᵀ``, and DAQP solves for ``Lᵀz`` with an identity Hessian and
    no proximal iterations (``eps_prox = 0``); a singular one gets :data:`PROX_WEIGHT`. A
    number given for ``eps_prox`` is passed to DAQP as it is, with the Hessian unchanged.

    Parameters
    ----------
    options : dict, optional
        Overrides of :attr:`defaults`, passed to the solver.
    """

    name = "daqp"
    active_set = True
    defaults = {
        "eps_prox": None,
        "primal_tol": 1e-9,
        "dual_tol": 1e-12,
        "iter_limit": 2000,
        "warm_start": True,
    }
    option_checks = {
        # a negative eps_prox asks DAQP to choose it
        "eps_prox": Option("real", none=True),
        "primal_tol": Option("real", low=0.0, low_open=True),
        "dual_tol": Option("real", low=0.0, low_open=True),
        "zero_tol": Option("real", low=0.0, low_open=True),
        "pivot_tol": Option("real", low=0.0, low_open=True),
        "progress_tol": Option("real", low=0.0),
        "cycle_tol": Option("int", low=0),
        "iter_limit": Option("int", low=1),
        "time_limit": Option("real", low=0.0),
        "warm_start": Option("bool"),
    }

    @classmethod
    def option_names(cls) -> set[str] | None:
        """DAQP's settings (the keyword arguments of ``daqp.solve`` other than the problem
        data) and ``warm_start``.

        Returns
        -------
        set of str
        """
        data = {"H", "f", "A", "bupper", "blower", "sense", "break_points"}
        data |= {"primal_start", "dual_start"}
        try:
            names = set(inspect.signature(_daqp.solve).parameters) - data
        except (TypeError, ValueError):  # pragma: no cover - a solve without a signature
            names = set()
        return names | set(cls.defaults)

    def setup(self, P, q, A, b, C, l, u) -> None:
        """Store the dense Hessian and stacked constraint rows (DAQP has no setup step).

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The QP ``min ½zᵀPz + qᵀz, A z = b, l <= C z <= u`` as in :meth:`QPBackend.setup`
            (shapes ``(n, n)``, ``(n,)``, ``(n_eq, n)``, ``(n_eq,)``, ``(n_in, n)``,
            ``(n_in,)``).
        """
        self._n_eq = A.shape[0]
        self._K = np.ascontiguousarray(np.vstack([dense(A), dense(C)]))
        self._sense = np.concatenate(
            [np.full(self._n_eq, _EQUALITY, dtype=np.int32), np.zeros(C.shape[0], np.int32)]
        )
        self._settings = {k: v for k, v in self.options.items() if k != "warm_start"}
        self._auto_prox = self._settings.get("eps_prox") is None
        self._set_hessian(dense(P))
        self._lam = None

    def update_matrices(self, P, q, A, b, C, l, u, x_map=None) -> None:
        """New matrices of the same sizes: the stacked rows replaced, the Hessian's factor
        kept when ``P`` is unchanged (the ℓ1 dual's), the multipliers kept as the next warm
        start when ``x_map`` is given (the rows keep their meaning; None: dropped).

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The new QP, as in :meth:`setup`.
        x_map : callable, optional
            Given: the warm start is valid for the new QP.
        """
        K = np.vstack([dense(A), dense(C)])
        if A.shape[0] != self._n_eq or K.shape != self._K.shape:
            self.setup(P, q, A, b, C, l, u)
            return
        lam = self._lam if x_map is not None else None
        self._K = np.ascontiguousarray(K)
        H = dense(P)
        if np.array_equal(H, self._H_given):
            if self._factor is None:
                self._K_solver = self._K
            else:
                T = _triangular(self._factor, self._K.T, lower=True, check_finite=False)
                self._K_solver = np.ascontiguousarray(T.T)
        else:
            self._set_hessian(H)
        self._lam = lam

    def _set_hessian(self, H: np.ndarray) -> None:
        # DAQP factorizes H and forms K R⁻¹ in every daqp.solve, with plain loops: 4 ms of a
        # 4.4 ms solve on the spring's 232 variables (1 iteration, warm-started). A positive
        # definite H = L Lᵀ is factorized here once (LAPACK) instead and the variables changed
        # to v = Lᵀz, so DAQP sees ½vᵀv + (L⁻¹q)ᵀv, rows K L⁻ᵀ v: same rows, same multipliers.
        # It also answers where its own Cholesky breaks down on a definite but ill-conditioned
        # H (the spring at λ_g <= 5.6e-8: "non convex" at once)
        self._H_given = H
        self._factor = _cholesky(H) if self._auto_prox else None
        if self._factor is None:
            self._H = np.ascontiguousarray(H)
            self._K_solver = self._K
            if self._auto_prox:
                self._settings["eps_prox"] = PROX_WEIGHT
            return
        self._H = np.eye(H.shape[0])
        self._K_solver = np.ascontiguousarray(
            _triangular(self._factor, self._K.T, lower=True, check_finite=False).T
        )
        self._settings["eps_prox"] = 0.0

    def set_deadline(self, deadline: float | None) -> None:
        """Give the next solves the time left until ``deadline`` as DAQP's ``time_limit``.

        DAQP's clock leaves out its setup (the factorization of the Hessian in every
        ``daqp.solve``, 0.1-0.2 ms on the paper's ℓ1 dual) and it looks at the clock only
        every few dozen iterations (at least 32 run), so a solve can overrun the deadline by
        that much. A no-op with a DAQP whose ``solve`` has no ``time_limit``.

        Parameters
        ----------
        deadline : float or None
            As in :meth:`QPBackend.set_deadline` (None: DAQP's own ``time_limit`` again).
        """
        self._deadline = deadline

    def reset(self) -> None:
        """Drop the stored multipliers: the next solve starts cold."""
        self._lam = None

    def warm_start(self, x, y, w) -> None:
        """Start the next solve from the multipliers ``(y, w)`` (``x`` is not used).

        Parameters
        ----------
        x, y, w : ndarray
            Primal point ``(n,)``, equality multipliers ``(n_eq,)`` and row multipliers
            ``(n_in,)`` (upper side positive).
        """
        self._lam = np.concatenate([y, w]).astype(float)

    def solve(self, P, P_changed, q, b, l, u) -> BackendResult:
        """Call ``daqp.solve``; a solved or soft-optimal exit flag counts as success.

        The multipliers of a successful solve are the warm start of the next one.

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
        self._pending = None
        if P_changed:
            self._set_hessian(P.toarray())
        bu = np.concatenate([b, u])
        bl = np.concatenate([b, l])
        kw = dict(self._settings)
        if self.options["warm_start"] and self._lam is not None:
            kw["dual_start"] = self._lam
        if self._factor is not None:
            q = _triangular(self._factor, q, lower=True, check_finite=False)
        own = kw.get("time_limit", 0.0) if _TIME_LIMIT else 0.0
        t_start = clock.now()
        self._limit_time(kw, own, 0.0)
        x, _, flag, info = _daqp.solve(self._H, q, self._K_solver, bu, bl, self._sense.copy(), **kw)
        iterations = int(info["iterations"])
        retried = False
        if flag == _CYCLING and kw.get("eps_prox", 0.0) >= 0.0 and not self._late():
            # a fixed proximal weight tuned on the paper system (signals ~0.03) cycled on
            # degenerate ℓ1 duals of other scales (a 3-state plant with unit signals: 18 of
            # 35 steps, all solved by DAQP's own choice, -1, in 7 ms) until the dual's
            # variables were scaled (problem._dual_scaling); it still cycles at data scales of
            # 10-30, where the retry converges seldom. Both solves together keep the step's
            # deadline and DAQP's own time_limit
            kw["eps_prox"] = -1.0
            self._limit_time(kw, own, clock.now() - t_start)
            x, _, flag, info = _daqp.solve(
                self._H, q, self._K_solver, bu, bl, self._sense.copy(), **kw
            )
            iterations += int(info["iterations"])
            retried = True
        lam = np.asarray(info["lam"], dtype=float)
        if (
            flag in (1, 2)
            and kw.get("eps_prox", 0.0) != 0.0
            and "eta_prox" not in self.options
            and not self._late()
        ):
            # not now: the controller asks for it (refine) only when this answer fails its
            # checks, since most first answers are certified (docs/performance.md); the gap
            # that decides it is computed then too, off the step's usual path
            kw.update(eta_prox=PROX_TOLERANCE, dual_start=lam)
            self._pending = (kw, q, bu, bl, own, x)
        status = _MESSAGES.get(flag, f"exitflag {flag}")
        if retried:
            status += " (after cycling, with DAQP's automatic eps_prox)"
        return self._result(x, lam, flag, status, iterations)

    def refine(self) -> BackendResult | None:
        """The last solve finished with ``eta_prox =`` :data:`PROX_TOLERANCE`, warm-started
        from its multipliers, when its Lagrangian gap was above :data:`GAP_TOLERANCE`; None
        otherwise (and after this call: one refinement per solve).

        Returns
        -------
        BackendResult or None
            As :meth:`solve`; a refinement that does not converge is ``ok=False``.
        """
        pending, self._pending = getattr(self, "_pending", None), None
        if pending is None or self._late():
            return None
        kw, q, bu, bl, own, x0 = pending
        if self._gap(x0, q, kw["dual_start"], bu, bl) <= GAP_TOLERANCE:
            return None
        self._limit_time(kw, own, 0.0)
        x, _, flag, info = _daqp.solve(self._H, q, self._K_solver, bu, bl, self._sense.copy(), **kw)
        lam = np.asarray(info["lam"], dtype=float)
        status = _MESSAGES.get(flag, f"exitflag {flag}") + " (refined, eta_prox 1e-12)"
        return self._result(x, lam, flag, status, int(info["iterations"]))

    def _result(self, x, lam, flag: int, status: str, iterations: int) -> BackendResult:
        """The answer in the library's variables; keeps a successful one's multipliers."""
        ok = flag in (1, 2)
        if ok:
            self._lam = lam
        elif flag != _TIME_LIMIT_FLAG:
            # a solve stopped by the step's deadline keeps the last warm start (the controller
            # does not reset a late step's backend: the next step would start cold)
            self._lam = None
        x = np.asarray(x, dtype=float)
        if self._factor is not None:
            x = _triangular(self._factor, x, lower=True, trans="T", check_finite=False)
        return BackendResult(
            x, lam[: self._n_eq], lam[self._n_eq :], ok, status, iterations, flag in (-1, -3)
        )

    def _gap(self, x, q, lam, bu, bl) -> float:
        """Lagrangian gap of DAQP's answer in its own variables, relative to |f(x)|."""
        x = np.asarray(x, dtype=float)
        Kx = self._K_solver @ x
        Hx = self._H @ x
        stat = Hx + q + self._K_solver.T @ lam
        up, dn = np.maximum(lam, 0.0), np.maximum(-lam, 0.0)
        # a row within DAQP's primal tolerance of its bound is on it (the polish puts it
        # there): λ_y = 1e4 times a 1e-9 slack is no sign of a solve stopped short, and
        # counting it would send most ℓ1-slack steps to the second solve
        ptol = self._settings.get("primal_tol", 1e-9)
        with np.errstate(invalid="ignore"):
            s_up = np.maximum(np.abs(bu - Kx) - ptol * (1.0 + np.abs(bu)), 0.0)
            s_dn = np.maximum(np.abs(Kx - bl) - ptol * (1.0 + np.abs(bl)), 0.0)
            comp = np.where(up > 0.0, up * s_up, 0.0).sum()
            comp += np.where(dn > 0.0, dn * s_dn, 0.0).sum()
        gap = comp + np.abs(stat) @ np.abs(x)
        return float(gap / max(abs(0.5 * x @ Hx + q @ x), 1e-300))

    def _limit_time(self, kw: dict, own: float, spent: float) -> None:
        """Set ``kw["time_limit"]`` to what is left of the step's deadline and of DAQP's own
        ``time_limit`` (``own``, 0: none) after ``spent`` seconds of this solve; DAQP reads 0
        as "no limit", so a limit already spent gets the smallest positive one."""
        if not _TIME_LIMIT:
            return
        left = [self._deadline - clock.now()] if self._deadline is not None else []
        if own > 0:
            left.append(own - spent)
        if left:
            kw["time_limit"] = max(min(left), 1e-9)


def _cholesky(H: np.ndarray) -> np.ndarray | None:
    """The lower Cholesky factor of the symmetric ``H``, or None when ``H`` is not clearly
    positive definite (a pivot at the round-off level of its own diagonal entry: blocks of
    different scale, the spring's 2λ_y = 2e4 beside 2λ_g = 2e-10, are definite)."""
    d = np.diag(H)
    # a zero diagonal entry (the ℓ1 dual's ν block) settles it without a factorization
    if d.size == 0 or d.min() <= 0.0:
        return None
    try:
        L = np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return None
    if (np.diag(L) ** 2 / d).min() <= d.size * np.finfo(float).eps:
        return None
    return L
