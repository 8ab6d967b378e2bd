"""Constructors turning matrices, python-control systems and ODEs into `Plant` objects."""

from __future__ import annotations

import importlib.util
import inspect
import re
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .plant import Plant, _check_dim

if TYPE_CHECKING:
    import control

__all__ = ["from_matrices", "from_statespace", "from_ode"]

_C2D_METHODS = ("zoh", "foh", "bilinear", "tustin", "euler", "backward_diff", "impulse")
_INTEGRATORS = ("cvodes", "rk", "rk4")


def _as_matrix(value: ArrayLike, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{what} must be a numeric 2-D array, got {value!r}.") from err
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{what} must be a 2-D array, got {arr.ndim}-D with shape {arr.shape}.")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what} must be finite (found NaN or inf).")
    return arr.copy()


def _function_name(name: object) -> str:
    if not isinstance(name, str):
        raise TypeError(f"name must be a str, got {type(name).__name__}.")
    # CasADi Function names must start with a letter and use letters, digits and single
    # underscores; python-control names look like 'sys[3]', so map them onto that alphabet.
    fname = re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")
    if not fname[:1].isalpha() or fname in ("null", "jac", "hess"):
        fname = f"plant_{fname}".rstrip("_")
    return fname


def _lti_step(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, name: str):
    nx, nu = B.shape
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    x_next = ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u)
    y = ca.mtimes(ca.DM(C), x) + ca.mtimes(ca.DM(D), u)
    return ca.Function(_function_name(name), [x, u], [x_next, y], ["x", "u"], ["x_next", "y"])


def from_matrices(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    D: ArrayLike | None = None,
    dt: float = 1.0,
    x0: ArrayLike | None = None,
    name: str = "lti",
    u_min: ArrayLike | None = None,
    u_max: ArrayLike | None = None,
) -> Plant:
    """Discrete-time LTI plant ``x_{t+1} = A x_t + B u_t``, ``y_t = C x_t + D u_t``.

    Parameters
    ----------
    A, B, C : array_like
        System matrices of shapes (nx, nx), (nx, nu), (ny, nx). Scalars are read as 1x1.
    D : array_like, optional
        Feed-through of shape (ny, nu); zero when omitted.
    dt : float, optional
        Sampling time in seconds (default 1.0).
    x0 : array_like, shape (nx,), optional
        Default initial state; zeros when omitted.
    name : str, optional
        Name of the plant and of its step Function.
    u_min, u_max : array_like or scalar, optional
        Actuator limits stored on the plant.

    Returns
    -------
    Plant
        With ``matrices = (A, B, C, D)``.

    Raises
    ------
    ValueError
        If the matrix shapes do not fit together or an entry is not finite.

    Examples
    --------
    >>> p = from_matrices([[0.9]], [[1.0]], [[2.0]], dt=0.1)
    >>> x_next, y = p.step([1.0], [0.5])
    >>> float(x_next), float(y)
    (1.4, 2.0)
    """
    A = _as_matrix(A, "A")
    B = _as_matrix(B, "B")
    C = _as_matrix(C, "C")
    nx = A.shape[0]
    if A.shape != (nx, nx):
        raise ValueError(f"A must be square (nx, nx), got shape {A.shape}.")
    if B.shape[0] != nx:
        raise ValueError(f"B must have nx = {nx} rows (shape (nx, nu)), got shape {B.shape}.")
    if C.shape[1] != nx:
        raise ValueError(f"C must have nx = {nx} columns (shape (ny, nx)), got shape {C.shape}.")
    nu, ny = B.shape[1], C.shape[0]
    if nu == 0 or ny == 0:
        raise ValueError(f"need at least one input and one output, got nu={nu}, ny={ny}.")
    D = np.zeros((ny, nu)) if D is None else _as_matrix(D, "D")
    if D.shape != (ny, nu):
        raise ValueError(f"D must have shape (ny, nu) = ({ny}, {nu}), got shape {D.shape}.")
    return Plant(
        step=_lti_step(A, B, C, D, name),
        nx=nx,
        nu=nu,
        ny=ny,
        dt=dt,
        x0=x0,
        name=name,
        u_min=u_min,
        u_max=u_max,
        matrices=(A, B, C, D),
    )


