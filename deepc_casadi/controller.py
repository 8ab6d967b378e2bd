"""The DeePC controller: build once, then ``solve`` (or ``make_step``) every control step."""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from . import clock, validation
from .backends import BackendResult, make_backend
from .backends.guard import GuardedBackend
from .codegen import CompiledFunction, compile_function
from .hankel import as_signal, as_trajectory, check_persistency, hankel
from .lowrank import _deepc_low_rank
from .polish import ActiveSetPolisher
from .problem import (
    ProblemSpec,
    QPForm,
    build_qp,
    formulation_of,
    row_space_basis,
    symbol_for,
)

__all__ = ["DeePC", "DeePCSolution"]

REG_G = ("l1", "l2", "projection")
#: ``info["solver"]`` of a step answered by the KKT solve of the previous active set
REUSED = "reused active set"
REG_Y = ("l1", "l2")
# the constructor arguments validation.check_deepc_args looks at
_CHECKED = (
    "u_data y_data T_ini horizon lambda_g lambda_y u_min u_max y_min y_max solver "
    "solver_options order codegen check_tol fallback_solver time_limit"
).split()


class _Certified(NamedTuple):
    """The last certified step's QP answer and data, for :meth:`DeePC.sensitivity`."""

    x: np.ndarray
    w: np.ndarray
    q: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    params: np.ndarray
    polished: bool
    solver: str


@dataclass
class DeePCSolution:
    """Result of one :meth:`DeePC.solve`.

    Attributes
    ----------
    u : ndarray (horizon, m)
        Planned inputs ``u_t .. u_{t+N-1}`` (``Uf g``, clipped onto the input bounds, which the
        checks let it exceed by at most ``check_tol`` times the larger of the channel's
        ``max|data|`` and the bound).
    y : ndarray (horizon, p)
        Predicted outputs ``y_t .. y_{t+N-1}``.
    g : ndarray (Nc,)
        Hankel combination.
    sigma_y : ndarray (T_ini, p)
        Slack on the past outputs.
    cost : float
        ``J(g, σ_y)`` of the DeePC problem at the solution (constants included, no ½).
    status : str
        ``"solved"`` only when the answer passed every check; otherwise the reason.
    solve_time : float
        Seconds spent in the step (data evaluation + solver + recovery + checks).
    lambda_g, lambda_y : float
        Weights used.
    iterations : int
        Solver iterations.
    info : dict
        Check figures: ``eq_residual``, ``bound_violation``, ``gap`` (certified optimality gap,
        relative), ``solver_status``; ``solver`` (``"reused active set"`` when the previous
        step's active set gave a verified answer without a solver call), ``solver_time`` and
        ``times`` (seconds per phase: ``data``, ``kkt_reuse``, ``solver``, ``polish``,
        ``checks``).
    """

    u: np.ndarray
    y: np.ndarray
    g: np.ndarray
    sigma_y: np.ndarray
    cost: float
    status: str
    solve_time: float
    lambda_g: float
    lambda_y: float
    iterations: int = 0
    info: dict = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        """True when ``status == "solved"``."""
        return self.status == "solved"

    def __repr__(self) -> str:
        # the arrays are in the attributes; a printed solution says what happened
        solver = self.info.get("solver")
        return (
            f"DeePCSolution(status={self.status!r}, cost={self.cost:.6g}, "
            f"u: {self.u.shape}, y: {self.y.shape}, lambda_g={self.lambda_g:.3g}, "
            f"solve_time={self.solve_time * 1e3:.3g} ms"
            + (f", solver={solver!r}" if solver else "")
            + ")"
        )


def _weight(W, n: int, name: str) -> np.ndarray:
    raw = np.asarray(W) if W is not None else None
    kind = raw.dtype.kind if raw is not None else ""
    if kind == "O":
        # Fractions, Decimals, mixed Python numbers; a complex or a string among them fails
        try:
            raw, kind = raw.astype(float), "f"
        except (TypeError, ValueError):
            pass  # refused just below
    if kind not in ("i", "u", "f"):
        # asarray(dtype=float) would drop an imaginary part (a complex R became 0: no input
        # penalty at all), accept "1" while lambda_g="1" is refused, and True as 1 (bools
        # are refused as weights everywhere)
        what = "complex values" if kind == "c" else validation._describe(W)
        raise TypeError(
            f"{name} must be a real number, a ({n},) diagonal or a ({n}, {n}) matrix, got {what}"
        )
    a = raw.astype(float)
    if a.ndim == 0:
        a = float(a) * np.eye(n)
    elif a.ndim == 1 and a.shape == (n,):
        a = np.diag(a)
    if a.shape != (n, n):
        raise ValueError(
            f"{name} must be a scalar, a ({n},) diagonal or a ({n}, {n}) matrix, "
            f"got shape {np.shape(W)}"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    if not np.allclose(a, a.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(a).max())):
        raise ValueError(f"{name} must be symmetric")
    ev = np.linalg.eigvalsh(a)
    # also with the diagonal scaled to 1: R = diag(1e8, -1e-3) passes a test relative to the
    # largest eigenvalue, but is as indefinite in every unit system
    d = np.sqrt(np.clip(np.diag(a), 0.0, None))
    on = d > 0
    scaled = a[np.ix_(on, on)] / np.outer(d[on], d[on]) if on.any() else np.zeros((0, 0))
    if (
        ev.min() < -1e-10 * max(1.0, ev.max())
        or np.any(np.diag(a) < -1e-12 * np.abs(a).max(axis=1))
        or (scaled.size and np.linalg.eigvalsh(scaled).min() < -1e-10)
    ):
        raise ValueError(f"{name} must be positive semidefinite, smallest eigenvalue {ev.min():g}")
    return a


