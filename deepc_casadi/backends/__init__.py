"""QP solver backends behind one interface, selected by name.

``"proxqp"`` (default), ``"osqp"`` and ``"daqp"`` are called natively (persistent or
warm-started with the previous multipliers); any other name known to
``qpsolvers`` (e.g. ``"clarabel"``) is called through ``qpsolvers.solve_problem``. For the ℓ1
dual, proxqp is wrapped in the exact row screening of :mod:`.screening` (option
``"screening": False`` turns it off).
"""

from __future__ import annotations

from collections.abc import Mapping

import qpsolvers

from .base import BackendResult, QPBackend, _shown
from .daqp import DAQPBackend
from .generic import QpsolversBackend
from .osqp import OSQPBackend
from .proxqp import ProxQPBackend
from .screening import ScreenedBackend

__all__ = [
    "BackendResult",
    "QPBackend",
    "make_backend",
    "available_solvers",
    "check_solver_options",
]

_NATIVE = {"proxqp": ProxQPBackend, "osqp": OSQPBackend, "daqp": DAQPBackend}


def available_solvers() -> list[str]:
    """Names accepted by ``DeePC(solver=...)`` on this installation.

    Returns
    -------
    list of str
        Sorted names: the natively called ``"daqp"``, ``"osqp"`` and ``"proxqp"`` and every
        solver ``qpsolvers`` finds installed.
    """
    return sorted(set(_NATIVE) | set(qpsolvers.available_solvers))


def check_solver_options(name: str, options: dict | None) -> dict:
    """Check ``solver_options`` for solver ``name`` with that backend's own rules.

    Each backend declares its option names and how each value is checked
    (:attr:`QPBackend.option_checks`); ``"screening"`` (a bool) is this module's.

    Parameters
    ----------
    name : str
        An installed solver (:func:`available_solvers`).
    options : dict or None
        The settings received.

    Returns
    -------
    dict
        A copy of ``options`` without ``"screening"``.

    Raises
    ------
    TypeError, ValueError
        Naming the solver and the option: unknown name, NaN, wrong type, out of range.
    """
    if options is not None and not isinstance(options, Mapping):
        raise TypeError(
            f"solver_options must be a dict of solver settings or None, got {_shown(options)}"
        )
    options = dict(options or {})
    screening = options.pop("screening", True)
    if not isinstance(screening, bool):
        raise TypeError(f"solver_options['screening'] must be True or False, got {screening!r}")
    key = name.lower()
    if key in _NATIVE:
        return _NATIVE[key].check_options(options)
    return QpsolversBackend.check_options(options, key)


#: working sets of the ℓ1 screening up to this many rows start proxqp with μ_in = SMALL_SET_MU_IN
SMALL_SET, SMALL_SET_MU_IN = 80, 1e-3
#: outer iterations of a working set's proxqp solve (the full problem keeps max_iter): an
#: infeasible window's set would otherwise run long before the full problem's certificate
SET_MAX_ITER = 120
#: the ℓ1 screening's working sets are scaled by the whole dual's Ruiz equilibration
#: (computed once per data) instead of proxqp's own per set (docs/performance.md)
SCALE_SETS = True
#: solvers that get the row screening on the ℓ1 dual: proxqp's cost grows with the rows
#: (2.2 against 3.9 ms per paper step); DAQP's does not (0.47 against 0.36 ms: slower), and
#: OSQP's setup per working set would cost more than it saves
_SCREENED = ("proxqp",)


def make_backend(name: str, options: dict | None = None, screen_rows=None) -> QPBackend:
    """Backend instance for solver ``name``; ``ValueError`` listing the choices otherwise.

    ``screen_rows`` (indices of rows of ``C`` that are mostly inactive, e.g. the ℓ1 dual's
    ``|Mᵀν| <= λ_g``) wraps proxqp in :class:`ScreenedBackend` unless
    ``options["screening"]`` is False.

    Parameters
    ----------
    name : str
        Solver name, case-insensitive: one of :func:`available_solvers`.
    options : dict, optional
        Solver settings passed to the backend; the key ``"screening"`` (bool, default True)
        is taken out and only switches the row screening.
    screen_rows : array_like of int, optional
        Rows of ``C`` that the screening may leave out; None or empty: no screening.

    Returns
    -------
    QPBackend
        A backend not yet set up (:meth:`QPBackend.setup` comes next).

    Raises
    ------
    TypeError
        If ``name`` is not a string or ``options["screening"]`` is not a bool.
    ValueError
        If no installed solver has that name.
    """
    if not isinstance(name, str):
        raise TypeError(f"solver must be a string, got {type(name).__name__}")
    key = name.lower()
    options = dict(options or {})
    screening = options.pop("screening", True)
    if not isinstance(screening, bool):
        raise TypeError(f"solver_options['screening'] must be True or False, got {screening!r}")
    if key in _SCREENED and screening and screen_rows is not None and len(screen_rows):
        cls, scale = _NATIVE[key], SCALE_SETS

        # working sets are re-initialised every step: without the equilibration (costlier
        # than the solve there), and up to SMALL_SET rows with a smaller initial penalty
        # μ_in (started near their solution, 6-15 instead of 13-18 iterations; larger sets
        # need more with it, docs/performance.md); the full problem keeps the options as given.
        # A dual with bound multipliers (``bounded``: their columns scaled over several
        # octaves) keeps the equilibration: without it proxsuite ran to its iteration limit
        # on working sets of rocket-like (docs/performance.md, "The zoo")
        def factory(rows, bounded=False):
            mu_in = SMALL_SET_MU_IN if rows is not None and rows <= SMALL_SET else None
            if rows is None:
                return cls({"preconditioner": bounded, "mu_in": mu_in, **options})
            # sets the screening scales get no equilibration of their own
            pre = bounded and not scale
            opts = {"preconditioner": pre, "mu_in": mu_in, "max_iter": SET_MAX_ITER}
            return cls({**opts, **options})

        return ScreenedBackend(factory, screen_rows, full=cls(options), scale=scale)
    if key in _NATIVE:
        return _NATIVE[key](options)
    if key in qpsolvers.available_solvers:
        return QpsolversBackend(key, options)
    raise ValueError(
        f"unknown solver {name!r}; available on this machine: {', '.join(available_solvers())}"
    )
