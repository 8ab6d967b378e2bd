"""The small interface every QP backend implements.

Problem form (fixed library-wide): ``min ½ zᵀPz + qᵀz  s.t.  A z = b,  l <= C z <= u``.
Multiplier convention of :class:`BackendResult`: Lagrangian
``½zᵀPz + qᵀz + yᵀ(Az - b) + wᵀCz`` with ``w_i > 0`` where the upper bound ``u_i`` is active
and ``w_i < 0`` where the lower bound is (proxsuite's and OSQP's convention).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

__all__ = ["BackendResult", "QPBackend", "BIG", "dense"]

# proxsuite treats magnitudes >= 1e20 as "no bound"; the other backends accept ±inf.
BIG = 1e20


@dataclass
class BackendResult:
    """What a backend returns for one solve."""

    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    ok: bool
    status: str
    iterations: int = 0


class QPBackend(ABC):
    """Base class: a persistent solver for one QP structure.

    Subclasses implement :meth:`setup` (first numbers, build the solver once) and
    :meth:`solve` (new numbers, warm-started solve). ``P`` keeps its sparsity pattern;
    ``P_changed`` tells whether its values moved since the last call.
    """

    name = "base"
    #: options a user may pass through ``solver_options``
    defaults: dict = {}

    def __init__(self, options: dict | None = None) -> None:
        self.options = {**self.defaults, **(options or {})}

    @abstractmethod
    def setup(self, P: sp.csc_matrix, q, A: sp.csc_matrix, b, C: sp.csc_matrix, l, u) -> None:
        """Build the solver for this structure with the first numbers."""

    @abstractmethod
    def solve(self, P: sp.csc_matrix, P_changed: bool, q, b, l, u) -> BackendResult:
        """Solve with new numbers (same sparsity), warm-started where supported."""

    def reset(self) -> None:  # noqa: B027 - optional hook, a no-op by default
        """Forget the warm start."""

    def warm_start(self, x, y, w) -> None:  # noqa: B027 - optional hook, a no-op by default
        """Use ``(x, y, w)`` (this structure's sizes) as the warm start of the next solve."""


def dense(M) -> np.ndarray | None:
    """A dense float array of a scipy sparse or array-like matrix."""
    if M is None:
        return None
    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)