def _bound(b, n: int, name: str, sign: float) -> np.ndarray:
    if b is None:
        return np.full(n, sign * np.inf)
    a = np.asarray(b, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(
            f"{name} must be None, a scalar or a ({n},) per-channel array, got shape {np.shape(b)}"
        )
    if np.any(np.isnan(a)):
        raise ValueError(f"{name} contains NaN")
    return a


def _rebuild(cls, args: dict, attrs: dict):
    """A controller built again from its constructor arguments (see ``DeePC.__reduce__``)."""
    ctrl = cls(**args)
    for k, v in attrs.items():
        setattr(ctrl, k, v)
    return ctrl


class DeePC:
    """Data-enabled Predictive Control built in CasADi (DESIGN §4).

    ``min_g,σ  Σ_k ‖y_k - r_k‖²_Q + ‖u_k - u_r,k‖²_R + λ_g reg_g(g) + λ_y reg_y(σ_y)``
    subject to ``Up g = u_ini``, ``Yp g = y_ini + σ_y``, ``u = Uf g``, ``y = Yf g`` and the
    optional box bounds. The QP is written once in CasADi with ``(u_ini, y_ini, y_ref, u_ref,
    λ_g, λ_y)`` as parameters; its parameter-dependent data are generated as C, compiled and
    cached; each :meth:`solve` evaluates that code into preallocated arrays and calls a
    persistent, warm-started QP solver.

    Formulations (both exact): ``reg_g="l1"`` is solved through its Fenchel dual (constant
    Hessian and constraints, λ_g only in the row bounds), ``"l2"`` and ``"projection"`` in the
    row space of the data (``g = Vβ``, ``rank ≤ (m+p)L`` variables).

    Parameters
    ----------
    u_data : array_like (T, m)
        Input data.
    y_data : array_like (T, p)
        Output data, aligned with ``u_data`` (``y_t`` measured with ``u_t`` applied).
    T_ini : int
        Past window length.
    horizon : int
        Prediction horizon ``N``.
    Q, R : float or array_like
        Output and input weights (scalar, diagonal ``(p,)``/``(m,)`` or matrix).
    lambda_g, lambda_y : float
        Default regularization weights (> 0); ``solve`` may override them per call.
    reg_g : {"l1", "l2", "projection"}
        Regularizer on ``g``: ``‖g‖₁``, ``‖g‖²``, ``‖(I - Π)g‖²``.
    reg_y : {"l1", "l2"}
        Regularizer on the slack ``σ_y``: ``‖σ‖₁`` or ``‖σ‖²``.
    u_min, u_max, y_min, y_max : float or array_like, optional
        Box bounds, scalars or per channel, applied at every step of the horizon.
    solver : str
        ``"proxqp"`` (default), ``"osqp"``, ``"daqp"`` or any other ``qpsolvers`` name. On
        the ℓ1 dual ``"daqp"`` (an active-set solver, called natively) is about 2-2.5×
        faster than proxqp and OSQP needs hundreds of milliseconds per step; on the ℓ2 forms the
        three are within about 2×, and equal when the previous active set is reused
        (docs/performance.md).
    solver_options : dict, optional
        Passed to the backend (e.g. ``{"eps_abs": 1e-8}``); ``{"screening": False}`` turns off
        the exact row screening that proxqp gets on the ℓ1 dual (docs/performance.md).
    order : int, optional
        State order, if known: tightens the persistency-of-excitation check.
    hankel_rank : int or "auto", optional
        The S-DeePC paper's low-rank step (docs/problem.md): the outputs are replaced by
        nearby data, found by Cadzow's iteration, whose depth-``T_ini + horizon`` Hankel
        matrix has this rank (``"auto"``: ``m·L + n``, ``n`` = ``order`` or estimated from
        the singular values), inputs kept; see
        :func:`deepc_casadi.lowrank.low_rank_approximation`. Default None: the raw data.
        The result (new data, rank, order, rounds, residual) is attribute ``low_rank``;
        ``u_data``/``y_data`` stay the data given.
    codegen : bool
        Compile the QP data to C (default); False evaluates with CasADi's VM.
    check_tol : float
        Relative tolerance of the solution checks (optimality gap, residuals).
    fallback_solver : str or None
        Solver asked for a second opinion when the first answer fails its checks; the
        outcome of both is kept in ``DeePCSolution.info``. ``"auto"`` (default) is
        ``"daqp"``, an active-set solver that handles the degenerate ℓ1 dual well, and
        ``"proxqp"`` when DAQP is the solver itself (its success flag is sometimes wrong on
        the ℓ1 dual, docs/problem.md). ``None`` disables it, and so does the solver's own
        name.
    polish : {"auto", "always", "never"} or bool
        Refine a solver answer on its active set (one small KKT solve), accepted only when it
        verifies; it makes costs exact to ~1e-12 where a first-order solver stopped at ~1e-6.
        ``"always"`` (default): every answer, so plans are exact to ~1e-10 and
        :meth:`sensitivity` differentiates the exact solution (a raw first-order answer that
        passes the 1e-6 cost check can still be 1e-4 off in ``u``). ``"auto"`` polishes every
        answer when ``reg_y="l1"`` (its slacks must be exactly 0) and otherwise only answers
        that fail a check (faster); ``True`` means ``"always"``, ``False`` ``"never"``.
    time_limit : float, optional
        Wall-clock budget of one :meth:`solve` in seconds (default None: no budget). A
        proxsuite solve (or one through ``qpsolvers``) cannot be stopped midway, so the
        budget acts between attempts:
        once it is spent, no further working-set round of the ℓ1 screening, no
        full-problem solve and no fallback solver is started. OSQP and DAQP get the time
        left as their own limit (DAQP reads the clock every few dozen iterations only and
        leaves out its setup). With a budget, a failed answer is polished only before the
        budget is spent and when its active set has no more rows than the QP has variables
        (a larger one is singular and costs a factorization of up to all rows, tens of ms). A
        step that ends without a certified answer reports
        ``status`` ``"time limit ..."`` (``simulate`` then applies the fallback input); a
        certified answer is kept even when it came late (``info["over_time_limit"]``).
        Attribute ``time_limit`` may be changed between steps. Steps then depend on the
        wall clock: leave it None while a tuner trains on closed-loop episodes (DeePC-Hunt).

    Notes
    -----
    A controller can be pickled (``multiprocessing``, joblib) and deep-copied: the copy is
    built again from the constructor arguments and the current ``lambda_g``, ``lambda_y``,
    ``time_limit``, ``check_tol``, ``polish`` and ``reuse_active_set`` (its compiled library
    comes from the disk cache), and starts like a new controller, without warm starts, the
    last plan or wrappers installed by :meth:`wrap_backends`.

    Examples
    --------
    >>> import numpy as np
    >>> from deepc_casadi import DeePC
    >>> rng = np.random.default_rng(0)
    >>> A, B = np.array([[0.9, 0.2], [0.0, 0.8]]), np.array([[0.0], [1.0]])
    >>> u = rng.normal(size=(200, 1)); x = np.zeros(2); y = []
    >>> for uk in u:
    ...     y.append([x[0]]); x = A @ x + B @ uk
    >>> ctrl = DeePC(u, np.array(y), T_ini=3, horizon=10, reg_g="l2", lambda_g=1e-3)
    >>> sol = ctrl.solve(u[-3:], np.array(y)[-3:], y_ref=[1.0])
    >>> sol.status, sol.u.shape
    ('solved', (10, 1))
    """

    #: Try the previous solved step's active set before calling the solver: one KKT solve
    #: with a cached factorization; the result is kept only when it verifies as a KKT point
    #: and passes every check (then it is the optimum of the convex QP). Set to False on an
    #: instance to send every step through the solver.
    reuse_active_set: bool = True

    def __init__(
        self,
        u_data,
        y_data,
        T_ini: int = 2,
        horizon: int = 12,
        Q=100.0,
        R=1.0,
        lambda_g: float = 0.03,
        lambda_y: float = 1e4,
        reg_g: str = "l1",
        reg_y: str = "l1",
        u_min=None,
        u_max=None,
        y_min=None,
        y_max=None,
        solver: str = "proxqp",
        *,
        solver_options: dict | None = None,
        order: int | None = None,
        hankel_rank: int | str | None = None,
        codegen: bool = True,
        check_tol: float = 1e-6,
        polish: bool | str = "always",
        fallback_solver: str | None = "auto",
        time_limit: float | None = None,
    ) -> None:
        # what a pickled or deep-copied controller is rebuilt from (__reduce__)
        # (copies: arrays the caller changes later must not change the copy's problem)
        self._init_args = {
            k: copy.deepcopy(v)
            for k, v in locals().items()
            if k not in ("self", "__class__", "u_data", "y_data")
        }
        validation.check_deepc_args(**{k: v for k, v in locals().items() if k in _CHECKED})
        u = as_signal(u_data, "u_data")
        y = as_signal(y_data, "y_data")
        if u.shape[0] != y.shape[0]:
            raise ValueError(
                f"u_data and y_data must have the same number of samples, got "
                f"{u.shape[0]} and {y.shape[0]}"
            )
        for nm, v in (("T_ini", T_ini), ("horizon", horizon)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{nm} must be an integer >= 1, got {v!r}")
        if reg_g not in REG_G:
            raise ValueError(f"reg_g must be one of {REG_G}, got {reg_g!r}")
        if reg_y not in REG_Y:
            raise ValueError(f"reg_y must be one of {REG_Y}, got {reg_y!r}")
        T, m = u.shape
        p = y.shape[1]
        L = int(T_ini) + int(horizon)
        if L > T:
            raise ValueError(f"T_ini + horizon = {L} exceeds the data length T = {T}")
        check_persistency(u, L, order)

        self.m, self.p, self.T_ini, self.horizon = m, p, int(T_ini), int(horizon)
        # the data the controller was built on (read-only: a copy is rebuilt from them)
        self.u_data, self.y_data = u.copy(), y.copy()
        self.u_data.setflags(write=False)
        self.y_data.setflags(write=False)
        self.lambda_g, self.lambda_y = lambda_g, lambda_y  # checked by their setters
        self.reg_g, self.reg_y = reg_g, reg_y
        self.solver = solver
        self.check_tol = float(check_tol)
        if polish is True:
            polish = "always"
        elif polish is False:
            polish = "never"
        if polish not in ("auto", "always", "never"):
            raise ValueError(f"polish must be 'auto', 'always', 'never' or a bool, got {polish!r}")
        self.polish = polish
        Qm, Rm = _weight(Q, p, "Q"), _weight(R, m, "R")
        bounds = (
            _bound(u_min, m, "u_min", -1),
            _bound(u_max, m, "u_max", +1),
            _bound(y_min, p, "y_min", -1),
            _bound(y_max, p, "y_max", +1),
        )
        for lo, hi, nm in ((bounds[0], bounds[1], "u"), (bounds[2], bounds[3], "y")):
            if np.any(lo > hi):
                k = int(np.argmax(lo > hi))
                raise ValueError(f"{nm}_min > {nm}_max on channel {k}: {lo[k]} > {hi[k]}")

        # the paper's low-rank step: the Hankel blocks are built from the approximated data
        self.low_rank = _deepc_low_rank(u, y, L, hankel_rank, order)
        if self.low_rank is not None:
            u, y = self.low_rank.u, self.low_rank.y
        Hu, Hy = hankel(u, L), hankel(y, L)
        Ti = self.T_ini
        self.spec = ProblemSpec(
            Up=Hu[: m * Ti],
            Yp=Hy[: p * Ti],
            Uf=Hu[m * Ti :],
            Yf=Hy[p * Ti :],
            m=m,
            p=p,
            T_ini=Ti,
            N=self.horizon,
            Q=Qm,
            R=Rm,
            reg_g=reg_g,
            reg_y=reg_y,
            u_min=bounds[0],
            u_max=bounds[1],
            y_min=bounds[2],
            y_max=bounds[3],
        )
        self.Nc = self.spec.Nc
        self._phi_basis = (
            row_space_basis(
                np.vstack([self.spec.Up, self.spec.Yp, self.spec.Uf]), self.spec.rank_rtol
            )
            if reg_g == "projection"
            else None
        )
        self._scale = max(np.abs(u).max(), np.abs(y).max(), 1e-300)

        self.form: QPForm = build_qp(self.spec)
        self._formulation = formulation_of(self.form)
        self.evaluator: CompiledFunction = (
            compile_function(self.form.eval_fn)
            if codegen
            else CompiledFunction.virtual_machine(self.form.eval_fn)
        )
        self._params = self.evaluator.arg
        self._sl = self.spec.param_slices()
        self._P = self.form.P.copy()
        self._P_last = None
        if fallback_solver == "auto":
            fallback_solver = "proxqp" if solver == "daqp" else "daqp"
        #: the fallback solver in use (None: none)
        self.fallback_solver = fallback_solver if fallback_solver != solver else None
        self.time_limit = time_limit
        self._deadline = None  # clock.now() deadline of the current step, or None
        g_rows = self.form.extra.get("g_rows")
        screen = np.arange(g_rows.start, g_rows.stop) if g_rows is not None else None
        self._backends = [[make_backend(solver, solver_options, screen_rows=screen), 0]]
        if self.fallback_solver:
            self._backends.append([make_backend(self.fallback_solver), 0])
        self._backends = [[GuardedBackend(b), v] for b, v in self._backends]
        self._P_version = 0
        self._fill_params(
            np.zeros((Ti, m)), np.zeros((Ti, p)), np.zeros(p), None, self.lambda_g, self.lambda_y
        )
        out = self.evaluator()
        q, b, lo, hi = self._unpack(out)
        for backend, _ in self._backends:
            backend.setup(
                self._P, q.copy(), self.form.A, b.copy(), self.form.C, lo.copy(), hi.copy()
            )
        self._P_last = self._P.data.copy()
        # dense copies for the active-set polish (small: the reduced/dual forms are small)
        self._Pd = self._P.toarray()
        self._Ad = self.form.A.toarray()
        self._Ad_abs = np.abs(self._Ad)  # round-off scale of the equality residual
        self._Cd = self.form.C.toarray()
        Cc = self.form.C.tocsr()
        single = np.flatnonzero(np.diff(Cc.indptr) == 1)
        unit_rows = (single, Cc.indices[Cc.indptr[single]], Cc.data[Cc.indptr[single]])
        self._polisher = ActiveSetPolisher(self._Ad, self._Cd, unit_rows)
        # rows of a single variable, for the ℓ1 certificate (clipped there, not scaled)
        self._unit_rows, self._unit_cols, self._unit_coefs = unit_rows
        self._AdT, self._CdT = self._Ad.T.copy(), self._Cd.T.copy()
        self._fin_hi, self._fin_lo = np.isfinite(hi), np.isfinite(lo)
        self._horizon_bounds = self.spec.stacked_bounds()
        self._last = None
        self._data_jac = None
        self._plan, self._plan_age = None, 0
        self.last_solution: DeePCSolution | None = None
        self.last_step_status = ""
        self._data_jac_cache = (None, None)
        self._stat_cache: tuple = (None, None)  # (P version, structure)
        self._bounded_u = bool(np.any(np.isfinite(self.spec.u_min) | np.isfinite(self.spec.u_max)))
        self._prepare_checks(lo, hi)
        self._active = None  # active set (up, dn) of the last solved step
        self._reuse_misses, self._step = 0, 0
        self._times: dict = {}

    # ------------------------------------------------------------------ helpers
    def _unpack(self, out: np.ndarray):
        s = self.form.out_slices
        if self.form.P_var.size:
            self._P.data[self.form.P_var] = out[s["P"]]
        return out[s["q"]], out[s["b"]], out[s["l"]], out[s["u"]]

    def _window(self, w, name: str, channels: int) -> np.ndarray:
        a = as_signal(w, name, channels)
        if a.shape[0] != self.T_ini:
            raise ValueError(
                f"{name} must have T_ini = {self.T_ini} rows (samples), got shape {a.shape}"
            )
        return a

    def _reference(self, r, name: str, channels: int) -> np.ndarray:
        return as_trajectory(r, self.horizon, channels, name)

    def _evaluate_data(self, u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y):
        """Check the arguments of one window, fill the parameters and evaluate the QP data:
        ``(λ_g, λ_y, (q, b, lo, hi))`` (views of the evaluator's buffer)."""
        lam = self._fill_arrays(u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y)
        if lam is not None:
            return lam[0], lam[1], self._unpack(self.evaluator())
        validation.check_solve_args(y_ref, u_ref, lambda_g, lambda_y)
        u_ini = self._window(u_ini, "u_ini", self.m)
        y_ini = self._window(y_ini, "y_ini", self.p)
        # check_solve_args has validated the overrides
        lam_g = self.lambda_g if lambda_g is None else float(lambda_g)
        lam_y = self.lambda_y if lambda_y is None else float(lambda_y)
        self._fill_params(u_ini, y_ini, y_ref, u_ref, lam_g, lam_y)
        return lam_g, lam_y, self._unpack(self.evaluator())

    def _fill_arrays(self, u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y):
        """The parameters from finite float64 arrays of the exact shapes, no ``u_ref``, and
        weights that are finite Python floats > 0 (given, or the controller's own when None;
        what ``simulate`` passes): ``(λ_g, λ_y)``, or None with nothing written, which
        leaves the general path to read or reject the arguments.

        The general path's conversions and per-argument checks cost ~25 µs of a 0.15 ms ℓ2
        step (benchmarks/bench_solve.py)."""
        m, p, Ti, N = self.m, self.p, self.T_ini, self.horizon
        lam_g = self.lambda_g if lambda_g is None else lambda_g
        lam_y = self.lambda_y if lambda_y is None else lambda_y
        if not (
            type(u_ini) is np.ndarray
            and type(y_ini) is np.ndarray
            and type(y_ref) is np.ndarray
            and u_ref is None
            and type(lam_g) is float
            and type(lam_y) is float
            and 0.0 < lam_g < np.inf
            and 0.0 < lam_y < np.inf
            and u_ini.dtype == np.float64
            and y_ini.dtype == np.float64
            and y_ref.dtype == np.float64
            and u_ini.shape == (Ti, m)
            and y_ini.shape == (Ti, p)
            and (y_ref.shape == (p,) or y_ref.shape == (N, p))
            and np.isfinite(u_ini).all()
            and np.isfinite(y_ini).all()
            and np.isfinite(y_ref).all()
        ):
            return None
        self._write_params(u_ini, y_ini, y_ref, None, lam_g, lam_y)
        return lam_g, lam_y

    def _fill_params(self, u_ini, y_ini, y_ref, u_ref, lam_g, lam_y) -> None:
        # both references are read (and may be rejected) before anything is written
        r_y = self._reference(y_ref, "y_ref", self.p)
        r_u = None if u_ref is None else self._reference(u_ref, "u_ref", self.m)
        self._write_params(u_ini, y_ini, r_y, r_u, lam_g, lam_y)

    def _write_params(self, u_ini, y_ini, y_ref, u_ref, lam_g, lam_y) -> None:
        """Write arguments already read: windows ``(T_ini, ·)``, references ``(horizon, ·)``
        or ``(·,)`` (held over the horizon), ``u_ref`` None for 0."""
        m, p, Ti, N = self.m, self.p, self.T_ini, self.horizon
        prm, sl = self._params, self._sl
        prm[sl["u_ini"]].reshape(Ti, m)[...] = u_ini
        prm[sl["y_ini"]].reshape(Ti, p)[...] = y_ini
        prm[sl["y_ref"]].reshape(N, p)[...] = y_ref
        prm[sl["u_ref"]].reshape(N, m)[...] = 0.0 if u_ref is None else u_ref
        prm[sl["lambda_g"]] = lam_g
        prm[sl["lambda_y"]] = lam_y

    # ------------------------------------------------------------------ public
    def __repr__(self) -> str:
        # the settings that decide the problem and its solution, not the data arrays
        kind = {"l1_dual": "Fenchel dual", "reduced": "row-space reduction"}.get(
            self.form.kind, self.form.kind
        )
        data = "compiled C" if self.codegen_compiled else "CasADi VM"
        return (
            f"DeePC(m={self.m}, p={self.p}, T_ini={self.T_ini}, horizon={self.horizon}, "
            f"T={self.u_data.shape[0]} samples (Nc={self.Nc}), reg_g={self.reg_g!r}, "
            f"reg_y={self.reg_y!r}, lambda_g={self.lambda_g:g}, lambda_y={self.lambda_y:g}, "
            f"solver={self.solver!r}, fallback_solver={self.fallback_solver!r}; QP: {kind}, "
            f"{self.form.n} variables, data {data}{self._low_rank_text()})"
        )

    def _low_rank_text(self) -> str:
        lr = self.low_rank
        if lr is None:
            return ""
        how = "estimated" if lr.order_estimated else "given"
        return f"; low-rank data: hankel_rank={lr.rank}, n={lr.order} ({how})"

    @property
    def time_limit(self) -> float | None:
        """Wall-clock budget of one :meth:`solve` in seconds, or None (class docstring)."""
        return self._time_limit

    @time_limit.setter
    def time_limit(self, value: float | None) -> None:
        self._time_limit = None if value is None else validation.check_positive(value, "time_limit")

    @property
    def lambda_g(self) -> float:
        """λ_g that :meth:`solve` uses when the call gives none (finite, > 0; checked when set)."""
        return self._lambda_g

    @lambda_g.setter
    def lambda_g(self, value: float) -> None:
        self._lambda_g = validation.check_positive(value, "lambda_g")

    @property
    def lambda_y(self) -> float:
        """λ_y that :meth:`solve` uses when the call gives none (finite, > 0; checked when set)."""
        return self._lambda_y

    @lambda_y.setter
    def lambda_y(self, value: float) -> None:
        self._lambda_y = validation.check_positive(value, "lambda_y")

    def __reduce__(self):
        """Pickled and deep-copied as its constructor arguments and current settings (class
        Notes): solver objects and loaded libraries cannot be pickled themselves."""
        args = dict(self._init_args, u_data=self.u_data, y_data=self.y_data)
        args.update(
            lambda_g=self.lambda_g,
            lambda_y=self.lambda_y,
            time_limit=self.time_limit,
            check_tol=self.check_tol,
            polish=self.polish,
        )
        return (_rebuild, (type(self), args, {"reuse_active_set": self.reuse_active_set}))

    @property
    def codegen_compiled(self) -> bool:
        """True when the QP data are evaluated by the compiled C library."""
        return self.evaluator.compiled

    def export_c(
        self,
        directory,
        name: str | None = None,
        solver: str | None = None,
        **kwargs,
    ) -> dict:
        """Write the QP data (``solver=None``) or a complete controller ``<name>_step`` with
        the QP solver ``"daqp"``, ``"osqp"`` or ``"qrqp"`` as standalone C (see
        :func:`deepc_casadi.export.export_c`; default name ``"deepc_qp"``, or ``"deepc"``
        with a solver).

        Parameters
        ----------
        directory : str or PathLike
            Target directory (created if missing).
        name : str, optional
            Prefix of the files and C symbols (a C identifier).
        solver : {None, "daqp", "osqp", "qrqp"}
            None writes the QP data only; a solver name writes the whole controller.
        **kwargs
            Passed on to :func:`deepc_casadi.export.export_c` (``solver_options``).

        Returns
        -------
        dict of str to Path
            File name (relative to ``directory``) -> path of every written file.

        Raises
        ------
        ValueError
            For an invalid ``name`` or an unknown or refused ``solver``.
        """
        from .export import export_c

        return export_c(self, directory, name=name, solver=solver, **kwargs)

    def to_function(self, solver: str = "daqp", **kwargs):
        """This controller as a ``casadi.Function`` ``(u_ini, y_ini, y_ref, lambda_g) ->
        (u_plan, y_plan)`` on CasADi's ``conic`` (see
        :func:`deepc_casadi.casadi_function.to_function` for the options).

        Parameters
        ----------
        solver : str
            A CasADi ``conic`` plugin (default ``"daqp"``).
        **kwargs
            Keyword options of :func:`deepc_casadi.casadi_function.to_function`
            (``reference``, ``differentiable``, ``solver_options``, ``name``).

        Returns
        -------
        casadi.Function
            ``(u_ini, y_ini, y_ref, lambda_g) -> (u_plan, y_plan)``.
        """
        from .casadi_function import to_function

        return to_function(self, solver, **kwargs)

    def qp_data(self, u_ini, y_ini, y_ref, u_ref=None, lambda_g=None, lambda_y=None) -> dict:
        """The QP ``(P, q, A, b, C, l, u)`` for the given parameters (copies, for inspection).

        The QP is ``min ½zᵀPz + qᵀz  s.t.  A z = b,  l <= C z <= u`` of the controller's form
        (:mod:`deepc_casadi.backends.base`); nothing is solved.

        Parameters
        ----------
        u_ini : array_like (T_ini, m)
            Past inputs ``u_{t-T_ini} .. u_{t-1}``.
        y_ini : array_like (T_ini, p)
            Past outputs ``y_{t-T_ini} .. y_{t-1}``.
        y_ref : array_like (p,) or (horizon, p)
            Output reference.
        u_ref : array_like (m,) or (horizon, m), optional
            Input reference (default 0).
        lambda_g, lambda_y : float, optional
            Override the weights for this call (default: the controller's).

        Returns
        -------
        dict
            ``"P"``, ``"A"``, ``"C"`` (scipy sparse), ``"q"``, ``"b"``, ``"l"``, ``"u"``
            (ndarray) and ``"params"``, the flat parameter vector the QP data were evaluated
            at.
        """
        _, _, (q, b, lo, hi) = self._evaluate_data(u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y)
        return {
            "P": self._P.copy(),
            "q": q.copy(),
            "A": self.form.A.copy(),
            "b": b.copy(),
            "C": self.form.C.copy(),
            "l": lo.copy(),
            "u": hi.copy(),
            "params": self._params.copy(),
        }

    def solve(self, u_ini, y_ini, y_ref, u_ref=None, lambda_g=None, lambda_y=None) -> DeePCSolution:
        """Solve the DeePC problem for one window.

        Parameters
        ----------
        u_ini : array_like (T_ini, m)
            Past inputs ``u_{t-T_ini} .. u_{t-1}``.
        y_ini : array_like (T_ini, p)
            Past outputs ``y_{t-T_ini} .. y_{t-1}``.
        y_ref : array_like (p,) or (horizon, p)
            Output reference.
        u_ref : array_like (m,) or (horizon, m), optional
            Input reference (default 0).
        lambda_g, lambda_y : float, optional
            Override the weights for this call.

        Returns
        -------
        DeePCSolution
            ``status == "solved"`` only when the solution passed the checks.
        """
        t0 = clock.now()
        limit = self.time_limit
        deadline = None if limit is None else t0 + limit
        if deadline is not None or self._deadline is not None:
            for backend, _ in self._backends:
                backend.set_deadline(deadline)
        self._deadline = deadline
        lam_g, lam_y, (q, b, lo, hi) = self._evaluate_data(
            u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y
        )
        P_changed = self.form.P_var.size > 0 and not np.array_equal(
            self._P.data[self.form.P_var], self._P_last[self.form.P_var]
        )
        if P_changed:
            self._P_last[self.form.P_var] = self._P.data[self.form.P_var]
            self._Pd = self._P.toarray()
            self._P_version += 1
        # seconds per phase of this step, for the benchmark's overhead split
        self._times = times = {"data": clock.now() - t0, "kkt_reuse": 0.0}
        times.update(solver=0.0, polish=0.0, checks=0.0)
        res, Mg, g, sigma, cost, status, info = self._attempt(0, q, b, lo, hi)
        self._last = None
        if status != "solved" and self._stopped_late:
            # the budget is spent: no second opinion
            status = f"time limit of {limit:g} s reached: {status}"
        elif status != "solved" and len(self._backends) > 1:
            first = (status, info)
            fallback = self._backends[1][0]
            finite = np.isfinite(res.x).all() and np.isfinite(res.w).all()
            if finite and getattr(fallback, "active_set", False):
                # an active-set fallback finishes a near-optimal first answer in a few steps,
                # where its cold start can stop short on an ill-conditioned window
                fallback.warm_start(res.x, res.y, res.w)
            res, Mg, g, sigma, cost, status, info = self._attempt(1, q, b, lo, hi)
            info["primary"] = {"status": first[0], **first[1]}
            info["fallback_solver"] = self.fallback_solver
            if status != "solved" and self._stopped_late:
                # the fallback ran on what was left of the budget and ran out of it
                status = f"time limit of {limit:g} s reached: {status}"
        if status == "solved":
            self._last = _Certified(
                res.x.copy(),
                res.w.copy(),
                q.copy(),
                b.copy(),
                lo.copy(),
                hi.copy(),
                self._params.copy(),
                bool(info.get("polished")),
                info.get("solver", ""),
            )
            self._active = self._polisher.active_sets(res.w, lo, hi)
            primary = self._backends[0][0]
            # answered without the screening, or its failed answer rescued by the polish
            not_its_answer = "fallback_solver" in info or info.get("solver") == REUSED or not res.ok
            if not_its_answer and getattr(primary, "uses_prediction", False):
                # the row screening builds its next working set around the latest solution,
                # also when this step was answered without it (reused active set, fallback)
                primary.warm_start(res.x, res.y, res.w)
        else:
            self._active = None
        N = self.horizon
        u_plan = Mg[self._Msl[2]].reshape(N, self.m)
        if self._bounded_u:
            # the checks allow a violation of check_tol·(channel's max|data|); an actuator none
            u_plan = np.clip(u_plan, self.spec.u_min, self.spec.u_max)
        sol = DeePCSolution(
            u=u_plan,
            y=Mg[self._Msl[3]].reshape(N, self.p),
            g=g,
            sigma_y=np.asarray(sigma).reshape(self.T_ini, self.p),
            cost=float(cost),
            status=status,
            solve_time=clock.now() - t0,
            lambda_g=lam_g,
            lambda_y=lam_y,
            iterations=res.iterations,
            info=info,
        )
        info["times"] = times
        if deadline is not None:
            info["over_time_limit"] = sol.solve_time > limit
        return sol

    def make_step(
        self, u_ini, y_ini, y_ref, u_ref=None, lambda_g=None, lambda_y=None
    ) -> np.ndarray:
        """The input to apply now, ``(m,)``: the first input of the solved plan.

        When the step is not solved the fallback applies: the previous solved plan shifted by
        the number of steps since it was made, clipped to the input bounds; once that plan is
        used up, 0 clipped to the bounds. ``last_solution`` keeps the :class:`DeePCSolution`
        and ``last_step_status`` says ``"solved"`` or ``"<reason> -> fallback"``.

        Parameters
        ----------
        u_ini : array_like (T_ini, m)
            Past inputs ``u_{t-T_ini} .. u_{t-1}``.
        y_ini : array_like (T_ini, p)
            Past outputs ``y_{t-T_ini} .. y_{t-1}``.
        y_ref : array_like (p,) or (horizon, p)
            Output reference.
        u_ref : array_like (m,) or (horizon, m), optional
            Input reference (default 0).
        lambda_g, lambda_y : float, optional
            Override the weights for this call (default: the controller's).

        Returns
        -------
        ndarray, shape (m,)
            The input to apply at this step.
        """
        sol = self.solve(u_ini, y_ini, y_ref, u_ref=u_ref, lambda_g=lambda_g, lambda_y=lambda_y)
        self.last_solution = sol
        lo, hi = self.spec.u_min, self.spec.u_max
        if sol.solved:
            self._plan, self._plan_age = sol.u, 0
            self.last_step_status = "solved"
            return sol.u[0].copy()
        self._plan_age += 1
        if self._plan is not None and self._plan_age < self._plan.shape[0]:
            u0 = np.clip(self._plan[self._plan_age], lo, hi)
        else:
            u0 = np.clip(np.zeros(self.m), lo, hi)
        self.last_step_status = f"{sol.status} -> fallback"
        return u0

    def wrap_backends(self, wrapper: Callable[[object, int], object]) -> None:
        """Replace each QP backend ``b`` by ``wrapper(b, k)`` (``k`` = 0 primary, 1 fallback).

        A hook for instrumentation and fault injection (``tests/faults.py``). The wrapper
        object must provide the :class:`~deepc_casadi.backends.QPBackend` methods ``solve``
        and ``reset`` and a ``name``; it is called from the next :meth:`solve` on, inside the
        guard that turns an exception or a malformed answer into a failed step. A wrapper
        that should keep the ℓ1 row screening's predicted working sets also forwards
        ``uses_prediction``, ``predict`` and ``warm_start``; without them the controller
        treats the backend as one that takes no prediction. One that should keep
        ``time_limit`` working inside the wrapped backend forwards ``set_deadline``;
        without it the wrapped backend has no deadline (never a stale one).

        Parameters
        ----------
        wrapper : callable
            ``wrapper(backend, k) -> backend``, called once per backend with ``k`` = 0 for
            the primary solver and 1 for the fallback.
        """
        for k, entry in enumerate(self._backends):
            entry[0].inner = wrapper(entry[0].inner, k)

    def reset(self) -> None:
        """Forget the fallback plan and the solvers' warm starts (e.g. before a new run)."""
        self._plan, self._plan_age = None, 0
        self.last_solution, self.last_step_status = None, ""
        # the step counter paces the active-set retries: a run must not depend on earlier ones
        self._active, self._reuse_misses, self._step = None, 0, 0
        for backend, _ in self._backends:
            backend.reset()

    def sensitivity(self) -> dict:
        """Derivatives of the last solved plan with respect to the parameters.

        Implicit differentiation of the KKT conditions of the QP at its solution, on the
        active set read from the multipliers (weakly active rows make the solution map only
        piecewise smooth: the derivative is then one-sided). The data Jacobian
        ``∂(P, q, b, l, u)/∂p`` comes from CasADi (the same function that is compiled).

        An answer that was certified without the active-set polish (``polish="auto"`` or
        ``"never"``, or a polish that did not verify) is polished here first: the derivative
        needs the exact active set, which interior-point multipliers (e.g. Clarabel's, nonzero
        on nearly every row) do not give.

        Returns
        -------
        dict
            ``"u"``: ``(horizon·m, n_p)`` Jacobian of ``vec(u_plan)``, ``"y"``:
            ``(horizon·p, n_p)``, ``"g"``: ``(Nc, n_p)``, ``"slices"``: where each parameter
            block (``u_ini``, ``y_ini``, ``y_ref``, ``u_ref``, ``lambda_g``, ``lambda_y``)
            sits among the ``n_p`` columns.

        Raises
        ------
        RuntimeError
            If the last call of :meth:`solve` did not return a solved plan, or its active set
            cannot be verified (the derivative would be wrong).
        """
        if self._last is None:
            raise RuntimeError("sensitivity() needs a preceding solve() with status 'solved'")
        x, w, q, b, lo, hi, prm, polished, solver = self._last
        if not polished:
            pol = self._polisher(self._Pd, q, b, lo, hi, x, w, self._P_version)
            if pol is None:
                raise RuntimeError(
                    "sensitivity() needs the exact active set of the last solution, but the "
                    f"answer of {solver or 'the solver'} was certified without one (its "
                    f"active-set polish did not verify: {self._polisher.last_reason}); "
                    "interior-point solvers such as clarabel leave multipliers on nearly "
                    "every row: use proxqp, daqp or osqp"
                )
            x, _, w = pol
        if self._data_jac is None:
            import casadi as ca

            # the evaluated function: for large affine data its Jacobian is the constant table
            # (the expanded function's took 5 s on the spring)
            psym = symbol_for(self.form.eval_fn)
            out = self.form.eval_fn(psym)
            self._data_jac = ca.Function("deepc_qp_data_jac", [psym], [ca.jacobian(out, psym)])
        # the QP data are affine in the online data: their Jacobian depends on (λ_g, λ_y) only
        key = (float(prm[self._sl["lambda_g"]][0]), float(prm[self._sl["lambda_y"]][0]))
        if self._data_jac_cache[0] != key:
            self._data_jac_cache = (key, self._data_jac(prm).full())
        J = self._data_jac_cache[1]
        s = self.form.out_slices
        n = self.form.n
        # d(P z)/dp from the varying nonzeros of P
        Pc = self._P
        cols = np.repeat(np.arange(n), np.diff(Pc.indptr))
        rows = Pc.indices
        k = self.form.P_var
        dPz = np.zeros((n, J.shape[1]))
        if k.size:
            np.add.at(dPz, rows[k], x[cols[k], None] * J[s["P"]])
        up, dn = self._polisher.active_sets(w, lo, hi)
        rhs = np.vstack([-(dPz + J[s["q"]]), J[s["b"]], J[s["u"]][up], J[s["l"]][dn]])
        dx, _, dw = self._polisher.kkt_solve(self._Pd, w, lo, hi, rhs, self._P_version)
        if self.form.kind == "l1_dual":
            dg = -dw[self.form.extra["g_rows"]]
        else:
            dg = self.form.extra["V"] @ dx[self.form.z_slices["beta"]]
        return {"u": self.spec.Uf @ dg, "y": self.spec.Yf @ dg, "g": dg, "slices": self._sl}

    def _prepare_checks(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Constant arrays of the per-step checks, so a step does few numpy calls."""
        spec = self.spec
        m, p, Ti, N = self.m, self.p, self.T_ini, self.horizon
        # one product M g gives the past-window residuals, the plans and the cost terms
        self._M = np.ascontiguousarray(np.vstack([spec.Up, spec.Yp, spec.Uf, spec.Yf]))
        k1, k2, k3 = m * Ti, (m + p) * Ti, (m + p) * Ti + m * N
        self._Msl = (slice(0, k1), slice(k1, k2), slice(k2, k3), slice(k3, k3 + p * N))
        # reduced forms: M g = (M V) β, a 56 x r product instead of 56 x Nc
        self._MV = self._M @ self.form.extra["V"] if "V" in self.form.extra else None
        self._Qb = np.kron(np.eye(N), spec.Q)
        self._Rb = np.kron(np.eye(N), spec.R)
        ulo, uhi, ylo, yhi = self._horizon_bounds
        self._plan_lo = np.concatenate([ulo, ylo])
        self._plan_hi = np.concatenate([uhi, yhi])
        self._plan_bounded = bool(np.any(np.isfinite(self._plan_lo) | np.isfinite(self._plan_hi)))
        # the data scale of each row's channel: a channel in units 1e5 times smaller than
        # another is checked in its own units (a tolerance of check_tol·max|data| let an
        # output bound be violated by 21 % of that output's range)
        u_sc = np.maximum(np.abs(self.u_data).max(axis=0), 1e-12 * self._scale)
        y_sc = np.maximum(np.abs(self.y_data).max(axis=0), 1e-12 * self._scale)
        self._eq_scale = np.concatenate([np.tile(u_sc, Ti), np.tile(y_sc, Ti)])
        # a bound far outside the data is met to its own size
        lim = [np.where(np.isfinite(v), np.abs(v), 0.0) for v in (self._plan_lo, self._plan_hi)]
        plan_sc = np.concatenate([np.tile(u_sc, N), np.tile(y_sc, N)])
        self._plan_scale = np.maximum(plan_sc, np.maximum(*lim))
        # rows with a missing side (their multiplier must not point at it)
        self._no_hi = np.flatnonzero(~self._fin_hi)
        self._no_lo = np.flatnonzero(~self._fin_lo)
        self._has_eq = self.form.n_eq > 0

    def _attempt(self, k: int, q, b, lo, hi):
        """Solve with backend ``k`` (0 primary, 1 fallback), polish, recover, check."""
        backend, seen = self._backends[k]
        self._step += k == 0
        predicts = getattr(backend, "uses_prediction", False)
        if (
            k == 0
            and self.reuse_active_set
            and self._active is not None
            and self.polish != "never"
            # after two misses in a row (an active set that moves every step), try only
            # every 8th step: a miss costs a KKT solve. A backend that picks its working set
            # from the missed point (the ℓ1 row screening) gets it every step.
            and (self._reuse_misses < 2 or self._step % 8 == 0 or predicts)
        ):
            t0 = time.perf_counter()
            pol = self._polisher(
                self._Pd, q, b, lo, hi, None, None, self._P_version, active=self._active
            )
            t_kkt = time.perf_counter() - t0
            self._times["kkt_reuse"] += t_kkt
            if pol is not None:
                res = BackendResult(pol[0], pol[1], pol[2], True, "active set of the last step")
                out = self._evaluate(res, q, b, lo, hi, True)
                if out[4] == "solved":
                    self._reuse_misses = 0
                    info = out[5]
                    info.update(polished=True, solver=REUSED, solver_time=t_kkt)
                    return (res, *out[:5], info)
            self._reuse_misses += 1
            if predicts and self._polisher.last_point is not None:
                backend.predict(*self._polisher.last_point)
        t0 = time.perf_counter()
        res = backend.solve(self._P, seen != self._P_version, q, b, lo, hi)
        t_solver = time.perf_counter() - t0
        self._times["solver"] += t_solver
        self._backends[k][1] = self._P_version
        raw = (res.x, res.y, res.w)
        polished = False
        if self.polish == "always" or (self.polish == "auto" and self.reg_y == "l1"):
            # with an ℓ1 slack the raw answers carry σ ≈ 1e-13 instead of 0, which λ_y turns
            # into a visible cost error: polish first
            polished = self._polish(res, q, b, lo, hi)
        Mg, g, sigma, cost, status, info = self._evaluate(res, q, b, lo, hi, polished)
        retry = status != "solved" and self.polish == "auto" and not polished
        if retry and self._polish(res, q, b, lo, hi):
            # the answer as returned failed a check: its active-set solution may not
            second = self._evaluate(res, q, b, lo, hi, True)
            if second[4] == "solved":
                Mg, g, sigma, cost, status, info = second
                polished = True
            else:
                res.x, res.y, res.w = raw
        info["polished"] = polished
        info["solver"] = backend.name
        info["solver_time"] = t_solver
        # decided once: solve() reads the same answer ("time limit reached", no fallback), so
        # a solver that stopped just before the deadline is not reset and then reported late
        self._stopped_late = status != "solved" and self._late()
        if status != "solved" and not self._stopped_late:
            # a wrong answer must not seed the next one; one stopped by the time limit keeps
            # its warm start (a reset would make the next step a full, slow solve)
            backend.reset()
        return res, Mg, g, sigma, cost, status, info

    def _late(self) -> bool:
        """Whether this step's time budget is spent."""
        return self._deadline is not None and clock.now() > self._deadline

    def _stationarity_gap(self, stat, x, w, Cx, lo, hi) -> float:
        """What a stationarity residual ``stat = Px + q + Aᵀy + Cᵀw`` adds to the primal gap.

        Weak duality: for every feasible z, J(z) >= L(z), so ``J(x) - J* <= J(x) - min L``,
        which is the complementarity, ``|y·(Ax - b)|`` and ``L(x) - min L = ½ statᵀP⁻¹stat``.
        Variables without curvature (an ℓ1 slack) that a single row bounds take their residual
        into that row's multiplier instead, which changes its complementarity term by an exact
        amount; the rest costs ``½ s_Rᵀ P_RR⁻¹ s_R`` on the block with curvature. Where neither
        applies (a flat variable without a bound row, a multiplier that would point at a
        missing side, or ``P_RR`` without a Cholesky factor) the first-order estimate
        ``2|stat_i||x_i|`` is used.
        """
        flat_bounded, rows, coefs, first_order, R, cho = self._stationarity_structure()
        first_order = first_order.copy()
        extra = 0.0
        if flat_bounded.size:
            w_old = w[rows]
            w_new = w_old - stat[flat_bounded] / coefs
            fh, fl = self._fin_hi[rows], self._fin_lo[rows]
            valid = (fh | (w_new <= 0.0)) & (fl | (w_new >= 0.0))
            up = np.where(fh, np.abs(hi[rows] - Cx[rows]), 0.0)
            dn = np.where(fl, np.abs(Cx[rows] - lo[rows]), 0.0)

            def comp(v):
                return np.maximum(v, 0.0) * up + np.maximum(-v, 0.0) * dn

            extra += (comp(w_new) - comp(w_old))[valid].sum()
            first_order[flat_bounded[~valid]] = True
        if cho is not None:
            s_r = stat[R]
            extra += 0.5 * float(s_r @ cho_solve(cho, s_r, check_finite=False))
        return float(extra + 2.0 * (np.abs(stat[first_order]) @ np.abs(x[first_order])))

    def _stationarity_structure(self):
        """Per Hessian version: the flat variables with a single bound row (their rows and
        coefficients), a mask of the variables left to the first-order estimate (flat without
        a bound row; all others when their block has no Cholesky factor), the others and
        that factor (None when it has none)."""
        if self._stat_cache[0] == self._P_version:
            return self._stat_cache[1]
        Pd = self._Pd
        n = Pd.shape[0]
        flat = ~np.any(Pd != 0.0, axis=1)
        row_of = np.full(n, -1)
        coef_of = np.zeros(n)
        # the first single-variable row of each variable
        cols, first = np.unique(self._unit_cols, return_index=True)
        row_of[cols], coef_of[cols] = self._unit_rows[first], self._unit_coefs[first]
        flat_bounded = np.flatnonzero(flat & (row_of >= 0))
        first_order = flat & (row_of < 0)
        R = np.flatnonzero(~flat)
        cho = None
        if R.size:
            try:
                cho = cho_factor(Pd[np.ix_(R, R)], lower=True, check_finite=False)
            except np.linalg.LinAlgError:
                first_order[R] = True
        out = (flat_bounded, row_of[flat_bounded], coef_of[flat_bounded], first_order, R, cho)
        self._stat_cache = (self._P_version, out)
        return out

    def _polish(self, res, q, b, lo, hi) -> bool:
        if not np.all(np.isfinite(res.x)):
            return False
        t0 = time.perf_counter()
        # a step with a budget whose solver gave up: once the budget is spent, no polish at
        # all (a review measured up to 64 ms of it after a 2 ms budget on the spring's ℓ1
        # form, for answers never certified; 7-15 ms after an OSQP stopped by a 0.1 ms
        # budget); before it (a solver stopped by its own limit, as OSQP on a first step), no
        # degenerate active set, whose LU took 4x a 5 ms budget for a point that never
        # verified in the benchmarks
        if not res.ok and self._deadline is not None:
            if self._late() or self._polisher.degenerate(
                self._polisher.active_sets(res.w, lo, hi), res.x.size
            ):
                self._times["polish"] += time.perf_counter() - t0
                return False
        # the extra active-set steps only while a budget lasts (each one a KKT factorization)
        repair = True if self._deadline is None else (lambda: not self._late())
        pol = self._polisher(self._Pd, q, b, lo, hi, res.x, res.w, self._P_version, repair=repair)
        self._times["polish"] += time.perf_counter() - t0
        if pol is None:
            return False
        res.x, res.y, res.w = pol
        return True

    def _evaluate(self, res, q, b, lo, hi, polished):
        """Recover ``(g, σ)``, the DeePC cost and the checks; ``Mg = [Up; Yp; Uf; Yf] g``."""
        t0 = time.perf_counter()
        prm, sl = self._params, self._sl
        if self.form.kind == "l1_dual":
            g = -res.w[self.form.extra["g_rows"]]
            Mg = self._M @ g
        else:
            beta = res.x[self.form.z_slices["beta"]]
            g = self.form.extra["V"] @ beta
            Mg = self._MV @ beta
        s_up, s_yp, s_uf, s_yf = self._Msl
        if self.form.kind == "l1_dual":
            sigma = Mg[s_yp] - prm[sl["y_ini"]]
        elif "sigma" in self.form.z_slices:
            sigma = res.x[self.form.z_slices["sigma"]]
        else:
            sigma = res.x[self.form.z_slices["s_plus"]] - res.x[self.form.z_slices["s_minus"]]
        # a diverged answer (|x| ~ 1e200) overflows here to inf, which the checks reject
        with np.errstate(over="ignore", invalid="ignore"):
            cost = self._cost(Mg, g, sigma, prm, sl, s_yf, s_uf)
        status, info = self._check(res, Mg, g, sigma, q, b, lo, hi, cost, polished)
        self._times["checks"] += time.perf_counter() - t0
        return Mg, g, sigma, cost, status, info

    def _feasible_dual(self, x: np.ndarray, Cx: np.ndarray, rviol: np.ndarray, lo, hi):
        """A feasible ``(ν_f, s)`` near the dual answer ``x``: the gap is taken at ``s·ν_f``.

        ``rviol`` is the rows' violation ``max(Cx - hi, lo - Cx)``. Variables with a row of
        their own (the sign constraints of the bound multipliers, the σ box) are clipped into
        it; the other rows are symmetric boxes, which contain 0, so ``ν_f`` is then scaled by
        the largest ``s <= 1`` that brings every row in. ``s = 0`` (the gap of ν = 0, i.e.
        the cost itself) when that is impossible: a dual with equality rows, or a violated
        row whose bound on that side does not have the sign of the violation.
        """
        if self._has_eq:
            return x, 0.0
        if self._unit_rows.size and rviol[self._unit_rows].max() > 0.0:
            r = self._unit_rows
            x = x.copy()
            x[self._unit_cols] = np.clip(Cx[r], lo[r], hi[r]) / self._unit_coefs
            Cx = self._Cd @ x
        # per row: 1 inside, bound / Cx outside (<= 0 when the bound on that side has the
        # other sign or is 0: no scaling helps); divided only where violated
        ratio = np.ones_like(Cx)
        np.divide(hi, Cx, out=ratio, where=Cx > hi)
        np.divide(lo, Cx, out=ratio, where=Cx < lo)
        s = float(ratio.min())
        return x, s if s > 0.0 else 0.0

    def _cost(self, Mg, g, sigma, prm, sl, s_yf, s_uf) -> float:
        """J(g, σ) of DESIGN §4 from the products already formed (NaN if they are not finite)."""
        cost = np.nan
        if np.isfinite(Mg).all():
            # J(g, σ) of DESIGN §4 from the same products (deepc_cost computes it afresh)
            ey = Mg[s_yf] - prm[sl["y_ref"]]
            eu = Mg[s_uf] - prm[sl["u_ref"]]
            lam_g, lam_y = prm[sl["lambda_g"]][0], prm[sl["lambda_y"]][0]
            if self.reg_g == "l1":
                rg = np.abs(g).sum()
            elif self.reg_g == "l2":
                rg = g @ g
            else:
                h = g - self._phi_basis @ (self._phi_basis.T @ g)
                rg = h @ h
            ry = np.abs(sigma).sum() if self.reg_y == "l1" else sigma @ sigma
            cost = float(ey @ (self._Qb @ ey) + eu @ (self._Rb @ eu) + lam_g * rg + lam_y * ry)
        return cost

    def _check(self, res, Mg, g, sigma, q, b, lo, hi, cost, polished) -> tuple[str, dict]:
        """Independent checks of one answer: DeePC-level feasibility of ``(g, σ)``, the KKT
        residuals of the QP actually solved, and the optimality gap (a certificate for the
        ℓ1 dual, complementarity for the primal forms), all relative to ``check_tol``."""
        info = {"solver_status": res.status}
        if not res.ok and not polished:
            # a failed solve whose active set still gives a verified KKT point is kept: the
            # checks below certify it (gap, residuals) independently of the solver's flag
            return f"solver: {res.status}", info
        x, y, w = res.x, res.y, res.w
        if not (np.isfinite(x).all() and np.isfinite(Mg).all()):
            return "solver: non-finite solution", info
        tol = self.check_tol
        prm, sl = self._params, self._sl
        s_up, s_yp, s_uf, s_yf = self._Msl
        eq = np.concatenate([Mg[s_up] - prm[sl["u_ini"]], Mg[s_yp] - sigma - prm[sl["y_ini"]]])
        eq_res = np.abs(eq).max(initial=0.0)
        info["eq_residual"] = float(eq_res)
        if self._plan_bounded:
            plan = Mg[s_uf.start :]
            over = np.maximum(self._plan_lo - plan, plan - self._plan_hi)
            viol = max(0.0, over.max())
        else:
            viol = 0.0
        info["bound_violation"] = float(viol)
        # each row against check_tol times its channel's data scale, or the size of its
        # window entry (bound) where that is larger: a window far outside the data is met
        # to its own size
        if eq_res > tol * self._eq_scale.min():
            rhs = np.concatenate([prm[sl["u_ini"]], prm[sl["y_ini"]]])
            scale = np.maximum(self._eq_scale, np.abs(rhs))
            k = int(np.argmax(np.abs(eq) / scale))
            if abs(eq[k]) > tol * scale[k]:
                return (
                    f"inaccurate: equality residual {abs(eq[k]):.2e} above {tol * scale[k]:.1e}",
                    info,
                )
        if viol > tol * self._plan_scale.min():
            k = int(np.argmax(over / self._plan_scale))
            if over[k] > tol * self._plan_scale[k]:
                atol = tol * self._plan_scale[k]
                return f"inaccurate: bound violated by {over[k]:.2e} (tolerance {atol:.1e})", info
        # KKT residuals of the QP form actually solved
        Px = self._Pd @ x
        grad = Px + q
        stat = grad + self._CdT @ w
        if self._has_eq:
            stat += self._AdT @ y
        scale = 1.0 + max(np.abs(grad).max(initial=0.0), np.abs(q).max(initial=0.0))
        dres = float(np.abs(stat).max(initial=0.0)) / scale
        info["dual_residual"] = dres
        if dres > tol:
            return f"inaccurate: KKT stationarity residual {dres:.2e} above {tol:g}", info
        Cx = self._Cd @ x
        # inf - finite stays inf: the rows' violation without masks
        rviol = np.maximum(Cx - hi, lo - Cx)
        pviol = max(0.0, rviol.max(initial=0.0))
        bscale = 1.0 + np.abs(hi[self._fin_hi]).max(initial=0.0)
        info["row_violation"] = float(pviol)
        if pviol > tol * bscale:
            return f"inaccurate: QP row violation {pviol:.2e}", info
        # a multiplier on a side without bound is a sign error of the dual
        wrong = max(
            np.max(w[self._no_hi], initial=0.0) if self._no_hi.size else 0.0,
            np.max(-w[self._no_lo], initial=0.0) if self._no_lo.size else 0.0,
        )
        if wrong > tol * scale:
            return f"inaccurate: multiplier {wrong:.2e} on an unbounded side", info
        if not np.isfinite(cost):
            return "inaccurate: non-finite cost", info
        if self.form.kind == "l1_dual":
            # certificate: J(g) minus the dual bound -ψ*(ν) is the optimality gap. The bound
            # holds only at a feasible ν: the row check above is absolute, and at λ_g = 1e-8 a
            # ν 2 % outside |Mᵀν| <= λ_g passed it with a "gap" of 1e-15 on a cost 7e-4 too
            # high. So ν is scaled into the feasible set first (0 is feasible: the rows are
            # symmetric boxes and sign constraints), which makes the bound rigorous.
            xf, s = (x, 1.0) if pviol == 0.0 else self._feasible_dual(x, Cx, rviol, lo, hi)
            Pxf = Px if xf is x else self._Pd @ xf
            gap = (cost + 0.5 * s * s * (xf @ Pxf) + s * (q @ xf)) / max(abs(cost), 1e-300)
        else:
            # Lagrangian gap of the primal QP (stationarity holds): the complementarity of the
            # inequality rows plus y·(Ax - b). The equality multipliers are O(λ_y), and the
            # second term is what an equality residual costs: a polished DAQP answer on a
            # degenerate active set (noise-free data, λ_y = 1e5) kept a residual of 2e-10,
            # passed every other check, and was 1.3e-4 above the optimum, which this term
            # (2e-4) reports. Its own round-off (1e3 ulps of the products) is the smallest J
            # it is measured against: at J* = 0 (Q = R = 0) it would be 300 times J
            fh, fl = self._fin_hi, self._fin_lo
            comp = np.maximum(w[fh], 0.0) @ np.abs(hi[fh] - Cx[fh]) + np.maximum(
                -w[fl], 0.0
            ) @ np.abs(Cx[fl] - lo[fl])
            if self._has_eq:
                comp += abs(y @ (self._Ad @ x - b))
            # what the stationarity residual can still hide: with a rank-deficient R a
            # residual of 3e-9 of the gradient's scale passed its check and left answers
            # 3e-4..7e-4 above the optimum (only worth computing above round-off, 1e3 ulps of
            # the gradient's scale: dres is max|stat| / scale)
            if dres > 2.2e-13:
                comp += self._stationarity_gap(stat, x, w, Cx, lo, hi)
            gap = comp / max(abs(cost), 1e-300)
            if gap > tol and self._has_eq:  # the floor matters only for a failing gap
                ulps = np.abs(y) @ (self._Ad_abs @ np.abs(x) + np.abs(b))
                gap = comp / max(abs(cost), 2.2e-13 * ulps / tol, 1e-300)
        info["gap"] = float(gap)
        if not (-tol <= gap <= tol):
            return f"inaccurate: optimality gap {gap:.2e} above {tol:g}", info
        return "solved", info
