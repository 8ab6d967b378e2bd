"""A backend wrapper that turns a solver's exception or malformed answer into a failed result.

A QP solver called every control step can throw (a numerical error inside proxsuite, a
memory error, a bug in a binding) or return arrays of the wrong size; either would otherwise
escape :meth:`DeePC.solve` or crash its checks. Wrapped, such a step is an ordinary failed
solve (``ok=False`` with the reason in ``status``), which the controller's fallback handles.
Exceptions raised while *building* the solver (``setup``) are not caught: they are
configuration errors.
"""

from __future__ import annotations

import numpy as np

from .base import BackendResult, QPBackend

__all__ = ["GuardedBackend", "update_matrices"]


class GuardedBackend(QPBackend):
    """Delegate to ``inner``; a raising or malformed ``solve`` becomes a failed result.

    Parameters
    ----------
    inner : QPBackend
        The backend doing the work (replaceable: :meth:`DeePC.wrap_backends` swaps it).
    """

    def __init__(self, inner: QPBackend) -> None:
        self._deadline = None
        self.inner = inner
        self._sizes = None

    @property
    def inner(self) -> QPBackend:
        """The wrapped backend; replacing it moves the current deadline to the new one."""
        return self._inner

    @inner.setter
    def inner(self, backend: QPBackend) -> None:
        old = getattr(self, "_inner", None)
        if old is not None and self._deadline is not None:
            # a wrapper without the hook would leave the old backend's deadline for ever
            _forward(old, "set_deadline", None)
        self._inner = backend
        if self._deadline is not None:
            _forward(backend, "set_deadline", self._deadline)

    @property
    def name(self) -> str:  # type: ignore[override]
        """The inner backend's name."""
        return self.inner.name

    @property
    def options(self) -> dict:  # type: ignore[override]
        """The inner backend's options."""
        return self.inner.options

    @property
    def uses_prediction(self) -> bool:  # type: ignore[override]
        """Whether the inner backend uses :meth:`predict`."""
        return getattr(self.inner, "uses_prediction", False)

    @property
    def active_set(self) -> bool:  # type: ignore[override]
        """Whether the inner backend is an active-set method."""
        return getattr(self.inner, "active_set", False)

    def predict(self, x, y, w) -> None:
        """Pass a guess of the next solution to the inner backend.

        Parameters
        ----------
        x, y, w : ndarray
            As in :meth:`QPBackend.predict`.
        """
        _forward(self.inner, "predict", x, y, w)

    def set_deadline(self, deadline: float | None) -> None:
        """Pass the step's deadline to the inner backend.

        Parameters
        ----------
        deadline : float or None
            As in :meth:`QPBackend.set_deadline`.
        """
        self._deadline = deadline
        _forward(self.inner, "set_deadline", deadline)

    def setup(self, P, q, A, b, C, l, u) -> None:
        """Record the problem sizes and set up the inner backend (its errors propagate).

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The QP ``min ½zᵀPz + qᵀz, A z = b, l <= C z <= u`` as in :meth:`QPBackend.setup`
            (shapes ``(n, n)``, ``(n,)``, ``(n_eq, n)``, ``(n_eq,)``, ``(n_in, n)``,
            ``(n_in,)``).
        """
        self._sizes = (P.shape[0], A.shape[0], C.shape[0])
        self.inner.setup(P, q, A, b, C, l, u)

    def update_matrices(self, P, q, A, b, C, l, u, x_map=None) -> None:
        """Record the sizes and update the inner backend in place (:func:`update_matrices`).

        Parameters
        ----------
        P, q, A, b, C, l, u : sparse matrices and ndarrays
            The new QP, as in :meth:`setup`.
        x_map : callable, optional
            ``z_old -> z_new`` for the warm start (None: dropped).
        """
        self._sizes = (P.shape[0], A.shape[0], C.shape[0])
        update_matrices(self.inner, (P, q, A, b, C, l, u), x_map)

    def _failed(self, reason: str) -> BackendResult:
        n, n_eq, n_in = self._sizes
        return BackendResult(np.full(n, np.nan), np.zeros(n_eq), np.zeros(n_in), False, reason)

    def solve(self, P, P_changed, q, b, l, u) -> BackendResult:
        """Solve with the inner backend; an exception or a wrong-sized answer becomes a failure.

        After such a failure the inner backend's warm start is reset. The returned arrays are
        flat float arrays of the sizes given to :meth:`setup`.

        Parameters
        ----------
        P : scipy.sparse.csc_matrix, shape (n, n)
            Hessian with the sparsity pattern given to :meth:`setup`.
        P_changed : bool
            Whether the values of ``P`` changed since the previous call.
        q, b, l, u : ndarray
            New linear cost ``(n,)``, equality right-hand side ``(n_eq,)`` and row bounds
            ``(n_in,)``.

        Returns
        -------
        BackendResult
            Solution and multipliers (upper side positive); ``ok=False`` when the solver fails.
        """
        try:
            res = self.inner.solve(P, P_changed, q, b, l, u)
        except Exception as exc:  # noqa: BLE001 - whatever the solver raises, the step failed
            self.inner.reset()
            return self._failed(f"raised {type(exc).__name__}: {exc}")
        return self._checked(res)

    def refine(self) -> BackendResult | None:
        """The inner backend's refinement of its last answer (``refine()``), checked like a
        solve; None when it has none.

        Returns
        -------
        BackendResult or None
        """
        method = getattr(self.inner, "refine", None)
        if method is None:
            return None
        try:
            res = method()
        except Exception as exc:  # noqa: BLE001 - whatever the solver raises, the step failed
            self.inner.reset()
            return self._failed(f"raised {type(exc).__name__}: {exc}")
        return None if res is None else self._checked(res)

    def _checked(self, res) -> BackendResult:
        """``res`` as flat float arrays of the set-up sizes, or a failure saying why not."""
        n, n_eq, n_in = self._sizes
        try:
            x = np.asarray(res.x, dtype=float).reshape(-1)
            y = np.asarray(res.y, dtype=float).reshape(-1)
            w = np.asarray(res.w, dtype=float).reshape(-1)
        except (AttributeError, TypeError, ValueError) as exc:
            self.inner.reset()
            return self._failed(f"malformed result ({type(exc).__name__}: {exc})")
        if x.shape != (n,) or y.shape != (n_eq,) or w.shape != (n_in,):
            self.inner.reset()
            return self._failed(
                f"malformed result: x, y, w of sizes {x.size}, {y.size}, {w.size}, "
                f"expected {n}, {n_eq}, {n_in}"
            )
        res.x, res.y, res.w = x, y, w
        return res

    def reset(self) -> None:
        """Reset the inner backend's warm start."""
        self.inner.reset()

    def warm_start(self, x, y, w) -> None:
        """Pass the warm start to the inner backend.

        Parameters
        ----------
        x, y, w : ndarray
            Primal point ``(n,)``, equality multipliers ``(n_eq,)`` and row multipliers
            ``(n_in,)`` (upper side positive).
        """
        self.inner.warm_start(x, y, w)


def _forward(backend, hook: str, *args) -> None:
    """Call an optional hook of ``backend`` (a wrapper may not have it)."""
    method = getattr(backend, hook, None)
    if method is not None:
        method(*args)


def update_matrices(backend, qp: tuple, x_map) -> None:
    """``backend.update_matrices(*qp, x_map)``, or its ``setup(*qp)`` when it has none (a
    user's wrapper of :meth:`DeePC.wrap_backends`).

    Parameters
    ----------
    backend : QPBackend or wrapper
        The backend.
    qp : tuple
        ``(P, q, A, b, C, l, u)``.
    x_map : callable or None
        The warm start's map (:meth:`QPBackend.update_matrices`).
    """
    method = getattr(backend, "update_matrices", None)
    if method is None:
        backend.setup(*qp)
    else:
        method(*qp, x_map)