def from_statespace(
    sys: control.StateSpace,
    dt: float | None = None,
    method: str = "zoh",
    x0: ArrayLike | None = None,
    name: str | None = None,
    u_min: ArrayLike | None = None,
    u_max: ArrayLike | None = None,
) -> Plant:
    """Plant from a python-control ``StateSpace`` system.

    A discrete-time system is used as is (its ``dt``; a system with ``dt=True``, i.e. an
    unspecified sampling time, takes the `dt` argument). A continuous-time system is
    discretised with ``control.c2d(sys, dt, method)``.

    Parameters
    ----------
    sys : control.StateSpace
        The system (``control.ss(tf)`` converts a transfer function first; a MIMO one only
        with the optional package slycot, see docs/custom_plant.md).
    dt : float, optional
        Sampling time. Required for continuous-time systems; for discrete-time systems it must
        be omitted or equal ``sys.dt``.
    method : str, optional
        Discretisation method for continuous systems, one of ``"zoh"`` (default), ``"foh"``,
        ``"bilinear"``, ``"tustin"``, ``"euler"``, ``"backward_diff"``, ``"impulse"``.
    x0 : array_like, shape (nx,), optional
        Default initial state; zeros when omitted.
    name : str, optional
        Plant name; defaults to ``sys.name``.
    u_min, u_max : array_like or scalar, optional
        Actuator limits stored on the plant.

    Returns
    -------
    Plant
        With ``matrices`` holding the discrete-time ``(A, B, C, D)``.

    Raises
    ------
    TypeError
        If `sys` is not a ``control.StateSpace``.
    ValueError
        If `dt` is missing for a continuous system, contradicts a discrete system's ``dt``, the
        method is unknown, or the system has no states.

    Examples
    --------
    >>> import control
    >>> p = from_statespace(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), dt=0.1)
    >>> round(float(p.matrices[0][0, 0]), 6)  # exp(-0.1)
    0.904837
    """
    # imported here: python-control pulls in scipy.signal (about a second at import)
    import control

    if not isinstance(sys, control.StateSpace):
        hint = "convert transfer functions with control.ss(sys)."
        mimo = isinstance(sys, control.TransferFunction) and sys.ninputs * sys.noutputs > 1
        if mimo and importlib.util.find_spec("slycot") is None:
            # control.ss(mimo_tf) needs slycot, an optional package we do not depend on
            hint = (
                "control.ss(sys) converts a MIMO transfer function only with the optional "
                "package slycot, which is not installed: install it, or build the StateSpace "
                "with control.ss(A, B, C, D), e.g. from the SISO entries (docs/custom_plant.md)."
            )
        raise TypeError(f"sys must be a control.StateSpace, got {type(sys).__name__}; {hint}")
    if not isinstance(method, str) or method not in _C2D_METHODS:
        raise ValueError(f"method must be one of {_C2D_METHODS}, got {method!r}.")
    if sys.nstates == 0:
        raise ValueError("sys has no states; a Plant needs nx >= 1.")
    if dt is not None and (
        isinstance(dt, bool)
        or not isinstance(dt, (int, float, np.integer, np.floating))
        or not np.isfinite(dt)
        or dt <= 0.0
    ):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}.")

    if sys.dt is None:
        raise ValueError(
            "sys has an unspecified timebase (dt=None); create it with dt=0 (continuous) "
            "or dt>0 (discrete)."
        )
    if sys.dt is True:
        # Discrete time with an unspecified period: only the caller knows it.
        if dt is None:
            raise ValueError("sys is discrete-time with unspecified dt (dt=True); pass dt.")
        sysd, ts = sys, float(dt)
    elif sys.isdtime(strict=True):
        ts = float(sys.dt)
        if dt is not None and not np.isclose(float(dt), ts, rtol=1e-12, atol=0.0):
            raise ValueError(
                f"sys is discrete-time with dt={ts}; got a different dt={dt}. "
                "Resampling a discrete system is not supported."
            )
        sysd = sys
    else:
        if dt is None:
            raise ValueError("sys is continuous-time; pass the sampling time dt to discretise.")
        ts = float(dt)
        sysd = control.c2d(sys, ts, method=method)

    if name is None:
        name = str(getattr(sys, "name", "statespace"))
    return from_matrices(
        sysd.A, sysd.B, sysd.C, sysd.D, dt=ts, x0=x0, name=name, u_min=u_min, u_max=u_max
    )


