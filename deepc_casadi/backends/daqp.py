"""DAQP (dual active-set), called natively with the previous multipliers as warm start.

An active-set method suits the ℓ1 dual: of its ~600 rows only a few dozen are active, and
the active set moves little between control steps. ``eps_prox < 0`` lets DAQP regularize the
singular Hessian of the dual (its ν and μ blocks have no curvature).
"""

from __future__ import annotations

import daqp as _daqp
import numpy as np

from .base import BackendResult, QPBackend, dense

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
}


class DAQPBackend(QPBackend):
    name = "daqp"
    # eps_prox > 0 forces proximal-point iterations: on the paper system 0.4 ms per ℓ1 step
    # against 13 ms with the automatic choice (-1); the fixed point is the exact solution
    defaults = {
        "eps_prox": 1e-6,
        "primal_tol": 1e-9,
        "dual_tol": 1e-12,
        "iter_limit": 2000,
        "warm_start": True,
    }

    def setup(self, P, q, A, b, C, l, u) -> None:
        self._n_eq = A.shape[0]
        self._K = np.ascontiguousarray(np.vstack([dense(A), dense(C)]))
        self._sense = np.concatenate(
            [np.full(self._n_eq, _EQUALITY, dtype=np.int32), np.zeros(C.shape[0], np.int32)]
        )
        self._H = np.ascontiguousarray(dense(P))
        self._lam = None
        self._settings = {k: v for k, v in self.options.items() if k != "warm_start"}

    def reset(self) -> None:
        self._lam = None

    def warm_start(self, x, y, w) -> None:
        self._lam = np.concatenate([y, w]).astype(float)

    def solve(self, P, P_changed, q, b, l, u) -> BackendResult:
        if P_changed:
            self._H = np.ascontiguousarray(P.toarray())
        bu = np.concatenate([b, u])
        bl = np.concatenate([b, l])
        kw = dict(self._settings)
        if self.options["warm_start"] and self._lam is not None:
            kw["dual_start"] = self._lam
        x, _, flag, info = _daqp.solve(self._H, q, self._K, bu, bl, self._sense.copy(), **kw)
        lam = np.asarray(info["lam"], dtype=float)
        ok = flag in (1, 2)
        self._lam = lam if ok else None
        x = np.asarray(x, dtype=float)
        return BackendResult(
            x,
            lam[: self._n_eq],
            lam[self._n_eq :],
            ok,
            _MESSAGES.get(flag, f"exitflag {flag}"),
            int(info["iterations"]),
        )
