"""Test utilities for the reliability tests: a fault-injecting QP backend and a cache worker.

:class:`FaultyBackend` wraps a real backend and, on chosen calls, misbehaves in one of the
ways a solver can at run time (:data:`FAULTS`). Install it with
``ctrl.wrap_backends(lambda b, k: FaultyBackend(b, plan) if k == 0 else b)``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping

import numpy as np

__all__ = ["FAULTS", "FaultyBackend", "build_in_cache", "small_lti_data"]

#: fault kind -> what the wrapped solver does on that call
FAULTS = {
    "raise": "raises RuntimeError inside solve",
    "nan": "returns x = NaN with ok=True ('solved')",
    "wrong": "returns a perturbed x and shuffled multipliers with ok=True",
    "infeasible_point": "returns x scaled by 50 (violating rows) with ok=True",
    "timeout": "returns its current iterate with ok=False, status 'time limit reached'",
    "iteration_limit": "stops after one iteration (real solver, max 1 iteration) with ok=False",
    "infeasible": "is handed row bounds l > u (an empty feasible set) and answers that",
    "malformed": "returns x of the wrong length with ok=True",
}


class FaultyBackend:
    """Wrap ``inner`` (a set-up ``QPBackend``); misbehave on chosen calls.

    Parameters
    ----------
    inner : QPBackend
        The real backend.
    plan : mapping int -> str, or callable(int) -> str or None
        Fault kind (a key of :data:`FAULTS`) for the 0-based call index, None for a normal
        call.
    seed : int
        Seeds the perturbations.
    """

    def __init__(self, inner, plan: Mapping[int, str] | Callable, seed: int = 0) -> None:
        self.inner = inner
        self.name = f"faulty-{inner.name}"
        self.options = getattr(inner, "options", {})
        self._plan = plan.get if isinstance(plan, Mapping) else plan
        self._rng = np.random.default_rng(seed)
        self.calls = 0
        #: (call index, fault kind) of every injected fault
        self.injected: list[tuple[int, str]] = []

    def reset(self) -> None:
        self.inner.reset()

    def setup(self, *args) -> None:
        self.inner.setup(*args)

    def solve(self, P, P_changed, q, b, l, u):
        k = self.calls
        self.calls += 1
        kind = self._plan(k)
        if kind is None:
            return self.inner.solve(P, P_changed, q, b, l, u)
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r}; known: {sorted(FAULTS)}")
        self.injected.append((k, kind))
        if kind == "raise":
            raise RuntimeError(f"injected solver crash at call {k}")
        if kind == "infeasible":
            fin = np.isfinite(l) & np.isfinite(u)
            lo, hi = l.copy(), u.copy()
            lo[fin] = u[fin] + 1.0 + np.abs(u[fin])
            # rows with one finite side: make the finite side impossible against the other
            lo[np.isfinite(u) & ~fin] = u[np.isfinite(u) & ~fin] + 1.0
            hi[np.isfinite(l) & ~fin] = l[np.isfinite(l) & ~fin] - 1.0
            return self.inner.solve(P, P_changed, q, b, lo, hi)
        if kind == "iteration_limit":
            return self._one_iteration(P, P_changed, q, b, l, u)
        res = self.inner.solve(P, P_changed, q, b, l, u)
        n = res.x.size
        if kind == "nan":
            res.x = np.full(n, np.nan)
            res.ok, res.status = True, "solved"
        elif kind == "wrong":
            res.x = res.x + 0.1 * (1.0 + np.abs(res.x)) * self._rng.standard_normal(n)
            res.w = self._rng.permutation(res.w)
            res.y = res.y * (1.0 + self._rng.standard_normal(res.y.size))
            res.ok, res.status = True, "solved"
        elif kind == "infeasible_point":
            res.x = 50.0 * res.x + 1.0
            res.ok, res.status = True, "solved"
        elif kind == "timeout":
            res.x = res.x + 1e-3 * self._rng.standard_normal(n)
            res.ok, res.status = False, "time limit reached"
        elif kind == "malformed":
            res.x = res.x[:-1]
            res.ok, res.status = True, "solved"
        return res

    def _one_iteration(self, P, P_changed, q, b, l, u):
        """A real solver stopped at its iteration limit: a fresh backend of the same kind
        with ``max_iter`` / ``iter_limit`` = 1, set up on this step's numbers."""
        from deepc_casadi.backends import make_backend

        key = {"daqp": "iter_limit"}.get(self.inner.name, "max_iter")
        limited = make_backend(self.inner.name, {key: 1})
        A, C = self._structure
        limited.setup(P, q, A, b, C, l, u)
        return limited.solve(P, True, q, b, l, u)

    def bind_structure(self, A, C) -> FaultyBackend:
        """Give the constant constraint matrices (needed by the ``iteration_limit`` fault)."""
        self._structure = (A, C)
        return self


def inject(ctrl, plan, which: str = "primary", seed: int = 0) -> list[FaultyBackend]:
    """Wrap ``ctrl``'s primary, fallback or both backends with :class:`FaultyBackend`."""
    made = []

    def wrap(backend, k):
        if (which == "primary" and k != 0) or (which == "fallback" and k != 1):
            return backend
        fb = FaultyBackend(backend, plan, seed=seed + k).bind_structure(ctrl.form.A, ctrl.form.C)
        made.append(fb)
        return fb

    ctrl.wrap_backends(wrap)
    return made


def small_lti_data(T: int = 200, seed: int = 0, noise: float = 0.0):
    """Data of a stable 2-state, 1-input, 1-output system: ``(u, y, (A, B, C))``."""
    rng = np.random.default_rng(seed)
    A = np.array([[0.9, 0.2], [0.0, 0.8]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    u = rng.normal(size=(T, 1))
    x = np.zeros(2)
    y = np.zeros((T, 1))
    for t in range(T):
        y[t] = C @ x
        x = A @ x + B @ u[t]
    y = y + noise * rng.normal(size=y.shape)
    return u, y, (A, B, C)


def build_in_cache(directory: str, start_at: float) -> tuple[bool, list[float], str]:
    """Worker of the concurrent-build test: compile one fixed function into ``directory``
    at wall time ``start_at`` (so that two processes race), evaluate it once."""
    import casadi as ca

    from deepc_casadi.codegen import compile_function

    x = ca.SX.sym("x", 4)
    fn = ca.Function("race_probe", [x], [ca.vertcat(x * 3.0, ca.sin(x[0]) + x[3] ** 2)])
    delay = start_at - time.time()
    if delay > 0:
        time.sleep(delay)
    cf = compile_function(fn, directory=directory)
    cf.arg[:] = [0.1, 0.2, 0.3, 0.4]
    return cf.compiled, cf().tolist(), str(cf.library)
