"""The DeePC controller: build once, then ``solve`` (or ``make_step``) every control step.

Read top to bottom: the solution type, the constructor, the public API (``solve``,
``make_step``, ``sensitivity``, ``to_function``, ``export_c``, ...), then the step
(parameters -> generated C -> backend -> polish -> checks). The QP form
(:mod:`deepc_casadi.forms`) recovers ``g`` and certifies the gap; :mod:`deepc_casadi.checks`
decides whether an answer is certified; :mod:`deepc_casadi.settings` holds the step's settings.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable

import numpy as np

from . import clock, validation
from .backends import BackendResult, make_backend
from .backends.guard import GuardedBackend
from .checks import AnswerChecker, Outcome, Verdict
from .codegen import CompiledFunction, compile_function
from .forms import QPForm, form_for
from .hankel import as_signal, check_persistency, hankel
from .lowrank import _deepc_low_rank
from .parameters import Parameters
from .polish import ActiveSetPolisher
from .problem import DeePCCost, ProblemSpec, symbol_for
from .settings import SolverSettings, polish_mode
from .solution import Attempt, Certified, DeePCSolution

__all__ = ["DeePC", "DeePCSolution", "Outcome"]

#: ``info["solver"]`` of a step answered by the KKT solve of the previous active set
REUSED = "reused active set"
REG_Y = ("l1", "l2")
# the constructor arguments validation.check_deepc_args looks at (the others are checked
# where they are stored: the weights' setters and SolverSettings)
_CHECKED = (
    "u_data y_data T_ini horizon u_min u_max y_min y_max solver solver_options order codegen "
    "fallback_solver"
).split()


def _rebuild(cls, args: dict, attrs: dict):
    """A controller built again from its constructor arguments (see ``DeePC.__reduce__``)."""
    ctrl = cls(**args)
    for k, v in attrs.items():
        setattr(ctrl, k, v)
    return ctrl


class DeePC:
    """Data-enabled Predictive Control built in CasADi (the problem: docs/problem.md).

    ``min_g,σ  Σ_k ‖y_k - r_k‖²_Q + ‖u_k - u_r,k‖²_R + λ_g reg_g(g) + λ_y reg_y(σ_y)``
    subject to ``Up g = u_ini``, ``Yp g = y_ini + σ_y``, ``u = Uf g``, ``y = Yf g`` and the
    optional box bounds. The QP is written once in CasADi with ``(u_ini, y_ini, y_ref, u_ref,
    λ_g, λ_y)`` as parameters; its parameter-dependent data are generated as C, compiled and
    cached; each :meth:`solve` evaluates that code into preallocated arrays and calls a
    persistent, warm-started QP solver.

    Formulations (both exact, :mod:`deepc_casadi.forms`): ``reg_g="l1"`` is solved through
    its Fenchel dual (constant Hessian and constraints, λ_g only in the row bounds), ``"l2"``
    and ``"projection"`` in the row space of the data (``g = Vβ``, ``rank ≤ (m+p)L``
    variables).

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
        ``"proxqp"`` (default), ``"osqp"``, ``"daqp"`` or any other ``qpsolvers`` name
        (speeds per form: docs/performance.md).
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
    check_tol : float, optional
        Relative tolerance of the solution checks (default 1e-6, :class:`SolverSettings`).
    fallback_solver : str or None
        Solver asked for a second opinion when the first answer fails its checks; the
        outcome of both is kept in ``DeePCSolution.info``. ``"auto"`` (default) is
        ``"daqp"``, an active-set solver that handles the degenerate ℓ1 dual well, and
        ``"proxqp"`` when DAQP is the solver itself (its success flag is sometimes wrong on
        the ℓ1 dual, docs/problem.md). ``None`` disables it, and so does the solver's own
        name.
    polish : {"auto", "always", "never"} or bool, optional
        Refine a solver answer on its active set, kept only when it verifies (default
        ``"always"``; :class:`~deepc_casadi.settings.SolverSettings`).
    time_limit : float, optional
        Wall-clock budget of one :meth:`solve` in seconds (default None: no budget). A
        proxsuite solve cannot be stopped midway, so the budget acts between attempts: once
        it is spent, no further working-set round of the ℓ1 screening, no full-problem
        solve, no polish and no fallback solver is started; OSQP and DAQP get the time left
        as their own limit. A step that ends without a certified answer reports ``status``
        ``"time limit ..."`` (``simulate`` then applies the fallback input); a certified
        answer is kept even when it came late (``info["over_time_limit"]``). Steps then
        depend on the wall clock: leave it None while a tuner trains on closed-loop episodes.
    settings : SolverSettings, optional
        All settings of the step at once; ``check_tol``, ``polish`` and ``time_limit``
        given as keywords override its fields.

    Notes
    -----
    A controller can be pickled (``multiprocessing``, joblib) and deep-copied: the copy is
    built again from the constructor arguments, the current ``lambda_g``, ``lambda_y`` and
    ``settings`` (its compiled library comes from the disk cache), and starts like a new
    controller, without warm starts, the last plan or wrappers installed by
    :meth:`wrap_backends`.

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
        check_tol: float | None = None,
        polish: bool | str | None = None,
        fallback_solver: str | None = "auto",
        time_limit: float | None = None,
        settings: SolverSettings | None = None,
    ) -> None:
        # what a pickled or deep-copied controller is rebuilt from (__reduce__); copies: the
        # caller's arrays may change later
        self._init_args = {
            k: copy.deepcopy(v)
            for k, v in locals().items()
            if k not in ("self", "__class__", "u_data", "y_data")
        }
        validation.check_deepc_args(**{k: v for k, v in locals().items() if k in _CHECKED})
        if settings is not None and not isinstance(settings, SolverSettings):
            raise TypeError(f"settings must be a SolverSettings or None, got {settings!r}")
        form_cls = form_for(reg_g)
        if reg_y not in REG_Y:
            raise ValueError(f"reg_y must be one of {REG_Y}, got {reg_y!r}")
        u = as_signal(u_data, "u_data")
        y = as_signal(y_data, "y_data")
        T, m = u.shape
        p = y.shape[1]
        L = int(T_ini) + int(horizon)
        check_persistency(u, L, order)
        given = {"check_tol": check_tol, "polish": polish, "time_limit": time_limit}
        given = {k: v for k, v in given.items() if v is not None}
        self.settings = (settings or SolverSettings()).replace(**given)

        self.m, self.p, self.T_ini, self.horizon = m, p, int(T_ini), int(horizon)
        # the data the controller was built on (read-only: a copy is rebuilt from them)
        self.u_data, self.y_data = u.copy(), y.copy()
        self.u_data.setflags(write=False)
        self.y_data.setflags(write=False)
        self.lambda_g, self.lambda_y = lambda_g, lambda_y  # checked by their setters
        self.reg_g, self.reg_y = reg_g, reg_y
        self.solver = solver
        # the paper's low-rank step: the Hankel blocks are built from the approximated data
        self.low_rank = _deepc_low_rank(u, y, L, hankel_rank, order)
        if self.low_rank is not None:
            Up, Yp, Uf, Yf = self._hankel_blocks(self.low_rank.u, self.low_rank.y)
        else:
            Up, Yp, Uf, Yf = self._hankel_blocks(u, y)
        bound = validation.bound_vector
        self.spec = ProblemSpec(
            Up=Up,
            Yp=Yp,
            Uf=Uf,
            Yf=Yf,
            m=m,
            p=p,
            T_ini=self.T_ini,
            N=self.horizon,
            Q=validation.weight_matrix(Q, p, "Q"),
            R=validation.weight_matrix(R, m, "R"),
            reg_g=reg_g,
            reg_y=reg_y,
            u_min=bound(u_min, m, "u_min", -1),
            u_max=bound(u_max, m, "u_max", +1),
            y_min=bound(y_min, p, "y_min", -1),
            y_max=bound(y_max, p, "y_max", +1),
        )
        self.Nc = self.spec.Nc
        self.form: QPForm = form_cls(self.spec)
        self._cost = DeePCCost(self.spec)
        self.evaluator: CompiledFunction = (
            compile_function(self.form.eval_fn)
            if codegen
            else CompiledFunction.virtual_machine(self.form.eval_fn)
        )
        self._params = self.evaluator.arg
        self._param_writer = Parameters(self._params, self.spec)
        self._sl = self.spec.param_slices()
        if fallback_solver == "auto":
            fallback_solver = "proxqp" if solver == "daqp" else "daqp"
        #: the fallback solver in use (None: none)
        self.fallback_solver = fallback_solver if fallback_solver != solver else None
        self._setup_step(solver_options)

    def _hankel_blocks(self, u: np.ndarray, y: np.ndarray):
        """``(Up, Yp, Uf, Yf)`` of the data: the depth-``T_ini + horizon`` Hankel matrices
        split into past and future rows."""
        L, Ti = self.T_ini + self.horizon, self.T_ini
        Hu, Hy = hankel(u, L), hankel(y, L)
        return Hu[: self.m * Ti], Hy[: self.p * Ti], Hu[self.m * Ti :], Hy[self.p * Ti :]

    def _setup_step(self, solver_options: dict | None) -> None:
        """Backends set up on the QP at zero data, the polisher and the checker."""
        opts = solver_options
        if opts is not None and "screening" in opts:
            self.settings.screening = bool(opts["screening"])
        elif not self.settings.screening:
            opts = {**(opts or {}), "screening": False}
        self._backends = [[make_backend(self.solver, opts, screen_rows=self.form.screen_rows()), 0]]
        if self.fallback_solver:
            self._backends.append([make_backend(self.fallback_solver), 0])
        self._backends = [[GuardedBackend(b), v] for b, v in self._backends]
        self._deadline = None  # clock.now() deadline of the current step, or None
        self._P = self.form.P.copy()
        self._P_version = 0
        Ti, m, p = self.T_ini, self.m, self.p
        self._param_writer.fill(
            np.zeros((Ti, m)), np.zeros((Ti, p)), np.zeros(p), None, self.lambda_g, self.lambda_y
        )
        q, b, lo, hi = self._unpack(self.evaluator())
        for backend, _ in self._backends:
            backend.setup(
                self._P, q.copy(), self.form.A, b.copy(), self.form.C, lo.copy(), hi.copy()
            )
        self._P_last = self._P.data.copy()
        self._Pd = self._P.toarray()  # dense for the polish and the checks (small forms)
        Cc = self.form.C.tocsr()
        single = np.flatnonzero(np.diff(Cc.indptr) == 1)
        unit_rows = (single, Cc.indices[Cc.indptr[single]], Cc.data[Cc.indptr[single]])
        self._checker = AnswerChecker(
            self.form, self.spec, self.u_data, self.y_data, lo, hi, unit_rows
        )
        self._checker.set_hessian(self._Pd, self._P_version)
        self._polisher = ActiveSetPolisher(self._checker.Ad, self._checker.Cd, unit_rows)
        self._bounded_u = bool(np.any(np.isfinite(self.spec.u_min) | np.isfinite(self.spec.u_max)))
        self._last: Certified | None = None
        self._data_jac, self._data_jac_cache = None, (None, None)
        self._plan, self._plan_age = None, 0
        self.last_solution: DeePCSolution | None = None
        self.last_step_status = ""
        self._active = None  # active set (up, dn) of the last solved step
        self._reuse_misses, self._step = 0, 0

    # ------------------------------------------------------------------ settings
    @property
    def time_limit(self) -> float | None:
        """Wall-clock budget of one :meth:`solve` in seconds, or None (class docstring)."""
        return self.settings.time_limit

    @time_limit.setter
    def time_limit(self, value: float | None) -> None:
        self.settings.time_limit = (
            None if value is None else validation.check_positive(value, "time_limit")
        )

    @property
    def check_tol(self) -> float:
        """Relative tolerance of the answer checks (``settings.check_tol``)."""
        return self.settings.check_tol

    @check_tol.setter
    def check_tol(self, value: float) -> None:
        self.settings.check_tol = validation.check_positive(value, "check_tol")

    @property
    def polish(self) -> str:
        """``"auto"``, ``"always"`` or ``"never"`` (``settings.polish``)."""
        return self.settings.polish

    @polish.setter
    def polish(self, value: bool | str) -> None:
        self.settings.polish = polish_mode(value)

    @property
    def reuse_active_set(self) -> bool:
        """Try the previous solved step's active set first (``settings.reuse_active_set``)."""
        return self.settings.reuse_active_set

    @reuse_active_set.setter
    def reuse_active_set(self, value: bool) -> None:
        self.settings.reuse_active_set = bool(value)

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

    @property
    def codegen_compiled(self) -> bool:
        """True when the QP data are evaluated by the compiled C library."""
        return self.evaluator.compiled

    def __repr__(self) -> str:
        # the settings that decide the problem and its solution, not the data arrays
        data = "compiled C" if self.codegen_compiled else "CasADi VM"
        return (
            f"DeePC(m={self.m}, p={self.p}, T_ini={self.T_ini}, horizon={self.horizon}, "
            f"T={self.u_data.shape[0]} samples (Nc={self.Nc}), reg_g={self.reg_g!r}, "
            f"reg_y={self.reg_y!r}, lambda_g={self.lambda_g:g}, lambda_y={self.lambda_y:g}, "
            f"solver={self.solver!r}, fallback_solver={self.fallback_solver!r}; QP: "
            f"{self.form.label}, {self.form.n} variables, data {data}{self._low_rank_text()})"
        )

    def _low_rank_text(self) -> str:
        lr = self.low_rank
        if lr is None:
            return ""
        how = "estimated" if lr.order_estimated else "given"
        return f"; low-rank data: hankel_rank={lr.rank}, n={lr.order} ({how})"

    def __reduce__(self):
        """Pickled and deep-copied as its constructor arguments and current settings (class
        Notes): solver objects and loaded libraries cannot be pickled themselves."""
        args = dict(self._init_args, u_data=self.u_data, y_data=self.y_data)
        args.update(
            lambda_g=self.lambda_g,
            lambda_y=self.lambda_y,
            check_tol=None,
            polish=None,
            time_limit=None,
            settings=copy.copy(self.settings),
        )
        return (_rebuild, (type(self), args, {}))

    # ------------------------------------------------------------------ public API
    def export_c(
        self,
        directory,
        name: str | None = None,
        solver: str | None = None,
        *,
        solver_options: dict | None = None,
    ) -> dict:
        """Write the QP data (``solver=None``) or a complete controller ``<name>_step`` as
        standalone C (:func:`deepc_casadi.export.export_c`).

        Parameters
        ----------
        directory : str or PathLike
            Target directory (created if missing).
        name : str, optional
            Prefix of the files and C symbols (a C identifier; default ``"deepc_qp"``, or
            ``"deepc"`` with a solver).
        solver : {None, "daqp", "osqp", "qrqp"}
            None writes the QP data only; a solver name writes the whole controller.
        solver_options : dict, optional
            Options of the exported solver, merged into the export's defaults.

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

        kw = {} if solver_options is None else {"solver_options": solver_options}
        return export_c(self, directory, name=name, solver=solver, **kw)

    def to_function(
        self,
        solver: str = "daqp",
        *,
        reference: str = "constant",
        differentiable: bool = True,
        solver_options: dict | None = None,
        name: str = "deepc",
    ):
        """This controller as a ``casadi.Function`` ``(u_ini, y_ini, y_ref, lambda_g) ->
        (u_plan, y_plan)`` on CasADi's ``conic``
        (:func:`deepc_casadi.casadi_function.to_function`).

        Parameters
        ----------
        solver : str
            A CasADi ``conic`` plugin (default ``"daqp"``).
        reference : {"constant", "trajectory"}
            ``y_ref`` as one ``(p, 1)`` output or an ``(N, p)`` trajectory.
        differentiable : bool
            Refuse solvers whose derivatives CasADi gets wrong (True), or disable all
            derivatives (False).
        solver_options : dict, optional
            Merged into the plugin's defaults (one level deep).
        name : str
            Name of the returned Function.

        Returns
        -------
        casadi.Function
            ``(u_ini, y_ini, y_ref, lambda_g) -> (u_plan, y_plan)``.
        """
        from .casadi_function import to_function

        return to_function(
            self,
            solver,
            reference=reference,
            differentiable=differentiable,
            solver_options=solver_options,
            name=name,
        )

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
        limit = self.settings.time_limit
        deadline = None if limit is None else t0 + limit
        if deadline is not None or self._deadline is not None:
            for backend, _ in self._backends:
                backend.set_deadline(deadline)
        self._deadline = deadline
        lam_g, lam_y, (q, b, lo, hi) = self._evaluate_data(
            u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y
        )
        var = self.form.P_var
        if var.size and not np.array_equal(self._P.data[var], self._P_last[var]):
            self._P_last[var] = self._P.data[var]
            self._Pd = self._P.toarray()
            self._P_version += 1
            self._checker.set_hessian(self._Pd, self._P_version)
        # seconds per phase of this step, for the benchmark's overhead split
        times = {"data": clock.now() - t0, "kkt_reuse": 0.0}
        times.update(solver=0.0, polish=0.0, checks=0.0)
        att = self._attempt(0, q, b, lo, hi, times)
        self._last = None
        if not att.verdict.ok and att.stopped_late:
            self._time_out(att, limit)  # the budget is spent: no second opinion
        elif not att.verdict.ok and len(self._backends) > 1:
            first = att.verdict
            fallback, res = self._backends[1][0], att.res
            if getattr(fallback, "active_set", False) and (
                np.isfinite(res.x).all() and np.isfinite(res.w).all()
            ):
                # an active-set fallback finishes a near-optimal first answer in a few steps,
                # where its cold start can stop short on an ill-conditioned window
                fallback.warm_start(res.x, res.y, res.w)
            att = self._attempt(1, q, b, lo, hi, times)
            att.verdict.info["primary"] = {"status": first.reason, **first.info}
            att.verdict.info["fallback_solver"] = self.fallback_solver
            if not att.verdict.ok and att.stopped_late:
                self._time_out(att, limit)  # the fallback ran out of what was left
        if att.verdict.ok:
            self._remember(att, q, b, lo, hi)
        else:
            self._active = None
        return self._solution(att, lam_g, lam_y, t0, times, limit)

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
        if sol.ok:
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
        J = self._data_jacobian(prm)
        s, n, k = self.form.out_slices, self.form.n, self.form.P_var
        # d(P z)/dp from the varying nonzeros of P
        Pc = self._P
        cols = np.repeat(np.arange(n), np.diff(Pc.indptr))
        dPz = np.zeros((n, J.shape[1]))
        if k.size:
            np.add.at(dPz, Pc.indices[k], x[cols[k], None] * J[s["P"]])
        up, dn = self._polisher.active_sets(w, lo, hi)
        rhs = np.vstack([-(dPz + J[s["q"]]), J[s["b"]], J[s["u"]][up], J[s["l"]][dn]])
        dx, _, dw = self._polisher.kkt_solve(self._Pd, w, lo, hi, rhs, self._P_version)
        dg = self.form.g_sensitivity(dx, dw)
        return {"u": self.spec.Uf @ dg, "y": self.spec.Yf @ dg, "g": dg, "slices": self._sl}

    def _data_jacobian(self, prm: np.ndarray) -> np.ndarray:
        """``∂(P_var, q, b, l, u)/∂p`` at ``prm`` (cached per ``(λ_g, λ_y)``: the data are
        affine in the online data)."""
        if self._data_jac is None:
            import casadi as ca

            # the evaluated function: for large affine data its Jacobian is the constant table
            psym = symbol_for(self.form.eval_fn)
            out = self.form.eval_fn(psym)
            self._data_jac = ca.Function("deepc_qp_data_jac", [psym], [ca.jacobian(out, psym)])
        key = (float(prm[self._sl["lambda_g"]][0]), float(prm[self._sl["lambda_y"]][0]))
        if self._data_jac_cache[0] != key:
            self._data_jac_cache = (key, self._data_jac(prm).full())
        return self._data_jac_cache[1]

    # ------------------------------------------------------------------ the step
    def _unpack(self, out: np.ndarray):
        s = self.form.out_slices
        if self.form.P_var.size:
            self._P.data[self.form.P_var] = out[s["P"]]
        return out[s["q"]], out[s["b"]], out[s["l"]], out[s["u"]]

    def _evaluate_data(self, u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y):
        """Check the arguments of one window, fill the parameters and evaluate the QP data:
        ``(λ_g, λ_y, (q, b, lo, hi))`` (views of the evaluator's buffer)."""
        pw = self._param_writer
        lam = pw.fill_fast(
            u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y, self._lambda_g, self._lambda_y
        )
        if lam is not None:
            return lam[0], lam[1], self._unpack(self.evaluator())
        validation.check_solve_args(y_ref, u_ref, lambda_g, lambda_y)
        u_ini = pw.window(u_ini, "u_ini", self.m)
        y_ini = pw.window(y_ini, "y_ini", self.p)
        # check_solve_args has validated the overrides
        lam_g = self.lambda_g if lambda_g is None else float(lambda_g)
        lam_y = self.lambda_y if lambda_y is None else float(lambda_y)
        pw.fill(u_ini, y_ini, y_ref, u_ref, lam_g, lam_y)
        return lam_g, lam_y, self._unpack(self.evaluator())

    def _attempt(self, k: int, q, b, lo, hi, times: dict) -> Attempt:
        """Solve with backend ``k`` (0 primary, 1 fallback), polish, recover, check."""
        backend, seen = self._backends[k]
        self._step += k == 0
        if k == 0:
            reused = self._reuse(backend, q, b, lo, hi, times)
            if reused is not None:
                return reused
        t0 = time.perf_counter()
        res = backend.solve(self._P, seen != self._P_version, q, b, lo, hi)
        t_solver = time.perf_counter() - t0
        times["solver"] += t_solver
        self._backends[k][1] = self._P_version
        raw = (res.x, res.y, res.w)
        polished = False
        pol = self.settings.polish
        if pol == "always" or (pol == "auto" and self.reg_y == "l1"):
            # an ℓ1 slack's raw σ ≈ 1e-13 instead of 0 is a visible cost error at λ_y
            polished = self._polish(res, q, b, lo, hi, times)
        att = self._evaluate(res, q, b, lo, hi, polished, times)
        if (
            not att.verdict.ok
            and pol == "auto"
            and not polished
            and self._polish(res, q, b, lo, hi, times)
        ):
            # the answer as returned failed a check: its active-set solution may not
            second = self._evaluate(res, q, b, lo, hi, True, times)
            if second.verdict.ok:
                att, polished = second, True
            else:
                res.x, res.y, res.w = raw
        att.verdict.info.update(polished=polished, solver=backend.name, solver_time=t_solver)
        # decided once, here: a solver that stopped just before the deadline is not reset
        # and then reported late
        att.stopped_late = not att.verdict.ok and self._late()
        if not att.verdict.ok and not att.stopped_late:
            # a wrong answer must not seed the next one; one stopped by the time limit keeps
            # its warm start (a reset would make the next step a full, slow solve)
            backend.reset()
        return att

    def _reuse(self, backend, q, b, lo, hi, times: dict) -> Attempt | None:
        """The previous solved step's active set, when its KKT point passes every check."""
        st = self.settings
        predicts = getattr(backend, "uses_prediction", False)
        if not (
            st.reuse_active_set
            and self._active is not None
            and st.polish != "never"
            # after a few misses in a row (an active set that moves every step) try only every
            # few steps (a miss costs a KKT solve); the row screening learns from a miss
            and (
                self._reuse_misses < st.reuse_max_misses
                or self._step % st.reuse_retry_every == 0
                or predicts
            )
        ):
            return None
        t0 = time.perf_counter()
        pol = self._polisher(
            self._Pd, q, b, lo, hi, None, None, self._P_version, active=self._active
        )
        t_kkt = time.perf_counter() - t0
        times["kkt_reuse"] += t_kkt
        if pol is not None:
            res = BackendResult(pol[0], pol[1], pol[2], True, "active set of the last step")
            att = self._evaluate(res, q, b, lo, hi, True, times)
            if att.verdict.ok:
                self._reuse_misses = 0
                att.verdict.info.update(polished=True, solver=REUSED, solver_time=t_kkt)
                return att
        self._reuse_misses += 1
        if predicts and self._polisher.last_point is not None:
            backend.predict(*self._polisher.last_point)
        return None

    def _late(self) -> bool:
        """Whether this step's time budget is spent."""
        return self._deadline is not None and clock.now() > self._deadline

    def _time_out(self, att: Attempt, limit: float) -> None:
        v = att.verdict
        reason = f"time limit of {limit:g} s reached: {v.reason}"
        att.verdict = Verdict(Outcome.TIME_LIMIT, reason, v.info)

    def _polish(self, res, q, b, lo, hi, times: dict) -> bool:
        if not np.all(np.isfinite(res.x)):
            return False
        t0 = time.perf_counter()
        # with a budget and a failed answer: no polish once it is spent, nor on a degenerate
        # active set (its regularized LU can cost several budgets for a point seldom verified)
        if not res.ok and self._deadline is not None:
            if self._late() or self._polisher.degenerate(
                self._polisher.active_sets(res.w, lo, hi), res.x.size
            ):
                times["polish"] += time.perf_counter() - t0
                return False
        # the extra active-set steps only while a budget lasts (each one a KKT factorization)
        repair = True if self._deadline is None else (lambda: not self._late())
        pol = self._polisher(self._Pd, q, b, lo, hi, res.x, res.w, self._P_version, repair=repair)
        times["polish"] += time.perf_counter() - t0
        if pol is None:
            return False
        res.x, res.y, res.w = pol
        return True

    def _evaluate(self, res, q, b, lo, hi, polished, times: dict) -> Attempt:
        """Recover ``(g, σ)`` through the form, the DeePC cost and the checks."""
        t0 = time.perf_counter()
        prm, sl = self._params, self._sl
        Mg, g, sigma = self.form.recover(res.x, res.w, prm, sl)
        cost = self._cost(Mg, g, sigma, prm, sl)
        verdict = self._checker.check(
            self.form, res, Mg, sigma, q, b, lo, hi, cost, polished, prm, sl, self.check_tol
        )
        times["checks"] += time.perf_counter() - t0
        return Attempt(res, Mg, g, sigma, cost, verdict)

    def _remember(self, att: Attempt, q, b, lo, hi) -> None:
        """Keep a certified answer: for :meth:`sensitivity`, the next step's active-set reuse
        and the row screening's next working set."""
        res, info = att.res, att.verdict.info
        self._last = Certified(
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
            # the row screening builds its next working set around the latest solution
            primary.warm_start(res.x, res.y, res.w)

    def _solution(self, att: Attempt, lam_g, lam_y, t0, times, limit) -> DeePCSolution:
        N, chk = self.horizon, self._checker
        u_plan = att.Mg[chk.Msl[2]].reshape(N, self.m)
        if self._bounded_u:
            # the checks allow a violation of check_tol·(channel's max|data|); an actuator none
            u_plan = np.clip(u_plan, self.spec.u_min, self.spec.u_max)
        v = att.verdict
        sol = DeePCSolution(
            u=u_plan,
            y=att.Mg[chk.Msl[3]].reshape(N, self.p),
            g=att.g,
            sigma_y=np.asarray(att.sigma).reshape(self.T_ini, self.p),
            cost=float(att.cost),
            status=v.reason,
            solve_time=clock.now() - t0,
            lambda_g=lam_g,
            lambda_y=lam_y,
            iterations=att.res.iterations,
            info=v.info,
            outcome=v.outcome,
        )
        v.info["times"] = times
        if limit is not None:
            v.info["over_time_limit"] = sol.solve_time > limit
        return sol
