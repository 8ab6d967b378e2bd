"""The `Plant` container: a discrete-time plant as a CasADi Function.

A plant is the map ``(x_t, u_t) -> (x_{t+1}, y_t)`` with

* ``y_t = h(x_t, u_t)`` (for LTI plants ``C x_t + D u_t``) -- the output is read *before* the
  state is advanced, so ``y_t`` belongs to the same time index as ``u_t``;
* ``x_{t+1} = f(x_t, u_t)``.

Every constructor of this package returns a `Plant`; closed-loop code only needs
``plant.step``, the dimensions, ``dt``, ``x0`` and, for constraints, ``u_min`` / ``u_max``.
"""

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

__all__ = ["Plant"]


def _check_dim(value: object, what: str, minimum: int = 1, expected: str | None = None) -> int:
    """``int(value)``: a TypeError for a non-integer, a ValueError below ``minimum``; with
    ``expected`` (e.g. "a positive integer") both messages say "must be <expected>"."""
    # bool is an int subclass; `nx=True` is always a mistake.
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if expected:
            raise TypeError(f"{what} must be {expected}, got {value!r}.")
        raise TypeError(f"{what} must be an integer, got {type(value).__name__} ({value!r}).")
    if value < minimum:
        if expected:
            raise ValueError(f"{what} must be {expected}, got {value!r}.")
        raise ValueError(f"{what} must be >= {minimum}, got {value}.")
    return int(value)


def _check_dt(dt: object) -> float:
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)):
        raise TypeError(f"dt must be a positive real number, got {type(dt).__name__} ({dt!r}).")
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}.")
    return dt


