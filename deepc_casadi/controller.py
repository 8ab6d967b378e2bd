"""The DeePC controller: build once, then ``solve`` (or ``make_step``) every control step.

The constructor, the public API, then the step's entry (parameters -> generated C data ->
:class:`~deepc_casadi.step.Stepper`: backends, polish, form, checks); docs/architecture.md.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np

from . import clock, validation
from .backends import make_backend
from .backends.guard import GuardedBackend
from .checks import Outcome
from .codegen import CompiledFunction, compile_function
from .concurrency import serialized
from .forms import QPForm, form_for
from .general import build_spec
from .hankel import as_signal, check_persistency
from .lowrank import _deepc_low_rank
from .online import OnlineDataMixin
from .parameters import Parameters
from .polish import ActiveSetPolisher
from .settings import SolverSettings, setting, settings_slot
from .solution import DeePCSolution
from .step import REUSED, Stepper

__all__ = ["DeePC", "DeePCSolution", "Outcome", "REUSED"]

REG_Y = ("l1", "l2")
# what check_deepc_args reads (the weights' setters and SolverSettings check the others)
_CHECKED = (
    "u_data y_data T_ini horizon u_min u_max y_min y_max solver solver_options order codegen "
    "fallback_solver"
).split() + list(validation.TERM_DEFAULTS)


def _rebuild(cls, args: dict, attrs: dict):
    """A controller built again from its constructor arguments (see ``DeePC.__reduce__``)."""
    ctrl = cls(**args)
    for k, v in attrs.items():
        setattr(ctrl, k, v)
    return ctrl


class DeePC(OnlineDataMixin):
    """Data-enabled Predictive Control built in CasADi (the problem: docs/problem.md).

    ``min_g,σ  Σ_k ‖y_k - r_k‖²_Q + ‖u_k - u_r,k‖²_R + λ_g reg_g(g) + λ_y reg_y(σ_y)``
    subject to ``Up g = u_ini``, ``Yp g = y_ini + σ_y``, ``u = Uf g``, ``y = Yf g`` and the
    optional box bounds. The QP is written once in CasADi with ``(u_ini, y_ini, y_ref, u_ref,
    λ_g, λ_y)`` as parameters; its parameter-dependent data are generated as C, compiled and
    cached; each :meth:`solve` evaluates that code into preallocated arrays and calls a
    persistent, warm-started QP solver.

    The QP forms (exact, :mod:`deepc_casadi.forms`): ``reg_g="l1"`` through its Fenchel
    dual, ``"l2"`` and ``"projection"`` in the row space of the data (``g = Vβ``); with the
    general terms the primal forms (``g = Vβ``, or ``g`` itself).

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
        ``lambda_y=None``: the past window is hard, ``Yp g = y_ini``.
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
        The S-DeePC paper's low-rank step (docs/problem.md): the Hankel blocks are built
        from nearby outputs whose depth-``T_ini + horizon`` Hankel matrix has this rank
        (``"auto"``: ``m·L + n``; :func:`deepc_casadi.lowrank.low_rank_approximation`).
        Default None: the raw data. The result is attribute ``low_rank``.
    codegen : bool
        Compile the QP data to C (default); False evaluates with CasADi's VM.
    check_tol : float, optional
        Relative tolerance of the solution checks (default 1e-6, :class:`SolverSettings`).
    fallback_solver : str or None
        Solver asked for a second opinion when the first answer fails its checks (both
        outcomes in ``DeePCSolution.info``). ``"auto"`` (default): ``"daqp"``, or
        ``"proxqp"`` when DAQP is the solver itself (docs/problem.md). ``None`` disables it.
    polish : {"auto", "always", "never"} or bool, optional
        Refine a solver answer on its active set, kept only when it verifies (default
        ``"always"``; :class:`~deepc_casadi.settings.SolverSettings`).
    time_limit : float, optional
        Wall-clock budget of one :meth:`solve` in seconds (default None; what stops when it
        is spent: :class:`~deepc_casadi.settings.SolverSettings`). A step without a
        certified answer in time reports ``status`` ``"time limit ..."``.
    settings : SolverSettings, optional
        All settings of the step at once; ``check_tol``, ``polish`` and ``time_limit``
        given as keywords override its fields.
    R_delta, du_min, du_max, y_bounds, lambda_s, lambda_u, reg_u, lambda_proj, \
