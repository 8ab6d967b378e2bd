"""Argument checks of the public entry points, with messages that name the argument, the value
or shape received and what was expected.

The controller and :func:`~deepc_casadi.simulate.simulate` call these first thing, so a bad
argument is refused before any work (Hankel matrices, code generation, solver setup) is done.
The checks here are the ones the numerical code would otherwise get wrong or report
misleadingly (e.g. transposed data read as one sample of many channels, a ``+inf`` lower bound
that makes every problem infeasible); shape checks of the online windows stay where the
windows are read (:func:`deepc_casadi.hankel.as_signal`).
"""

from __future__ import annotations

import math
import os

import numpy as np

__all__ = [
    "check_deepc_args",
    "check_simulate_args",
    "check_solve_args",
    "check_term_args",
    "read_params",
    "per_call_bound",
    "TERM_DEFAULTS",
    "check_integer",
    "check_positive",
    "check_solver_name",
    "weight_matrix",
    "bound_vector",
]


def _describe(x: object) -> str:
    """Short description of a received value for error messages."""
    if isinstance(x, np.ndarray):
        return f"array of shape {x.shape} and dtype {x.dtype}"
    r = repr(x)
    if r.startswith("<"):
        # a default object repr carries a memory address: the type says more
        return f"a {type(x).__name__} object"
    return r if len(r) <= 60 else f"{type(x).__name__} ({r[:57]}...)"


