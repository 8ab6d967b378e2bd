"""QP solver backends behind one interface, selected by name.

``"proxqp"`` (default), ``"osqp"`` and ``"daqp"`` are called natively (persistent or
warm-started with the previous multipliers); any other name known to
``qpsolvers`` (e.g. ``"daqp"``, ``"clarabel"``) is called through ``qpsolvers.solve_problem``.
"""

from __future__ import annotations

import qpsolvers

from .base import BackendResult, QPBackend
from .daqp import DAQPBackend
from .generic import QpsolversBackend
from .osqp import OSQPBackend
from .proxqp import ProxQPBackend

__all__ = ["BackendResult", "QPBackend", "make_backend", "available_solvers"]

_NATIVE = {"proxqp": ProxQPBackend, "osqp": OSQPBackend, "daqp": DAQPBackend}


def available_solvers() -> list[str]:
    """Names accepted by ``DeePC(solver=...)`` on this installation."""
    return sorted(set(_NATIVE) | set(qpsolvers.available_solvers))


def make_backend(name: str, options: dict | None = None) -> QPBackend:
    """Backend instance for solver ``name``; ``ValueError`` listing the choices otherwise."""
    if not isinstance(name, str):
        raise TypeError(f"solver must be a string, got {type(name).__name__}")
    key = name.lower()
    if key in _NATIVE:
        return _NATIVE[key](options)
    if key in qpsolvers.available_solvers:
        return QpsolversBackend(key, options)
    raise ValueError(
        f"unknown solver {name!r}; available on this machine: {', '.join(available_solvers())}"
    )
