"""New data for a running controller, without code generation (``DeePC.update_data``).

The form refreshes its numbers from the new Hankel blocks (:meth:`QPForm.refresh`): the ℓ1
dual keeps its generated C (only its data rows of ``C`` and a rescaling change), the row-space
form evaluates ``d0 + J p`` with NumPy, and any other form is built again symbolically and
evaluated by CasADi's virtual machine. The backends update their solver objects in place (no
compilation either), their warm starts mapped into the new variables. Everything new is
built aside and swapped in at the end, so a failed update leaves the controller as it was.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .backends.guard import update_matrices
from .codegen import CompiledFunction
from .concurrency import serialized
from .hankel import as_signal, check_persistency, gram_full_rank, hankel
from .lowrank import _deepc_low_rank
from .step import Stepper

__all__ = [
    "DataEvent",
    "DataPolicyRun",
    "DataUpdate",
    "OnlineData",
    "OnlineDataMixin",
    "excitation_margin",
]


@dataclass(frozen=True)
class DataUpdate:
    """What :meth:`DeePC.update_data` did.

    Attributes
    ----------
    rank : int
        Rank of the input Hankel matrix found by the persistency check.
    path : str
        ``"generated C, rescaled"``, ``"numeric affine"`` or ``"rebuilt (virtual machine)"``:
        how the new QP data are evaluated.
    """

    rank: int
    path: str


def excitation_margin(u: np.ndarray, depth: int) -> float:
    """``σ_min / σ_max`` of the depth-``depth`` input Hankel matrix (0: not exciting).

    Parameters
    ----------
    u : ndarray, shape (T, m)
        Input data.
    depth : int
        Hankel depth (``T_ini + N``, plus the order when known).

    Returns
    -------
    float
        In ``[0, 1]``; the persistency check needs it above round-off.
    """
    H = hankel(np.asarray(u, float), depth)
    if H.shape[1] < H.shape[0]:
        return 0.0
    s = np.linalg.svd(H, compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else 0.0


class _Scaled:
    """The compiled data of the first form times a fixed vector (the ℓ1 dual's rescaling)."""

    def __init__(self, base: CompiledFunction, scale: np.ndarray) -> None:
        self.base, self.scale, self.arg = base, scale, base.arg
        self.res = np.zeros_like(base.res)
        self.compiled = base.compiled

    def __call__(self) -> np.ndarray:
        np.multiply(self.base(), self.scale, out=self.res)
        return self.res


class _Affine:
    """``d0 + J p`` with NumPy into a fixed output buffer."""

    compiled = False

    def __init__(self, arg: np.ndarray, d0: np.ndarray, J: np.ndarray) -> None:
        self.arg, self.d0, self.J = arg, d0, np.ascontiguousarray(J)
        self.res = np.zeros_like(d0)

    def __call__(self) -> np.ndarray:
        np.dot(self.J, self.arg, out=self.res)
        self.res += self.d0
        return self.res


def _evaluator(ctrl, form):
    """How the controller evaluates the QP data of a refreshed ``form``, and its name."""
    cur, old = ctrl.evaluator, ctrl.form
    # the evaluator of the current form's own data function (the generated C, unscaled)
    root = cur.base if isinstance(cur, _Scaled) else cur
    root_fn = old.scaled_data[0] if old.scaled_data is not None else old.__dict__["_eval_fn"]
    kind = "generated C" if root.compiled else "virtual machine"
    if form.scaled_data is not None and form.scaled_data[0] is root_fn:
        return _Scaled(root, form.scaled_data[1]), kind + ", rescaled"
    if form.affine_data is not None:
        return _Affine(ctrl._params, *form.affine_data), "numeric affine"
    if root_fn is not None and form.__dict__.get("_eval_fn") is root_fn:
        return root, kind
    fn = form.eval_fn
    res = np.zeros(fn.numel_out(0))
    return CompiledFunction(fn, False, None, ctrl._params, res), "rebuilt (virtual machine)"


def _zero_data(ctrl, form, evaluator, P):
    """``(q, b, lo, hi)`` at zero windows (the backends' setup), ``P`` written in place."""
    ctrl._param_writer.fill(
        np.zeros((ctrl.T_ini, ctrl.m)),
        np.zeros((ctrl.T_ini, ctrl.p)),
        np.zeros(ctrl.p),
        None,
        ctrl.lambda_g,
        ctrl.lambda_y,
    )
    out = evaluator()
    s = form.out_slices
    if form.P_var.size:
        P.data[form.P_var] = out[s["P"]]
    return tuple(out[s[k]].copy() for k in ("q", "b", "l", "u"))


def _read_only(a: np.ndarray) -> np.ndarray:
    a = a.copy()
    a.setflags(write=False)
    return a


def update_data(ctrl, u_data, y_data) -> DataUpdate:
    """The body of :meth:`OnlineDataMixin.update_data` (the caller holds the lock)."""
    u = as_signal(u_data, "u_data", ctrl.m)
    y = as_signal(y_data, "y_data", ctrl.p)
    for name, new, old in (("u_data", u, ctrl.u_data), ("y_data", y, ctrl.y_data)):
        if new.shape != old.shape:
            raise ValueError(
                f"{name} must keep the controller's shape {old.shape} (got {new.shape}): "
                "the data were not changed; a new size needs a new DeePC"
            )
    args = ctrl._init_args
    L = ctrl.T_ini + ctrl.horizon
    m, p, Ti = ctrl.m, ctrl.p, ctrl.T_ini
    Hu = hankel(u, L)
    # the persistency check's own test on the Hankel matrix at hand (same size: its length
    # check passed at construction); its SVD only where that test is not conclusive
    if args["order"] is None and gram_full_rank(Hu):
        rank = m * L
    else:
        rank = check_persistency(u, L, args["order"])
    low = _deepc_low_rank(u, y, L, args["hankel_rank"], args["order"])
    if low is not None:
        Hu = hankel(low.u, L)
    Hy = hankel(y if low is None else low.y, L)
    spec = dataclasses.replace(
        ctrl.spec, Up=Hu[: m * Ti], Yp=Hy[: p * Ti], Uf=Hu[m * Ti :], Yf=Hy[p * Ti :]
    )
    spec.__dict__.pop("_sl", None)
    form = ctrl.form.refresh(spec)
    evaluator, path = _evaluator(ctrl, form)
    P = form.P.copy()
    q, b, lo, hi = _zero_data(ctrl, form, evaluator, P)
    for name, v in (("q", q), ("b", b)):
        if not np.isfinite(v).all():
            raise ValueError(f"the new data give a QP with non-finite {name}: data not changed")
    u_ro, y_ro = _read_only(u), _read_only(y)
    backends = [[entry[0], 0] for entry in ctrl._backends]
    stepper = Stepper(
        form, ctrl.settings, ctrl._params, ctrl._sl, P, backends, lo, hi, u_ro, y_ro,
        ctrl.fallback_solver,
    )  # fmt: skip
    x_map = form.warm_map(ctrl.form)
    try:
        for backend, _ in backends:
            qp = (P, q.copy(), form.A, b.copy(), form.C, lo.copy(), hi.copy())
            update_matrices(backend, qp, x_map)
    except Exception:
        P0 = ctrl._P
        q0, b0, l0, h0 = _zero_data(ctrl, ctrl.form, ctrl.evaluator, P0.copy())
        for backend, _ in backends:  # back on the old QP, then say why
            backend.setup(P0, q0, ctrl.form.A, b0, ctrl.form.C, l0, h0)
        raise
    if form.n_in == ctrl.form.n_in:
        # the last active set as the first guess (its KKT point is checked like any answer)
        stepper._active = ctrl._stepper._active
    ctrl.u_data, ctrl.y_data, ctrl.low_rank = u_ro, y_ro, low
    ctrl.spec, ctrl.form, ctrl.evaluator, ctrl._P, ctrl._stepper = spec, form, evaluator, P, stepper
    ctrl.last_solution = None
    return DataUpdate(rank, path)


class OnlineDataMixin:
    """The controller's :meth:`update_data` (kept out of controller.py)."""

    @serialized
    def update_data(self, u_data, y_data) -> DataUpdate:
        """Replace the data by new ones of the same sizes, without code generation.

        The new data are checked first (shapes, finite values, persistency of excitation:
        the constructor's error); the QP form recomputes its numbers from them
        (:meth:`~deepc_casadi.forms.QPForm.refresh`) and the solvers are set up again on the
        new matrices, so the plans are those of a controller built from scratch on the new
        data. On any error the controller keeps its old data. Holds the controller's lock: an
        update asked during a :meth:`solve` in another thread waits for it to end.

        The solver objects are kept and updated in place
        (:meth:`~deepc_casadi.backends.QPBackend.update_matrices`: proxsuite's ``update``,
        OSQP's ``update(Px, Ax)``, DAQP's rows with the Hessian's factor kept when it did not
        change), with their warm starts mapped into the new QP's variables
        (:meth:`~deepc_casadi.forms.QPForm.warm_map`: the reduced form's ``β`` projected on
        the new basis, the ℓ1 dual's rescaled); the last active set is kept as the next
        step's first guess when the number of rows is unchanged, and so is the fallback
        plan (every answer from them is checked like any). A
        ``to_function()``/``export_c()`` made before keeps the old data (frozen in it).

        Parameters
        ----------
        u_data : array_like (T, m)
            New input data, the shape of :attr:`u_data`.
        y_data : array_like (T, p)
            New output data, the shape of :attr:`y_data`.

        Returns
        -------
        DataUpdate
            The rank and how the QP data are now evaluated.

        Raises
        ------
        ValueError
            On a wrong shape, NaN/inf or data that are not persistently exciting.
        TypeError
            On non-numeric data.
        """
        return update_data(self, u_data, y_data)


# ---------------------------------------------------------------------------- closed loop
@dataclass(frozen=True)
class OnlineData:
    """The closed loop's data policy of :func:`deepc_casadi.simulate` (``data=``).

    The closed loop's applied inputs and measured outputs are collected; every ``every``
    controlled steps, once ``window`` samples exist, the controller's data are replaced by the
    last ``window`` of them (:meth:`DeePC.update_data`) unless their excitation margin is
    below ``min_rank_margin`` or the update is refused (both recorded, the old data kept).

    Parameters
    ----------
    every : int
        Steps between updates (>= 1).
    window : int, optional
        Samples per update; must equal the controller's data length (the default), since
        an update keeps the sizes. The first update comes when the run has this many
        samples: columns spanning the built-in data and the closed loop would not be
        trajectories of one experiment.
    probe : float, optional
        Standard deviation of a Gaussian probing signal added to every controlled input
        (before the plant's actuator limits), to keep closed-loop data exciting; None or 0:
        none.
    min_rank_margin : float
        The least :func:`excitation_margin` (``σ_min/σ_max`` of the input Hankel matrix of
        depth ``T_ini + N`` (+ the order)) an update needs; 0: only the persistency check.
    seed : int, optional
        Seed of the probing signal.
    """

    every: int
    window: int | None = None
    probe: float | None = None
    min_rank_margin: float = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        if isinstance(self.every, bool) or not isinstance(self.every, (int, np.integer)):
            raise TypeError(f"OnlineData.every must be an int, got {self.every!r}")
        if self.every < 1:
            raise ValueError(f"OnlineData.every must be >= 1, got {self.every}")
        if self.window is not None and (
            isinstance(self.window, bool) or not isinstance(self.window, (int, np.integer))
        ):
            raise TypeError(f"OnlineData.window must be an int or None, got {self.window!r}")
        for name in ("probe", "min_rank_margin"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v >= 0):
                raise ValueError(f"OnlineData.{name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class DataEvent:
    """One update decision of an :class:`OnlineData` policy (``SimulationResult.data_updates``).

    Attributes
    ----------
    step : int
        The step after whose measurement the update was tried (it applies from ``step + 1``).
    margin : float
        :func:`excitation_margin` of the window's inputs.
    updated : bool
        Whether the controller now runs on the window.
    reason : str
        ``"updated"``, or why not (margin below the minimum, the update's error).
    """

    step: int
    margin: float
    updated: bool
    reason: str


class DataPolicyRun:
    """An :class:`OnlineData` policy during one run (used by :func:`deepc_casadi.simulate`).

    Parameters
    ----------
    policy : OnlineData
        The policy.
    controller : DeePC
        The controller whose data it replaces.
    """

    def __init__(self, policy: OnlineData, controller) -> None:
        T = controller.u_data.shape[0]
        if policy.window is not None and policy.window != T:
            raise ValueError(
                f"OnlineData.window={policy.window} must equal the controller's data length "
                f"{T}: update_data keeps the sizes (build the controller on {policy.window} "
                "samples instead)"
            )
        self.policy, self.window = policy, T
        self.depth = controller.T_ini + controller.horizon + (controller._init_args["order"] or 0)
        self.rng = np.random.default_rng(policy.seed)
        self.events: list[DataEvent] = []
        self._since = 0

    def probe(self, u: np.ndarray) -> np.ndarray:
        """``u`` plus this step's probing signal.

        Parameters
        ----------
        u : ndarray
            The controller's input.

        Returns
        -------
        ndarray
        """
        if not self.policy.probe:
            return u
        return u + self.policy.probe * self.rng.standard_normal(u.shape)

    def after(self, t: int, u: np.ndarray, y: np.ndarray, controller) -> None:
        """After the measurement of controlled step ``t``: update when it is time.

        Parameters
        ----------
        t : int
            The step.
        u, y : ndarray
            The run's applied inputs and measured outputs (rows ``0 .. t`` filled).
        controller : DeePC
            The controller.
        """
        self._since += 1
        if self._since < self.policy.every or t + 1 < self.window:
            return
        self._since = 0
        uw, yw = u[t + 1 - self.window : t + 1], y[t + 1 - self.window : t + 1]
        margin = excitation_margin(uw, self.depth)
        if margin < self.policy.min_rank_margin:
            reason = f"refused: margin {margin:.3g} < min_rank_margin {self.policy.min_rank_margin}"
            self.events.append(DataEvent(t, margin, False, reason))
            return
        try:
            controller.update_data(uw, yw)
        except ValueError as err:
            self.events.append(DataEvent(t, margin, False, f"refused: {err}"))
            return
        self.events.append(DataEvent(t, margin, True, "updated"))