def check_integer(value: object, name: str, minimum: int = 0) -> int:
    """``value`` as an ``int >= minimum``; ``TypeError`` for non-integers (bools included).

    Parameters
    ----------
    value : object
        The received value; a Python or numpy integer.
    name : str
        Argument name for the error message.
    minimum : int
        Smallest accepted value (default 0).

    Returns
    -------
    int
        ``value`` as a Python int.

    Raises
    ------
    TypeError
        If ``value`` is not an integer, or is a bool.
    ValueError
        If ``value < minimum``.

    Examples
    --------
    >>> check_integer(3, "horizon", 1)
    3
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(
            f"{name} must be an integer >= {minimum}, got {type(value).__name__} ({value!r})"
        )
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value}")
    return int(value)


def check_positive(value: object, name: str) -> float:
    """``value`` as a finite float ``> 0``; ``TypeError`` for non-numbers (bools included).

    Parameters
    ----------
    value : object
        The received value; anything ``float()`` accepts except bools and strings.
    name : str
        Argument name for the error message.

    Returns
    -------
    float
        ``value`` as a float.

    Raises
    ------
    TypeError
        If ``value`` is not a number (bools and strings included).
    ValueError
        If it is NaN, infinite or ``<= 0``.
    """
    if isinstance(value, (bool, np.bool_)) or isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be a finite number > 0, got {_describe(value)}")
    try:
        v = float(value)
    except OverflowError as exc:  # an int beyond the float range (10**400)
        raise ValueError(f"{name} must be a finite number > 0, got {_describe(value)}") from exc
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a finite number > 0, got {_describe(value)}") from exc
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    return v


def check_solver_name(name: object, argument: str = "solver") -> str:
    """``name`` if it names a QP solver of this installation, else a clear error listing them.

    Parameters
    ----------
    name : object
        The received solver name (compared case-insensitively with
        :func:`~deepc_casadi.backends.available_solvers`).
    argument : str
        Argument name for the error message (default ``"solver"``).

    Returns
    -------
    str
        ``name`` unchanged.

    Raises
    ------
    TypeError
        If ``name`` is not a str.
    ValueError
        If no installed solver has that name.
    """
    from .backends import available_solvers

    if not isinstance(name, str):
        raise TypeError(
            f"{argument} must be a solver name (str), got {type(name).__name__} ({name!r}); "
            f"available on this machine: {', '.join(available_solvers())}"
        )
    if name.lower() not in available_solvers():
        raise ValueError(
            f"{argument}: unknown solver {name!r}; available on this machine: "
            f"{', '.join(available_solvers())}"
        )
    return name


def _check_data(a: object, name: str) -> np.ndarray:
    """A data record as a finite 2-D float array, refusing complex and transposed input."""
    if np.iscomplexobj(a):
        raise TypeError(f"{name} must be real, got complex values ({_describe(np.asarray(a))})")
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"{name} must be a numeric array (T, channels), got {_describe(a)}"
        ) from exc
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (T samples, channels), got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{name} is empty (shape {arr.shape}); expected (T samples, channels)")
    if arr.shape[0] < arr.shape[1]:
        raise ValueError(
            f"{name} has shape {arr.shape}: fewer samples than channels. Time runs along the "
            f"rows, (T, channels); pass {name}.T if the record is stored channel-major"
        )
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(
            f"{name} contains NaN or inf (first at row {bad[0]}, column {bad[1]}); "
            "clean or cut the record before building the controller"
        )
    return arr


def _check_bound_pair(lo: object, hi: object, name: str) -> None:
    """Bounds are None, scalars or vectors; no NaN, no +inf lower / -inf upper, lo <= hi."""
    vals = {}
    for side, b in (("min", lo), ("max", hi)):
        if b is None:
            continue
        if np.iscomplexobj(b):
            raise TypeError(f"{name}_{side} must be real, got {_describe(b)}")
        try:
            a = np.asarray(b, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(
                f"{name}_{side} must be None, a number or a per-channel array, got {_describe(b)}"
            ) from exc
        if np.any(np.isnan(a)):
            raise ValueError(f"{name}_{side} contains NaN: {a.tolist()}")
        wrong = np.inf if side == "min" else -np.inf
        if np.any(a == wrong):
            rel = ">=" if side == "min" else "<="
            raise ValueError(
                f"{name}_{side} contains {wrong:+} (got {a.tolist()}): no {name} satisfies "
                f"{name} {rel} {wrong:+}; use None or {-wrong:+} for no bound"
            )
        vals[side] = a
    if len(vals) == 2:
        try:
            lo_b, hi_b = np.broadcast_arrays(vals["min"], vals["max"])
        except ValueError:
            return  # shapes are reported, with the channel count, by the controller
        if np.any(lo_b > hi_b):
            k = int(np.argmax(np.ravel(lo_b > hi_b)))
            raise ValueError(
                f"{name}_min > {name}_max (channel {k}: {np.ravel(lo_b)[k]} > "
                f"{np.ravel(hi_b)[k]}); expected {name}_min <= {name}_max"
            )


def check_deepc_args(
    *,
    u_data,
    y_data,
    T_ini,
    horizon,
    lambda_g=None,
    lambda_y=None,
    u_min,
    u_max,
    y_min,
    y_max,
    solver,
    solver_options,
    order,
    codegen,
    check_tol=None,
    fallback_solver,
    time_limit=None,
    **term_args,
) -> None:
    """Check the arguments of :class:`~deepc_casadi.DeePC` (see its docstring for their
    meaning). Raises ``TypeError``/``ValueError``; returns nothing (the constructor converts).

    Parameters
    ----------
    u_data, y_data : array_like (T, m) and (T, p)
        Data records: finite, real, 2-D, with the same number of rows (samples).
    T_ini, horizon : int
        Window lengths, ``>= 1``; with ``order`` they must fit the data length and
        persistency of excitation, ``T >= (m + 1)(T_ini + horizon + order) - 1``.
    lambda_g, lambda_y : float or None
        Regularization weights, finite and ``> 0`` (None: not checked here).
    u_min, u_max, y_min, y_max : float, array_like or None
        Box bounds: no NaN, no ``+inf`` lower or ``-inf`` upper bound, lower <= upper.
    solver : str
        Name of an installed QP solver.
    solver_options : dict or None
        Solver settings, checked by the backend of ``solver`` (names, types and ranges;
        :func:`deepc_casadi.backends.check_solver_options`), plus ``"screening"``.
    order : int or None
        State order, ``>= 0``, if known.
    codegen : bool
        Whether to compile the QP data.
    check_tol : float or None
        Tolerance of the solution checks, finite and ``> 0`` (None: not checked here).
    fallback_solver : str or None
        ``"auto"``, the name of an installed QP solver, or None.
    time_limit : float or None
        Seconds per solve, finite and ``> 0``, or None.
    **term_args
        The general problem's terms (:func:`check_term_args`).

    Raises
    ------
    TypeError
        For an argument of the wrong type.
    ValueError
        For a value out of range, too little data, inconsistent bounds or an unknown solver
        or solver option.
    """
    u = _check_data(u_data, "u_data")
    y = _check_data(y_data, "y_data")
    if u.shape[0] != y.shape[0]:
        raise ValueError(
            f"u_data and y_data must have the same number of samples (rows), got "
            f"u_data {u.shape} and y_data {y.shape}"
        )
    Ti = check_integer(T_ini, "T_ini", 1)
    N = check_integer(horizon, "horizon", 1)
    T, m = u.shape
    L = Ti + N
    n = 0 if order is None else check_integer(order, "order", 0)
    need = (m + 1) * (L + n) - 1
    terms = (
        ("T_ini + horizon + order", f"{Ti} + {N} + {n}")
        if n
        else ("T_ini + horizon", f"{Ti} + {N}")
    )
    length = f"{terms[0]} = {terms[1]} = {L + n}"
    pe = (
        f"persistency of excitation with m = {m} input(s) needs T >= (m+1)·({terms[0]}) - 1 "
        f"= {need} samples"
    )
    if L + n > T:
        raise ValueError(
            f"{length} exceeds the data length T = {T}; {pe}. "
            "Collect more data or shorten T_ini/horizon"
        )
    if T < need:
        cols = T - (L + n) + 1
        raise ValueError(
            f"{length} is too long for T = {T} samples: the input Hankel matrix has {cols} "
            f"columns, so its rank is at most {cols}, needed m·({terms[0]}) = {m * (L + n)}; "
            f"{pe}. Collect more data or shorten T_ini/horizon"
        )
    # None: checked where they are stored (the controller's setters, SolverSettings)
    for nm, v in (
        ("lambda_g", lambda_g),
        ("lambda_y", lambda_y),
        ("check_tol", check_tol),
        ("time_limit", time_limit),
    ):
        if v is not None:
            check_positive(v, nm)
    _check_bound_pair(u_min, u_max, "u")
    _check_bound_pair(y_min, y_max, "y")
    check_solver_name(solver, "solver")
    if fallback_solver is not None and fallback_solver != "auto":
        check_solver_name(fallback_solver, "fallback_solver")
    if solver_options is not None:
        from .backends import check_solver_options

        # each backend knows its option names and ranges
        check_solver_options(solver, solver_options)
    if not isinstance(codegen, (bool, np.bool_)):
        raise TypeError(f"codegen must be True or False, got {_describe(codegen)}")
    if term_args:
        check_term_args(m=m, p=y.shape[1], horizon=N, **term_args)


#: the general problem's constructor arguments and their defaults (docs/problem.md)
TERM_DEFAULTS = {
    "R_delta": None,
    "du_min": None,
    "du_max": None,
    "y_bounds": "hard",
    "lambda_s": 1e4,
    "lambda_u": None,
    "reg_u": "l1",
    "lambda_proj": 0.0,
    "terminal_steps": 0,
    "extra_cost": None,
    "extra_constraints": None,
    "params": None,
    "per_call_bounds": False,
}


def check_term_args(*, m: int, p: int, horizon: int, **terms) -> None:
    """Check the general problem's arguments of :class:`~deepc_casadi.DeePC`
    (:data:`TERM_DEFAULTS`; docs/problem.md). The user terms' CasADi checks (convex
    quadratic, affine) are made when they are read (:class:`deepc_casadi.general.ExtraTerms`).

    Parameters
    ----------
    m, p, horizon : int
        Channels and horizon.
    **terms
        ``R_delta`` (PSD weight), ``du_min``/``du_max`` (bounds, ``du_min <= du_max``),
        ``y_bounds`` (``"hard"``/``"soft"``), ``lambda_s`` (> 0), ``lambda_u`` (None or
        > 0), ``reg_u`` (``"l1"``/``"l2"``), ``lambda_proj`` (>= 0), ``terminal_steps``
        (``0 .. horizon``), ``extra_cost``/``extra_constraints`` (callables or None),
        ``params`` (dict of str to finite arrays, or None), ``per_call_bounds`` (bool).

    Raises
    ------
    TypeError
        For an argument of the wrong type.
    ValueError
        For a value out of range or of the wrong shape.
    """
    t = {**TERM_DEFAULTS, **terms}
    if t["R_delta"] is not None:
        weight_matrix(t["R_delta"], m, "R_delta")
    _check_bound_pair(t["du_min"], t["du_max"], "du")
    for side in ("du_min", "du_max"):
        if t[side] is not None:
            bound_vector(t[side], m, side, -1.0)
    for nm, allowed in (("y_bounds", ("hard", "soft")), ("reg_u", ("l1", "l2"))):
        if not isinstance(t[nm], str) or t[nm] not in allowed:
            raise ValueError(f"{nm} must be one of {allowed}, got {_describe(t[nm])}")
    check_positive(t["lambda_s"], "lambda_s")
    if t["lambda_u"] is not None:
        check_positive(t["lambda_u"], "lambda_u")
    lp = t["lambda_proj"]
    if isinstance(lp, (bool, np.bool_, str)) or not isinstance(lp, (int, float, np.number)):
        raise TypeError(f"lambda_proj must be a finite number >= 0, got {_describe(lp)}")
    if not math.isfinite(float(lp)) or lp < 0:
        raise ValueError(f"lambda_proj must be a finite number >= 0, got {lp!r}")
    k = check_integer(t["terminal_steps"], "terminal_steps", 0)
    if k > horizon:
        raise ValueError(f"terminal_steps must be <= horizon = {horizon}, got {k}")
    for nm in ("extra_cost", "extra_constraints"):
        if t[nm] is not None and not callable(t[nm]):
            raise TypeError(
                f"{nm} must be callable(u, y, g[, params]) or None, got {_describe(t[nm])}"
            )
    prm = t["params"]
    if prm is not None:
        if not isinstance(prm, dict) or not all(isinstance(k, str) for k in prm):
            raise TypeError(
                f"params must be a dict of str to arrays (default values), got {_describe(prm)}"
            )
        for nm, v in prm.items():
            a = _finite_array(v, f"params[{nm!r}]")
            if a.ndim > 2:
                raise ValueError(
                    f"params[{nm!r}] must be a scalar, vector or matrix, got shape {a.shape}"
                )
    if not isinstance(t["per_call_bounds"], (bool, np.bool_)):
        raise TypeError(
            f"per_call_bounds must be True or False, got {_describe(t['per_call_bounds'])}"
        )


def _finite_array(v: object, name: str) -> np.ndarray:
    """``v`` as a finite real float array (TypeError / ValueError naming it otherwise)."""
    if np.iscomplexobj(v):
        raise TypeError(f"{name} must be real, got {_describe(v)}")
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array, got {_describe(v)}") from exc
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains NaN or inf")
    return a


def read_params(given: object, shapes: dict) -> list[tuple[int, np.ndarray]]:
    """The user terms' parameters of one call, checked against their declared shapes.

    Parameters
    ----------
    given : dict
        ``solve(..., params=...)``: name -> value.
    shapes : dict of str to tuple
        The declared shapes (``DeePC(params=...)``), in the order of the parameter block.

    Returns
    -------
    list of (int, ndarray)
        Offset in the block and the flattened value of each given parameter.

    Raises
    ------
    TypeError
        ``given`` is not a dict, or a value is not numeric.
    ValueError
        An unknown name, a wrong shape or a non-finite value.
    """
    if not shapes:
        raise ValueError("params: this controller was built without params (DeePC(params=...))")
    if not isinstance(given, dict):
        raise TypeError(f"params must be a dict of name to array, got {_describe(given)}")
    unknown = sorted(set(given) - set(shapes))
    if unknown:
        raise ValueError(f"params: unknown names {unknown}; declared: {list(shapes)}")
    out, k = [], 0
    for nm, shp in shapes.items():
        n = int(np.prod(shp))
        if nm in given:
            a = _finite_array(given[nm], f"params[{nm!r}]")
            if a.shape != tuple(shp):
                raise ValueError(f"params[{nm!r}] must have shape {shp}, got {a.shape}")
            out.append((k, a.reshape(shp).ravel()))
        k += n
    return out


def check_solve_args(y_ref, u_ref, lambda_g, lambda_y) -> None:
    """Check the arguments of :meth:`DeePC.solve` that the windows' readers do not: a missing
    or complex reference and overriding weights (``None`` keeps the controller's).

    Parameters
    ----------
    y_ref : array_like
        Output reference; required and real.
    u_ref : array_like or None
        Input reference; real when given.
    lambda_g, lambda_y : float or None
        Weights for this call: None, or finite and ``> 0``.

    Raises
    ------
    TypeError
        If ``y_ref`` is None, a reference is complex or a weight is not a number.
    ValueError
        If a weight is not finite and ``> 0``.
    """
    if y_ref is None:
        raise TypeError("y_ref is required: an output reference of shape (p,) or (horizon, p)")
    for nm, r in (("y_ref", y_ref), ("u_ref", u_ref)):
        if r is not None and np.iscomplexobj(r):
            raise TypeError(f"{nm} must be real, got {_describe(np.asarray(r))}")
    for nm, lam in (("lambda_g", lambda_g), ("lambda_y", lambda_y)):
        if lam is not None:
            check_positive(lam, nm)


def check_simulate_args(
    *, plant, controller, tuner, steps, noise, x0, control_start, callback, seed
) -> None:
    """Check the arguments of :func:`~deepc_casadi.simulate.simulate`.

    Parameters
    ----------
    plant : object
        Must have ``step``, ``nx``, ``nu``, ``ny``, ``dt`` and ``x0`` (a ``plants.Plant``).
    controller : object
        Must look like a :class:`~deepc_casadi.DeePC` (``m``, ``p``, ``horizon``, ``T_ini``,
        ``make_step``, ``spec``).
    tuner : object or None
        If given, must have callable ``reset``, ``propose`` and ``observe``.
    steps : int
        Number of samples, ``>= 1``.
    noise : object or None
        If given, must have a callable ``sample``.
    x0 : array_like or None
        If given, ``plant.nx`` finite numbers.
    control_start : int
        First controlled step, ``>= 0``.
    callback : callable or None
        Called after each controller call.
    seed : int, numpy.random.Generator or None
        Seed of the noise.

    Raises
    ------
    TypeError
        For an argument of the wrong type or an object lacking a required attribute.
    ValueError
        For ``steps``/``control_start`` out of range or a bad ``x0``.
    """
    check_integer(steps, "steps", 1)
    check_integer(control_start, "control_start", 0)
    missing = [a for a in ("step", "nx", "nu", "ny", "dt", "x0") if not hasattr(plant, a)]
    if missing:
        raise TypeError(
            f"plant must be a plants.Plant (step, nx, nu, ny, dt, x0); {type(plant).__name__} "
            f"lacks {', '.join(missing)}"
        )
    for a in ("m", "p", "horizon", "T_ini", "make_step", "spec"):
        if not hasattr(controller, a):
            raise TypeError(f"controller must be a DeePC, got {type(controller).__name__}")
    if tuner is not None:
        lacking = [a for a in ("reset", "propose", "observe") if not callable(getattr(tuner, a, 0))]
        if lacking:
            raise TypeError(
                f"tuner must implement reset(), propose(t, history) and observe(t, history); "
                f"{type(tuner).__name__} lacks {', '.join(lacking)}"
            )
    if noise is not None and not callable(getattr(noise, "sample", None)):
        raise TypeError(
            f"noise must have sample(n, ny, dt, rng) (a plants noise model), got {_describe(noise)}"
        )
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable(t, solution), got {_describe(callback)}")
    if x0 is not None:
        try:
            a = np.asarray(x0, dtype=float)
        except (TypeError, ValueError, OverflowError) as exc:
            raise TypeError(
                f"x0 must hold nx = {plant.nx} finite numbers, got {_describe(x0)}"
            ) from exc
        if a.size != plant.nx or not np.all(np.isfinite(a)):
            raise ValueError(f"x0 must hold nx = {plant.nx} finite numbers, got {_describe(x0)}")
    if seed is not None and not isinstance(seed, (int, np.integer, np.random.Generator)):
        raise TypeError(f"seed must be None, an int or a numpy Generator, got {_describe(seed)}")
    if isinstance(seed, (int, np.integer)) and seed < 0:
        raise ValueError(f"seed must be an integer >= 0 (numpy's seeds), got {seed}")
    _check_history_fits(steps, plant)


def _check_history_fits(steps: int, plant) -> None:
    """Refuse a run whose recorded signals could not fit in this machine's memory."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return
    # x, y, y_true, noise, u, λ_g and times as float64, and one status per step
    per_step = 8 * (int(plant.nx) + 3 * int(plant.ny) + int(plant.nu) + 2) + 8
    if steps * per_step > total:
        raise ValueError(
            f"steps = {steps} needs about {steps * per_step / 2**30:.3g} GiB for the run's "
            f"history, more than this machine's {total / 2**30:.3g} GiB of memory"
        )


def weight_matrix(W: object, n: int, name: str) -> np.ndarray:
    """A stage weight as a symmetric positive semidefinite ``(n, n)`` matrix.

    Parameters
    ----------
    W : float or array_like
        A real scalar (times the identity), a ``(n,)`` diagonal or a ``(n, n)`` matrix.
    n : int
        Number of channels.
    name : str
        Argument name for the error message.

    Returns
    -------
    ndarray, shape (n, n)

    Raises
    ------
    TypeError
        For complex, boolean or non-numeric values.
    ValueError
        For a wrong shape, NaN/inf, an asymmetric or an indefinite matrix.
    """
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
        what = "complex values" if kind == "c" else _describe(W)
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


def per_call_bound(b: object, horizon: int, n: int, name: str, sign: float) -> np.ndarray:
    """One call's bound as a time-major ``(horizon·n,)`` array (``sign·inf`` where absent).

    The shapes of the constructor's bounds and more: a scalar (every channel, every step),
    ``(n,)`` per channel held over the horizon, or ``(horizon, n)`` time-varying; ``±inf``
    entries (``-inf`` below, ``+inf`` above) are sides without a bound.

    Parameters
    ----------
    b : float or array_like
        The bound.
    horizon, n : int
        Steps and channels.
    name : str
        Argument name for the error message (``u_min``, ...).
    sign : float
        -1 for a lower bound, +1 for an upper one.

    Returns
    -------
    ndarray, shape (horizon·n,)

    Raises
    ------
    TypeError
        For complex or non-numeric values.
    ValueError
        For another shape, NaN, or an infinity on the wrong side (``u_min = +inf``).
    """
    if np.iscomplexobj(b):
        raise TypeError(f"{name} must be real, got {_describe(b)}")
    try:
        a = np.asarray(b, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a number or a numeric array, got {_describe(b)}") from exc
    if a.ndim == 0 or a.shape == (n,):
        a = np.broadcast_to(a, (horizon, n))
    if a.shape != (horizon, n):
        raise ValueError(
            f"{name} must be a scalar, ({n},) or (horizon={horizon}, {n}), got shape {a.shape}"
        )
    if np.any(np.isnan(a)):
        raise ValueError(f"{name} contains NaN")
    if np.any(a == -sign * np.inf):
        raise ValueError(
            f"{name} contains {-sign * np.inf:+}: no plan meets it; use {sign * np.inf:+} "
            "for a side without a bound"
        )
    return a.ravel()


def bound_vector(b: object, n: int, name: str, sign: float) -> np.ndarray:
    """A box bound as a per-channel ``(n,)`` array (``sign·inf`` where absent).

    Values were checked by :func:`check_deepc_args`; this reads the shape.

    Parameters
    ----------
    b : float, array_like or None
        The bound.
    n : int
        Number of channels.
    name : str
        Argument name for the error message.
    sign : float
        -1 for a lower bound, +1 for an upper one.

    Returns
    -------
    ndarray, shape (n,)

    Raises
    ------
    ValueError
        For a wrong shape or NaN.
    """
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