def _as_column(expr: Any, n: int | None, what: str) -> ca.SX | ca.MX:
    if isinstance(expr, (list, tuple)):
        expr = ca.vertcat(*expr)
    if isinstance(expr, np.ndarray):
        # numpy arrays of casadi scalars appear when f uses numpy broadcasting on symbols.
        expr = ca.vertcat(*expr.ravel().tolist()) if expr.dtype == object else ca.DM(expr)
    if not isinstance(expr, (ca.SX, ca.MX, ca.DM)):
        # plain numbers are a constant expression; anything else is a mistake in f
        values = np.asarray(expr) if isinstance(expr, (int, float, np.number)) else None
        if values is None or values.dtype.kind not in "biuf":
            raise TypeError(
                f"{what} must return a casadi expression (SX/MX) or a list of them, "
                f"got {type(expr).__name__}."
            )
        expr = ca.DM(values.astype(float))
    if not (expr.is_column() or expr.is_row()):
        raise ValueError(f"{what} must return a vector, got shape {expr.shape}.")
    expr = ca.reshape(expr, expr.numel(), 1)
    if n is not None and expr.shape[0] != n:
        raise ValueError(f"{what} must return {n} entries, got {expr.shape[0]}.")
    return expr


def _call_output(h: Callable, x, u):
    try:
        sig = inspect.signature(h)
    except (TypeError, ValueError):
        return h(x, u)
    # Bind first so that a TypeError raised *inside* h is not mistaken for a wrong arity.
    for args in ((x, u), (x,)):
        try:
            sig.bind(*args)
        except TypeError:
            continue
        return h(*args)
    raise TypeError(f"h must accept (x, u) or (x), got signature {sig}.")


