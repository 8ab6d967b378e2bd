"""The parameter vector of the QP data function, filled from one window's arguments."""

from __future__ import annotations

import numpy as np

from .hankel import as_signal, as_trajectory
from .problem import ProblemSpec
from .validation import per_call_bound, read_params

__all__ = ["Parameters", "BOUNDS"]

#: the per-call bounds: ``solve`` argument -> parameter block
BOUNDS = {"u_min": "u_lo", "u_max": "u_hi", "y_min": "y_lo", "y_max": "y_hi"}

# the ufuncs' reductions called directly (axis=None: over every element): ndarray.max and
# np.all add a Python frame per call on the step's path
_all = np.logical_and.reduce


class Parameters:
    """Writes ``p = [vec(u_ini); vec(y_ini); vec(y_ref); vec(u_ref); λ_g; λ_y]`` into the
    evaluator's input buffer.

    Parameters
    ----------
    buffer : ndarray
        The input buffer of the compiled QP data function (written in place).
    spec : ProblemSpec
        The problem (sizes and slices).
    """

    def __init__(self, buffer: np.ndarray, spec: ProblemSpec) -> None:
        self.buffer = buffer
        self.m, self.p, self.T_ini, self.N = spec.m, spec.p, spec.T_ini, spec.N
        self._sl = spec.param_slices()
        # the constructor's bounds: the per-call bounds' defaults and the sides with rows
        self._stacked = dict(zip(BOUNDS, spec.stacked_bounds(), strict=True))
        self._bounds = self._stacked if spec.bound_params else None
        self._extra = spec.extra if spec.n_extra else None
        self._every = spec.per_call_bounds  # rows on every side

    def window(self, w, name: str, channels: int) -> np.ndarray:
        """A window ``(T_ini, channels)`` read from ``w``.

        Parameters
        ----------
        w : array_like
            The window.
        name : str
            Argument name for messages.
        channels : int
            Its channel count.

        Returns
        -------
        ndarray
        """
        a = as_signal(w, name, channels)
        if a.shape[0] != self.T_ini:
            raise ValueError(
                f"{name} must have T_ini = {self.T_ini} rows (samples), got shape {a.shape}"
            )
        return a

    def fill_fast(self, u_ini, y_ini, y_ref, u_ref, lambda_g, lambda_y, default_g, default_y):
        """The parameters from finite float64 arrays of the exact shapes, no ``u_ref``, and
        weights that are finite Python floats > 0 (given, or the controller's own when None;
        what ``simulate`` passes): ``(λ_g, λ_y)``, or None with nothing written, which
        leaves the general path (its conversions cost more than the checks here) to read or
        reject the arguments.

        Parameters
        ----------
        u_ini, y_ini, y_ref, u_ref : object
            The window's arguments.
        lambda_g, lambda_y : object
            The per-call weights or None.
        default_g, default_y : float
            The controller's weights.

        Returns
        -------
        tuple of float or None
        """
        m, p, Ti, N = self.m, self.p, self.T_ini, self.N
        lam_g = default_g if lambda_g is None else lambda_g
        lam_y = default_y if lambda_y is None else lambda_y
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
            and _all(np.isfinite(u_ini), axis=None)
            and _all(np.isfinite(y_ini), axis=None)
            and _all(np.isfinite(y_ref), axis=None)
        ):
            return None
        self._write(u_ini, y_ini, y_ref, None, lam_g, lam_y)
        return lam_g, lam_y

    def fill(self, u_ini, y_ini, y_ref, u_ref, lam_g, lam_y) -> None:
        """Read and write the arguments of one window (``u_ini``, ``y_ini`` already read).

        Parameters
        ----------
        u_ini, y_ini : ndarray (T_ini, ·)
            Windows.
        y_ref, u_ref : array_like
            References (``u_ref`` None for 0).
        lam_g, lam_y : float
            Weights.
        """
        # both references are read (and may be rejected) before anything is written
        r_y = as_trajectory(y_ref, self.N, self.p, "y_ref")
        r_u = None if u_ref is None else as_trajectory(u_ref, self.N, self.m, "u_ref")
        self._write(u_ini, y_ini, r_y, r_u, lam_g, lam_y)

    def _write(self, u_ini, y_ini, y_ref, u_ref, lam_g, lam_y) -> None:
        """Write arguments already read: windows ``(T_ini, ·)``, references ``(horizon, ·)``
        or ``(·,)`` (held over the horizon), ``u_ref`` None for 0."""
        m, p, Ti, N = self.m, self.p, self.T_ini, self.N
        prm, sl = self.buffer, self._sl
        prm[sl["u_ini"]].reshape(Ti, m)[...] = u_ini
        prm[sl["y_ini"]].reshape(Ti, p)[...] = y_ini
        prm[sl["y_ref"]].reshape(N, p)[...] = y_ref
        prm[sl["u_ref"]].reshape(N, m)[...] = 0.0 if u_ref is None else u_ref
        prm[sl["lambda_g"]] = lam_g
        prm[sl["lambda_y"]] = 1.0 if lam_y is None else lam_y  # unread with a hard window
        if self._bounds is not None:
            for arg, block in BOUNDS.items():
                prm[sl[block]] = self._bounds[arg]
        if self._extra is not None:
            prm[sl["extra"]] = self._extra.defaults

    def per_call(self, bounds: dict, params) -> None:
        """Read and write one call's bounds and user parameters (after :meth:`fill`, which
        wrote their defaults); nothing is written when one of them is refused.

        Parameters
        ----------
        bounds : dict
            ``u_min``, ``u_max``, ``y_min``, ``y_max`` (None: the constructor's), each a
            scalar, ``(m,)``/``(p,)`` or ``(horizon, m)``/``(horizon, p)``; ``±inf`` entries
            are sides without a bound in this call.
        params : dict or None
            The user terms' parameters.

        Raises
        ------
        ValueError
            A bound on a side the QP has no rows for (:meth:`needs_rows`), of a wrong
            shape, NaN, an infinity on the wrong side, or a lower bound above the upper one.
        """
        vals = self.read_bounds(bounds)
        if vals and self._needs(vals):
            raise ValueError(f"{', '.join(vals)}: the QP has no rows for these bounds")
        writes = [] if params is None else read_params(params, self._shapes())
        prm, sl = self.buffer, self._sl
        if self._bounds is not None:  # else the given bounds are the constructor's
            for arg, a in vals.items():
                prm[sl[BOUNDS[arg]]] = a
        base = sl["extra"].start if writes else 0
        for k, a in writes:
            prm[base + k : base + k + a.size] = a

    def read_bounds(self, bounds: dict) -> dict:
        """The given per-call bounds (None: not given) as time-major ``(horizon·c,)`` arrays.

        Parameters
        ----------
        bounds : dict
            Argument name -> value or None.

        Returns
        -------
        dict of str to ndarray

        Raises
        ------
        ValueError, TypeError
            A bound of a wrong shape or type, NaN, an infinity on the wrong side, or a lower
            bound above the upper one (the constructor's on the sides not given).
        """
        out = {}
        for arg, v in bounds.items():
            if v is not None:
                c, sign = (self.m if arg[0] == "u" else self.p), (-1.0 if arg[2:] == "min" else 1.0)
                out[arg] = per_call_bound(v, self.N, c, arg, sign)
        for ch in "uy":  # with the constructor's on the sides not given
            lo = out.get(f"{ch}_min", self._stacked[f"{ch}_min"])
            hi = out.get(f"{ch}_max", self._stacked[f"{ch}_max"])
            if (f"{ch}_min" in out or f"{ch}_max" in out) and np.any(lo > hi):
                raise ValueError(f"{ch}_min > {ch}_max in this call's bounds")
        return out

    def needs_rows(self, bounds: dict) -> bool:
        """Whether a per-call bound is finite on a side the QP has no rows for (the
        controller then adds them, once: ``per_call_bounds=True``).

        Parameters
        ----------
        bounds : dict
            The per-call bounds given (argument -> value, not None; read with
            :meth:`read_bounds`).

        Returns
        -------
        bool
        """
        return self._needs(self.read_bounds(bounds))

    def _needs(self, vals: dict) -> bool:
        if self._bounds is None:  # no bound parameters: any change needs them
            return any(not np.array_equal(a, self._stacked[k]) for k, a in vals.items())
        if self._every:
            return False
        # rows exist where the constructor's bound is finite (docs/problem.md)
        return any(
            bool(np.any(np.isfinite(a) & ~np.isfinite(self._stacked[k]))) for k, a in vals.items()
        )

    def _shapes(self) -> dict:
        return {} if self._extra is None else self._extra.shapes
