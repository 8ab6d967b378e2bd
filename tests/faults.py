"""Test utilities for the reliability tests: a fault-injecting QP backend and a cache worker.

:class:`FaultyBackend` wraps a real backend and, on chosen calls, misbehaves in one of the
ways a solver can at run time (:data:`FAULTS`). Install it with
``ctrl.wrap_backends(lambda b, k: FaultyBackend(b, plan) if k == 0 else b)``.
"""

from __future__ import annotations

from collections import Counter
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
    "infeasible": "reports infeasibility (ok=False): last iterate, a ray as multipliers",
    "malformed": "returns x of the wrong length with ok=True",
}


class WrappedBackend:
    """A backend around ``inner``: ``setup`` and ``reset`` go to it, subclasses set ``solve``."""

    name = "wrapped"

    def __init__(self, inner) -> None:
        self.inner = inner

    def setup(self, *args) -> None:
        self.inner.setup(*args)

    def reset(self) -> None:
        self.inner.reset()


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
    clock : callable, optional
        Gives the index the plan is read at (default: this backend's own call count); the
        fallback solver, called only when the primary failed, follows the primary's count so
        that one plan names the control steps for both.
    """

    def __init__(
        self,
        inner,
        plan: Mapping[int, str] | Callable,
        seed: int = 0,
        clock: Callable[[], int] | None = None,
    ) -> None:
        self.inner = inner
        self.name = f"faulty-{inner.name}"
        self.options = getattr(inner, "options", {})
        self._plan = plan.get if isinstance(plan, Mapping) else plan
        self._rng = np.random.default_rng(seed)
        self.calls = 0
        self._clock = clock
        #: fault kind -> number injected; ``last``: (call index, kind) of the latest fault
        #: (counters, not a log: a long run must not grow the wrapper's memory)
        self.injected: Counter = Counter()
        self.n_injected = 0
        self.last: tuple[int, str] | None = None

    def reset(self) -> None:
        self.inner.reset()

    # the ℓ1 row screening's hooks pass through, so that injected runs keep its behaviour
    @property
    def uses_prediction(self) -> bool:
        return getattr(self.inner, "uses_prediction", False)

    def predict(self, x, y, w) -> None:
        self.inner.predict(x, y, w)

    def warm_start(self, x, y, w) -> None:
        self.inner.warm_start(x, y, w)

    def set_deadline(self, deadline) -> None:
        hook = getattr(self.inner, "set_deadline", None)
        if hook is not None:
            hook(deadline)

    def setup(self, *args) -> None:
        self.inner.setup(*args)

    def solve(self, P, P_changed, q, b, l, u):
        k = self.calls if self._clock is None else self._clock()
        self.calls += 1
        kind = self._plan(k)
        if kind is None:
            return self.inner.solve(P, P_changed, q, b, l, u)
        if kind not in FAULTS:
            raise ValueError(f"unknown fault {kind!r}; known: {sorted(FAULTS)}")
        self.injected[kind] += 1
        self.n_injected += 1
        self.last = (k, kind)
        if kind == "raise":
            raise RuntimeError(f"injected solver crash at call {k}")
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
        elif kind == "infeasible":
            # what a solver answers when the bounds cannot be met (e.g. tightened mid-run)
            # its multipliers are then a certificate (a ray), not an active set
            res.x = res.x + self._rng.standard_normal(n)
            res.y = self._rng.standard_normal(res.y.size)
            res.w = self._rng.standard_normal(res.w.size)
            res.ok, res.status = False, "primal infeasible"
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
    """Wrap ``ctrl``'s primary, fallback or both backends with :class:`FaultyBackend`.

    With ``which="both"`` the plan's index is the primary's call count, i.e. the number of
    :meth:`DeePC.solve` calls since the injection, for both solvers."""
    if which not in ("primary", "fallback", "both"):
        raise ValueError(f"which must be 'primary', 'fallback' or 'both', got {which!r}")
    made = []

    def wrap(backend, k):
        if (which == "primary" and k != 0) or (which == "fallback" and k != 1):
            return backend
        clock = None
        if which == "both" and k == 1:
            primary = made[0]
            clock = lambda: primary.calls - 1  # noqa: E731 - the step the primary just failed
        fb = FaultyBackend(backend, plan, seed=seed + k, clock=clock)
        made.append(fb.bind_structure(ctrl.form.A, ctrl.form.C))
        return fb

    ctrl.wrap_backends(wrap)
    # the faults live in the solvers: a step answered by re-solving the previous active set
    # (DeePC.reuse_active_set) never reaches them
    ctrl.reuse_active_set = False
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


def build_in_cache(directory: str, barrier=None, results=None) -> tuple[bool, list[float], str]:
    """Worker of the concurrent-build test: compile one fixed function into ``directory``
    (after all workers reached ``barrier``, so that they race), evaluate it once; the
    outcome goes to the queue ``results`` when given."""
    import casadi as ca

    from deepc_casadi.codegen import compile_function

    x = ca.SX.sym("x", 4)
    fn = ca.Function("race_probe", [x], [ca.vertcat(x * 3.0, ca.sin(x[0]) + x[3] ** 2)])
    if barrier is not None:
        barrier.wait(timeout=120)
    cf = compile_function(fn, directory=directory)
    cf.arg[:] = [0.1, 0.2, 0.3, 0.4]
    out = (cf.compiled, cf().tolist(), str(cf.library))
    if results is not None:
        results.put(out)
    return out