def _rk4_step(fun: ca.Function, x, u, dt: float, substeps: int):
    # Fixed-step classical RK4; the input is held constant over the interval (ZOH).
    h = dt / substeps
    for _ in range(substeps):
        k1 = fun(x, u)
        k2 = fun(x + h / 2 * k1, u)
        k3 = fun(x + h / 2 * k2, u)
        k4 = fun(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def from_ode(
    f: Callable,
    h: Callable | None,
    nx: int,
    nu: int,
    dt: float,
    x0: ArrayLike | None = None,
    integrator: str = "cvodes",
    *,
    substeps: int = 20,
    opts: Mapping[str, Any] | None = None,
    name: str = "ode",
    symbolic: str = "SX",
    u_min: ArrayLike | None = None,
    u_max: ArrayLike | None = None,
) -> Plant:
    """Plant from a continuous-time ODE ``dx/dt = f(x, u)``, output ``y = h(x, u)``.

    The input is held constant over each sampling interval (zero-order hold), so for a linear
    ODE the plant equals the exact ZOH discretisation up to the integrator's accuracy.

    Parameters
    ----------
    f : callable
        ``f(x, u)`` on CasADi symbols ``x`` (nx, 1), ``u`` (nu, 1); returns the derivative
        (an SX/MX column, or a list of scalar expressions).
    h : callable or None
        ``h(x, u)`` or ``h(x)`` returning the output; ``None`` means ``y = x``.
    nx, nu : int
        State and input dimensions (ny follows from `h`).
    dt : float
        Sampling time in seconds.
    x0 : array_like, shape (nx,), optional
        Default initial state; zeros when omitted.
    integrator : {"cvodes", "rk", "rk4"}, optional
        ``"cvodes"`` (adaptive, SUNDIALS) or ``"rk"`` (CasADi fixed-step RK4 plugin) via
        ``casadi.integrator(name, plugin, dae, 0, dt, opts)``; ``"rk4"`` is a hand-written
        fixed-step RK4 expanded in SX (fastest for small systems).
    substeps : int, optional
        Number of fixed steps per sample for ``"rk"`` (``number_of_finite_elements``) and
        ``"rk4"``; ignored by cvodes. Default 20.
    opts : dict, optional
        Extra options for ``casadi.integrator``; for cvodes the defaults are
        ``abstol = reltol = 1e-10``.
    name : str, optional
        Plant name.
    symbolic : {"SX", "MX"}, optional
        Symbol type passed to `f` and `h` (MX if they call Functions that lack SX support).
    u_min, u_max : array_like or scalar, optional
        Actuator limits stored on the plant.

    Returns
    -------
    Plant
        ``matrices`` is ``None`` (the ODE need not be linear).

    Raises
    ------
    ValueError
        On an unknown integrator, non-positive `substeps`/`dt`, or when `f` / `h` return
        expressions of the wrong size.
    TypeError
        If `f` / `h` are not callable or return something that is not an expression.

    Examples
    --------
    >>> p = from_ode(lambda x, u: -x + u, lambda x: x, nx=1, nu=1, dt=0.1, integrator="rk4")
    >>> round(float(p.step([1.0], [0.0])[0]), 6)  # exp(-0.1)
    0.904837
    """
    if not callable(f):
        raise TypeError(f"f must be callable f(x, u) -> dx/dt, got {type(f).__name__}.")
    if h is not None and not callable(h):
        raise TypeError(f"h must be callable h(x, u) or h(x), or None, got {type(h).__name__}.")
    if integrator not in _INTEGRATORS:
        raise ValueError(f"integrator must be one of {_INTEGRATORS}, got {integrator!r}.")
    if symbolic not in ("SX", "MX"):
        raise ValueError(f"symbolic must be 'SX' or 'MX', got {symbolic!r}.")
    _check_dim(substeps, "substeps", 1, "a positive integer")
    if opts is not None and not isinstance(opts, Mapping):
        raise TypeError(f"opts must be a dict of casadi integrator options, got {opts!r}.")
    for label, value in (("nx", nx), ("nu", nu)):
        _check_dim(value, label, 1, "a positive integer")
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)):
        raise TypeError(f"dt must be a positive real number, got {dt!r}.")
    if not np.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}.")
    nx, nu, dt = int(nx), int(nu), float(dt)
    fname = _function_name(name)

    sym = ca.SX if symbolic == "SX" else ca.MX
    x = sym.sym("x", nx)
    u = sym.sym("u", nu)
    xdot = _as_column(f(x, u), nx, "f")
    y = x if h is None else _as_column(_call_output(h, x, u), None, "h")
    ny = y.shape[0]
    if ny == 0:
        raise ValueError("h must return at least one output.")
    rhs = ca.Function(f"{fname}_rhs", [x, u], [xdot], ["x", "u"], ["xdot"])
    out = ca.Function(f"{fname}_output", [x, u], [y], ["x", "u"], ["y"])

    if integrator == "rk4":
        xs = sym.sym("x", nx)
        us = sym.sym("u", nu)
        x_next = _rk4_step(rhs, xs, us, dt, int(substeps))
        step = ca.Function(fname, [xs, us], [x_next, out(xs, us)], ["x", "u"], ["x_next", "y"])
    else:
        options: dict[str, Any] = {}
        if integrator == "cvodes":
            options.update(abstol=1e-10, reltol=1e-10)
        else:
            options.update(number_of_finite_elements=int(substeps))
        options.update(opts or {})
        dae = {"x": x, "p": u, "ode": xdot}
        F = ca.integrator(f"{fname}_integrator", integrator, dae, 0.0, dt, options)
        xm = ca.MX.sym("x", nx)
        um = ca.MX.sym("u", nu)
        x_next = F(x0=xm, p=um)["xf"]
        step = ca.Function(fname, [xm, um], [x_next, out(xm, um)], ["x", "u"], ["x_next", "y"])

    return Plant(step=step, nx=nx, nu=nu, ny=ny, dt=dt, x0=x0, name=name, u_min=u_min, u_max=u_max)