def _as_vector(value: ArrayLike, n: int, what: str, allow_inf: bool = False) -> np.ndarray:
    """Return `value` as a float array of shape (n,); accepts (n,), (n, 1), (1, n) or a scalar
    when n == 1."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{what} must be a numeric array of length {n}, got {value!r}.") from err
    if arr.size != n or arr.ndim > 2 or (arr.ndim == 2 and 1 not in arr.shape):
        raise ValueError(f"{what} must have shape ({n},), got shape {arr.shape}.")
    arr = arr.reshape(n).copy()
    if np.isnan(arr).any() or (not allow_inf and not np.isfinite(arr).all()):
        allowed = "finite or +-inf" if allow_inf else "finite"
        raise ValueError(f"{what} must be {allowed}, got {arr}.")
    return arr


def _as_bound(value: ArrayLike | None, n: int, what: str) -> np.ndarray | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        # A scalar bound applies to every input channel.
        arr = np.full(n, float(arr))
    return _as_vector(arr, n, what, allow_inf=True)


def _check_matrices(matrices: object, nx: int, nu: int, ny: int) -> tuple | None:
    if matrices is None:
        return None
    if not isinstance(matrices, (tuple, list)) or len(matrices) != 4:
        raise TypeError(
            "matrices must be None or a tuple (A, B, C, D) of 2-D arrays, "
            f"got {type(matrices).__name__}."
        )
    expected = {"A": (nx, nx), "B": (nx, nu), "C": (ny, nx), "D": (ny, nu)}
    out = []
    for (label, shape), mat in zip(expected.items(), matrices, strict=True):
        arr = np.asarray(mat, dtype=float)
        if arr.shape != shape:
            raise ValueError(f"matrices: {label} must have shape {shape}, got {arr.shape}.")
        out.append(arr.copy())
    return tuple(out)


@dataclass(eq=False)  # identity equality: fields hold arrays and casadi Functions
class Plant:
    """A discrete-time plant ``(x_t, u_t) -> (x_{t+1}, y_t)`` given as a CasADi Function.

    Parameters
    ----------
    step : casadi.Function
        Function with two inputs ``x`` (nx, 1) and ``u`` (nu, 1) and two outputs
        ``x_next`` (nx, 1) and ``y`` (ny, 1), where ``y = h(x, u)`` is the output at the *same*
        time as ``x`` and ``u`` and ``x_next = f(x, u)``.
    nx, nu, ny : int
        State, input and output dimensions (checked against `step`).
    dt : float
        Sampling time in seconds.
    x0 : array_like, shape (nx,), optional
        Default initial state; zeros when omitted.
    name : str, optional
        Human-readable name.
    u_min, u_max : array_like, shape (nu,) or scalar, optional
        Actuator limits (may contain ``-inf`` / ``inf``). They describe the plant for
        controllers and data generators; `step` itself does not saturate.
    matrices : tuple of ndarray, optional
        ``(A, B, C, D)`` of the discrete-time model when the plant is LTI, so that model-based
        controllers (and tests) can use the exact model.

    Raises
    ------
    TypeError
        If `step` is not a ``casadi.Function`` or a dimension is not an integer.
    ValueError
        If `step` does not have 2 inputs / 2 outputs of the declared sizes, or ``dt``, ``x0``,
        the bounds or the matrices are inconsistent.

    Examples
    --------
    >>> import casadi as ca
    >>> x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
    >>> step = ca.Function("step", [x, u], [0.5 * x + u, x])
    >>> p = Plant(step, nx=1, nu=1, ny=1, dt=0.1)
    >>> xs, ys = p.simulate_open_loop([[1.0], [0.0], [0.0]])
    >>> xs.ravel().tolist(), ys.ravel().tolist()
    ([0.0, 1.0, 0.5, 0.25], [0.0, 1.0, 0.5])
    """

    step: ca.Function
    nx: int
    nu: int
    ny: int
    dt: float
    x0: np.ndarray | None = None
    name: str = "plant"
    u_min: np.ndarray | None = None
    u_max: np.ndarray | None = None
    matrices: tuple | None = field(default=None, repr=False)
    _sim_cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.step, ca.Function):
            raise TypeError(
                f"step must be a casadi.Function (x, u) -> (x_next, y), "
                f"got {type(self.step).__name__}."
            )
        self.nx = _check_dim(self.nx, "nx")
        self.nu = _check_dim(self.nu, "nu")
        self.ny = _check_dim(self.ny, "ny")
        self.dt = _check_dt(self.dt)
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {type(self.name).__name__}.")

        f = self.step
        if f.n_in() != 2 or f.n_out() != 2:
            raise ValueError(
                f"step must have 2 inputs (x, u) and 2 outputs (x_next, y), "
                f"got {f.n_in()} inputs and {f.n_out()} outputs."
            )
        expected = [
            ("input 0 (x)", f.size_in(0), (self.nx, 1)),
            ("input 1 (u)", f.size_in(1), (self.nu, 1)),
            ("output 0 (x_next)", f.size_out(0), (self.nx, 1)),
            ("output 1 (y)", f.size_out(1), (self.ny, 1)),
        ]
        for label, got, want in expected:
            if tuple(got) != want:
                raise ValueError(
                    f"step {label} has shape {tuple(got)}, expected {want} "
                    f"(nx={self.nx}, nu={self.nu}, ny={self.ny})."
                )

        self.x0 = np.zeros(self.nx) if self.x0 is None else _as_vector(self.x0, self.nx, "x0")
        self.u_min = _as_bound(self.u_min, self.nu, "u_min")
        self.u_max = _as_bound(self.u_max, self.nu, "u_max")
        if self.u_min is not None and self.u_max is not None and (self.u_min > self.u_max).any():
            raise ValueError(
                f"u_min must be <= u_max elementwise, got u_min={self.u_min}, u_max={self.u_max}."
            )
        self.matrices = _check_matrices(self.matrices, self.nx, self.nu, self.ny)

    def simulate_open_loop(
        self, u: ArrayLike, x0: ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Run the plant open loop on an input sequence (one ``mapaccum`` call).

        Parameters
        ----------
        u : array_like, shape (T, nu)
            Inputs ``u_0 .. u_{T-1}``; a 1-D array of length T is accepted when ``nu == 1``.
        x0 : array_like, shape (nx,), optional
            Initial state; defaults to ``self.x0``.

        Returns
        -------
        x : ndarray, shape (T + 1, nx)
            States ``x_0 .. x_T``.
        y : ndarray, shape (T, ny)
            Outputs ``y_0 .. y_{T-1}`` with ``y_t = h(x_t, u_t)``.

        Examples
        --------
        >>> from plants import paper_lti
        >>> x, y = paper_lti().simulate_open_loop(np.ones((5, 2)))
        >>> x.shape, y.shape
        ((6, 2), (5, 2))
        """
        u_arr = self._check_inputs(u)
        x_init = self.x0 if x0 is None else _as_vector(x0, self.nx, "x0")
        T = u_arr.shape[0]
        if T == 0:
            return x_init.reshape(1, self.nx).copy(), np.zeros((0, self.ny))
        # the entry keeps the step it was built from: a reassigned ``plant.step`` must not run
        # the old dynamics
        sim = self._sim_cache.get(T)
        if sim is None or sim[0] is not self.step:
            # Building the mapaccum graph costs more than evaluating it for small plants, and
            # data collection / Monte-Carlo runs reuse the same horizon, so cache per T.
            if len(self._sim_cache) >= 8:
                self._sim_cache.clear()
            # the step function's name, not the plant's: "sys[0]" (python-control's default) or
            # "motor 1" are no CasADi Function names (the constructors clean the step's)
            sim = (self.step, self.step.mapaccum(f"{self.step.name()}_open_loop_{T}", T))
            self._sim_cache[T] = sim
        x_next, y = sim[1](x_init, u_arr.T)
        x = np.vstack([x_init.reshape(1, -1), np.asarray(x_next).T])
        return x, np.asarray(y).T.reshape(T, self.ny)

    def _check_inputs(self, u: ArrayLike) -> np.ndarray:
        try:
            u_arr = np.asarray(u, dtype=float)
        except (TypeError, ValueError) as err:
            raise TypeError(f"u must be a numeric array of shape (T, {self.nu}).") from err
        if u_arr.ndim == 1 and self.nu == 1:
            u_arr = u_arr.reshape(-1, 1)
        if u_arr.ndim != 2 or u_arr.shape[1] != self.nu:
            raise ValueError(
                f"u must have shape (T, nu) = (T, {self.nu}) (time along rows), "
                f"got shape {u_arr.shape}."
            )
        if not np.isfinite(u_arr).all():
            raise ValueError("u must be finite (found NaN or inf).")
        return u_arr