terminal_steps, extra_cost, extra_constraints, params, per_call_bounds
        The general problem's terms (docs/problem.md: shapes, units, defaults): input-rate
        weight and limits, soft output bounds, a ``u_ini`` slack, ``λ_proj‖(I - Π)g‖²``,
        pinned terminal steps, the user's convex quadratic cost and affine constraints
        ``e <= 0`` of ``(u (N, m), y (N, p), g)`` with parameters, per-call bounds.

    Notes
    -----
    Pickled and deep-copied as its constructor arguments, ``lambda_g``, ``lambda_y`` and
    ``settings`` (the library from the disk cache): a copy starts without warm starts, last
    plan or :meth:`wrap_backends` wrappers. Thread- and fork-safe: the per-step methods hold
    the controller's lock (:mod:`deepc_casadi.concurrency`; docs/reliability.md).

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
        R_delta=None,
        du_min=None,
        du_max=None,
        y_bounds: str = "hard",
        lambda_s: float = 1e4,
        lambda_u: float | None = None,
        reg_u: str = "l1",
        lambda_proj: float = 0.0,
        terminal_steps: int = 0,
        extra_cost: Callable | None = None,
        extra_constraints: Callable | None = None,
        params: dict | None = None,
        per_call_bounds: bool = False,
    ) -> None:
        # copies (the caller's arrays may change) that __reduce__ rebuilds a controller from
        self._init_args = {
            k: copy.deepcopy(v)
            for k, v in locals().items()
            if k not in ("self", "__class__", "u_data", "y_data")
        }
        validation.check_deepc_args(**{k: v for k, v in locals().items() if k in _CHECKED})
        if settings is not None and not isinstance(settings, SolverSettings):
            raise TypeError(f"settings must be a SolverSettings or None, got {settings!r}")
        form_for(reg_g)  # refuses an unknown reg_g before any work
        terms = {k: v for k, v in locals().items() if k in validation.TERM_DEFAULTS}
        if reg_y not in REG_Y:
            raise ValueError(f"reg_y must be one of {REG_Y}, got {reg_y!r}")
        u, y = as_signal(u_data, "u_data"), as_signal(y_data, "y_data")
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
        data = (u, y) if self.low_rank is None else (self.low_rank.u, self.low_rank.y)
        sizes, bounds = (m, p, self.T_ini, self.horizon), (u_min, u_max, y_min, y_max)
        self.spec = build_spec(data, sizes, (Q, R), reg_g, reg_y, bounds, lambda_y, terms)
        self.Nc = self.spec.Nc
        self.form: QPForm = form_for(self.spec)(self.spec)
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

    def _setup_step(self, solver_options: dict | None) -> None:
        """Backends set up on the QP at zero data, and the step's machinery."""
        opts = self.form.solver_options(self.solver, solver_options)
        if opts is not None and "screening" in opts:
            self.settings.screening = bool(opts["screening"])
        elif not self.settings.screening:
            opts = {**(opts or {}), "screening": False}
        backends = [[make_backend(self.solver, opts, screen_rows=self.form.screen_rows()), 0]]
        if fb := self.fallback_solver:
            backends.append([make_backend(fb, self.form.solver_options(fb, None)), 0])
        backends = [[GuardedBackend(b), v] for b, v in backends]
        self._P = self.form.P.copy()
        Ti, m, p = self.T_ini, self.m, self.p
        self._param_writer.fill(
            np.zeros((Ti, m)), np.zeros((Ti, p)), np.zeros(p), None, self.lambda_g, self.lambda_y
        )
        q, b, lo, hi = self._unpack(self.evaluator())
        for backend, _ in backends:
            backend.setup(
                self._P, q.copy(), self.form.A, b.copy(), self.form.C, lo.copy(), hi.copy()
            )
        self._stepper = Stepper(
            self.form, self.settings, self._params, self._sl, self._P, backends, lo, hi,
            self.u_data, self.y_data, self.fallback_solver,
        )  # fmt: skip
        self._plan, self._plan_age = None, 0
        self.last_solution: DeePCSolution | None = None
        self.last_step_status = ""

    # the step's state, for instrumentation and the tests
    _backends = property(lambda self: self._stepper.backends)
    _last = property(lambda self: self._stepper.last)
    _checker = property(lambda self: self._stepper.checker)

    @property
    def _polisher(self) -> ActiveSetPolisher:
        return self._stepper.polisher

    @_polisher.setter
    def _polisher(self, value) -> None:
        self._stepper.polisher = value

    # ------------------------------------------------------------------ settings
    # the step's settings, checked and written under the lock (not in the middle of a step)
    settings = settings_slot()
    time_limit = setting(
        "time_limit", "Wall-clock budget of one :meth:`solve` in seconds, or None."
    )
    check_tol = setting("check_tol", "Relative tolerance of the answer checks.")
    polish = setting("polish", '``"auto"``, ``"always"`` or ``"never"``.')
    reuse_active_set = setting("reuse_active_set", "Try the previous step's active set first.")

    @property
    def lambda_g(self) -> float:
        """λ_g that :meth:`solve` uses when the call gives none (finite, > 0; checked when set)."""
        return self._lambda_g

    @lambda_g.setter
    @serialized
    def lambda_g(self, value: float) -> None:
        self._lambda_g = validation.check_positive(value, "lambda_g")

    @property
    def lambda_y(self) -> float:
        """λ_y that :meth:`solve` uses when the call gives none (finite, > 0; checked when set)."""
        return self._lambda_y

    @lambda_y.setter
    @serialized
    def lambda_y(self, value: float | None) -> None:
        if (value is None) != (self._init_args["lambda_y"] is None):
            raise ValueError("lambda_y=None (a hard past window) is chosen at construction")
        self._lambda_y = None if value is None else validation.check_positive(value, "lambda_y")

    @property
    def codegen_compiled(self) -> bool:
        """True when the QP data are evaluated by the compiled C library."""
        return self.evaluator.compiled

    def __repr__(self) -> str:
        # the settings that decide the problem and its solution, not the data arrays
        data = "compiled C" if self.codegen_compiled else "CasADi VM"
        low = "" if self.low_rank is None else f"; low-rank data: {self.low_rank.summary()}"
        low += "".join(f"; terms: {', '.join(t)}" for t in [self.spec.general_terms()] if t)
        lam_y = "None" if self.lambda_y is None else f"{self.lambda_y:g}"
        return (
            f"DeePC(m={self.m}, p={self.p}, T_ini={self.T_ini}, horizon={self.horizon}, "
            f"T={self.u_data.shape[0]} samples (Nc={self.Nc}), reg_g={self.reg_g!r}, "
            f"reg_y={self.reg_y!r}, lambda_g={self.lambda_g:g}, lambda_y={lam_y}, "
            f"solver={self.solver!r}, fallback_solver={self.fallback_solver!r}; QP: "
            f"{self.form.label}, {self.form.n} variables, data {data}{low})"
        )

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
        standalone C, the current data frozen in (:func:`deepc_casadi.export.export_c`).

        Parameters
        ----------
        directory : str or PathLike
            Target directory.
        name, solver, solver_options : optional
            Files' prefix; None or ``"daqp"``, ``"osqp"``, ``"qrqp"``; the solver's options.

        Returns
        -------
        dict of str to Path
            File name -> path of every written file.
        """
        from .export import export_c

        return export_c(self, directory, name, solver, solver_options=solver_options)

    def to_function(self, solver: str | None = None, **options):
        """This controller as a ``casadi.Function`` on CasADi's ``conic``: ``(u_ini, y_ini,
        y_ref, lambda_g[, u_ref, lambda_y, bounds, params][, u_data, y_data]) -> (u_plan,
        y_plan)`` (:func:`~deepc_casadi.casadi_function.to_function`); data frozen or inputs.

        Parameters
        ----------
        solver : str, optional
            A CasADi ``conic`` plugin; None: the first that supports the form.
        **options
            ``reference``, ``differentiable``, ``solver_options``, ``name``, ``inputs``, ``data``.

        Returns
        -------
        casadi.Function
        """
        from .casadi_function import to_function

        return to_function(self, solver, **options)

    @serialized
    def qp_data(
        self, u_ini, y_ini, y_ref, u_ref=None, lambda_g=None, lambda_y=None, **per_call
    ) -> dict:
        """The QP ``(P, q, A, b, C, l, u)`` for the given parameters (copies, for inspection):
        ``min ½zᵀPz + qᵀz  s.t.  A z = b,  l <= C z <= u`` of the form; nothing is solved.

        Parameters
        ----------
        u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y, **per_call
            As for :meth:`solve`.

        Returns
        -------
        dict
            ``"P"``, ``"A"``, ``"C"`` (scipy sparse), ``"q"``, ``"b"``, ``"l"``, ``"u"``
            (ndarray) and ``"params"``, the flat parameter vector the QP data were evaluated
            at.
        """
        _, _, (q, b, lo, hi) = self._evaluate_data(
            u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y, per_call
        )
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

    @serialized
    def solve(
        self, u_ini, y_ini, y_ref, u_ref=None, lambda_g=None, lambda_y=None, **per_call
    ) -> DeePCSolution:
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
        **per_call
            ``u_min``, ``u_max``, ``y_min``, ``y_max``: this call's bounds, ``(m,)``/``(p,)``
            or ``(horizon, m)``/``(horizon, p)`` (parameters of the QP data; a controller
            built without ``per_call_bounds=True`` is rebuilt once, at the first bound on a
            side its QP has no rows for); ``params``: the user terms' parameters.

        Returns
        -------
        DeePCSolution
            ``status == "solved"`` only when the solution passed the checks.
        """
        t0 = clock.now()
        limit = self._stepper.settings.time_limit  # the shared object, no descriptor
        self._stepper.set_deadline(None if limit is None else t0 + limit)
        lam_g, lam_y, (q, b, lo, hi) = self._evaluate_data(
            u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y, per_call
        )
        # seconds per phase of this step, for the benchmark's overhead split
        times = dict(data=clock.now() - t0, kkt_reuse=0.0, solver=0.0, polish=0.0, checks=0.0)
        att = self._stepper.run(q, b, lo, hi, times, limit)
        return self._stepper.solution(att, lam_g, lam_y, t0, times, limit)

    @serialized
    def make_step(
        self, u_ini, y_ini, y_ref, u_ref=None, lambda_g=None, lambda_y=None, **per_call
    ) -> np.ndarray:
        """The input to apply now, ``(m,)``: the first input of the solved plan.

        When the step is not solved the fallback applies: the previous solved plan shifted by
        the number of steps since it was made, clipped to the input bounds; once that plan is
        used up, 0 clipped to the bounds. ``last_solution`` keeps the :class:`DeePCSolution`
        and ``last_step_status`` says ``"solved"`` or ``"<reason> -> fallback"``.

        Parameters
        ----------
        u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y, **per_call
            As for :meth:`solve`.

        Returns
        -------
        ndarray, shape (m,)
            The input to apply at this step.
        """
        kw = dict(u_ref=u_ref, lambda_g=lambda_g, lambda_y=lambda_y, **per_call)
        sol = self.solve(u_ini, y_ini, y_ref, **kw)
        self.last_solution = sol
        lo, hi = self._stepper.input_bounds(0)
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

    @serialized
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

    @serialized
    def reset(self) -> None:
        """Forget the fallback plan and the solvers' warm starts (e.g. before a new run)."""
        self._plan, self._plan_age = None, 0
        self.last_solution, self.last_step_status = None, ""
        self._stepper.reset()

    @serialized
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
        return self._stepper.sensitivity()

    # ------------------------------------------------------------------ the step
    def _add_bound_rows(self) -> None:
        """Rebuilt once as with ``per_call_bounds=True`` (rows for every bound) at the first
        per-call bound on a side without rows; warm starts and backend wrappers are lost."""
        new = type(self)(**{**self.__reduce__()[1][1], "per_call_bounds": True})
        self.__dict__.update({k: v for k, v in new.__dict__.items() if k != "_deepc_lock"})

    def _unpack(self, out: np.ndarray):
        s = self.form.out_slices
        if self.form.P_var.size:
            self._P.data[self.form.P_var] = out[s["P"]]
        return out[s["q"]], out[s["b"]], out[s["l"]], out[s["u"]]

    def _evaluate_data(self, u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y, per_call):
        """Check the arguments of one window, fill the parameters and evaluate the QP data:
        ``(λ_g, λ_y, (q, b, lo, hi))`` (views of the evaluator's buffer)."""
        pw, hard = self._param_writer, self._lambda_y is None
        bad = set(per_call) - {"u_min", "u_max", "y_min", "y_max", "params"}
        if bad:
            raise TypeError(f"solve() got unexpected keyword arguments {sorted(bad)}")
        if hard and lambda_y is not None:
            raise ValueError("lambda_y per call: this controller has a hard past window")
        lam_y_now = 1.0 if hard else self._lambda_y  # unread with a hard window
        args = (u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y, self._lambda_g, lam_y_now)
        lam = None if per_call else pw.fill_fast(*args)
        if lam is not None:
            return lam[0], None if hard else lam[1], self._unpack(self.evaluator())
        validation.check_solve_args(y_ref, u_ref, lambda_g, lambda_y)
        u_ini = pw.window(u_ini, "u_ini", self.m)
        y_ini = pw.window(y_ini, "y_ini", self.p)
        # check_solve_args has validated the overrides
        lam_g = self.lambda_g if lambda_g is None else float(lambda_g)
        lam_y = self.lambda_y if lambda_y is None else float(lambda_y)
        params = per_call.pop("params", None)
        if pw.needs_rows({k: v for k, v in per_call.items() if v is not None}):
            self._add_bound_rows()  # once: the rows of every bound
            pw = self._param_writer
        pw.fill(u_ini, y_ini, y_ref, u_ref, lam_g, lam_y)
        pw.per_call(per_call, params)
        return lam_g, lam_y, self._unpack(self.evaluator())
