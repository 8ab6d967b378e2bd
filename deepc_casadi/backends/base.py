"""The small interface every QP backend implements.

Problem form (fixed library-wide): ``min ½ zᵀPz + qᵀz  s.t.  A z = b,  l <= C z <= u``.
Multiplier convention of :class:`BackendResult`: Lagrangian
``½zᵀPz + qᵀz + yᵀ(Az - b) + wᵀCz`` with ``w_i > 0`` where the upper bound ``u_i`` is active
and ``w_i < 0`` where the lower bound is (proxsuite's and OSQP's convention).
"""

from __future__ import annotations

import math
import numbers
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .. import clock

__all__ = ["BackendResult", "QPBackend", "Option", "check_named_options", "BIG", "dense"]

# proxsuite treats magnitudes >= 1e20 as "no bound"; the other backends accept ±inf.
BIG = 1e20


@dataclass
class BackendResult:
    """What a backend returns for one solve.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Primal solution ``z`` (NaN entries when the solver produced none).
    y : ndarray, shape (n_eq,)
        Multipliers of the equality rows ``A z = b``.
    w : ndarray, shape (n_in,)
        Multipliers of the rows ``l <= C z <= u``: positive where the upper bound is active,
        negative where the lower bound is (module docstring).
    ok : bool
        Whether the solver reports success; an unsuccessful result is a failed step.
    status : str
        The solver's status message (or the reason of the failure).
    iterations : int, default 0
        Iterations the solver reports (0 when it reports none).
    no_optimum : bool, default False
        The solver says this QP has no optimum (primal infeasible, or unbounded: dual
        infeasible); ``x``, ``y``, ``w`` are then its last iterate (for an unbounded QP
        ``x`` points along the ray). A claim for the controller to verify, not a status.
    """

    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    ok: bool
    status: str
    iterations: int = 0
    no_optimum: bool = False


@dataclass(frozen=True)
class Option:
    """How a backend checks one of its options.

    Attributes
    ----------
    kind : {"real", "int", "bool", "choice"}
        A finite real number, an integer (bools refused), True/False, or one of ``choices``.
    low, high : float, optional
        Bounds of a number (None: unbounded on that side).
    low_open : bool
        ``low`` itself is refused (``> low`` rather than ``>= low``).
    none : bool
        None is accepted too (meaning "the backend chooses").
    choices : tuple of str
        The accepted values of a ``"choice"``.
    """

    kind: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    none: bool = False
    choices: tuple = ()

    def describe(self) -> str:
        """What is accepted, in words (for the error message).

        Returns
        -------
        str
            E.g. ``"a finite number >= 0"``, ``"an integer >= 1"``, ``"True or False"``.
        """
        if self.kind == "bool":
            text = "True or False"
        elif self.kind == "choice":
            text = "one of " + ", ".join(repr(c) for c in self.choices)
        else:
            text = "an integer" if self.kind == "int" else "a finite number"
            if self.low is not None:
                text += f" {'>' if self.low_open else '>='} {self.low:g}"
            if self.high is not None:
                text += f"{' and' if self.low is not None else ''} <= {self.high:g}"
        return text + (" or None" if self.none else "")

    def check(self, solver: str, name: str, value: object) -> None:
        """Raise a TypeError/ValueError naming ``solver`` and ``name`` if ``value`` is refused.

        Parameters
        ----------
        solver : str
            The backend's name, for the message.
        name : str
            The option's name.
        value : object
            The value received.
        """
        if value is None and self.none:
            return
        msg = (
            f"solver_options for solver={solver!r}: {name} must be {self.describe()}, got {value!r}"
        )
        is_bool = isinstance(value, (bool, np.bool_))
        if self.kind == "bool":
            if not is_bool:
                raise TypeError(msg)
            return
        if self.kind == "choice":
            if not isinstance(value, str) or value not in self.choices:
                raise (ValueError if isinstance(value, str) else TypeError)(msg)
            return
        if is_bool or not isinstance(value, numbers.Real):
            raise TypeError(msg)
        if self.kind == "int" and not isinstance(value, numbers.Integral):
            raise TypeError(msg)
        v = float(value) if self.kind == "real" else value
        if self.kind == "real" and not math.isfinite(v):
            raise ValueError(msg)
        if self.low is not None and (v < self.low or (self.low_open and v == self.low)):
            raise ValueError(msg)
        if self.high is not None and v > self.high:
            raise ValueError(msg)


def _shown(value: object) -> str:
    r = repr(value)
    return r if len(r) <= 60 and not r.startswith("<") else f"a {type(value).__name__}"


def _reject_nan(solver: str, name: str, value: object) -> None:
    if isinstance(value, float) and math.isnan(value):
        raise ValueError(f"solver_options for solver={solver!r}: {name} is NaN")


def check_named_options(
    options: Mapping | None,
    known: set[str] | None,
    checks: Mapping[str, Option],
    solver: str,
    aliases: set[str] = frozenset(),
) -> dict:
    """Check solver options against the names ``known`` (None: any) and the value ``checks``.

    Parameters
    ----------
    options : dict or None
        The settings received.
    known : set of str or None
        Accepted names; None accepts any name.
    checks : dict
        :class:`Option` per name; a name without one only has NaN refused.
    solver : str
        The solver's name, for the messages.
    aliases : set of str
        Names accepted too but not listed in the message (deprecated spellings).

    Returns
    -------
    dict
        A copy of ``options`` (empty for None).

    Raises
    ------
    TypeError
        If ``options`` is not a dict, or a value has the wrong type.
    ValueError
        For an unknown name, a NaN, or a value out of range.
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TypeError(
            f"solver_options must be a dict of solver settings or None, got {_shown(options)}"
        )
    if known is not None:
        unknown = sorted(set(options) - known - aliases, key=str)
        if unknown:
            raise ValueError(
                f"solver_options for solver={solver!r}: unknown option(s) {unknown}; "
                f"accepted: {sorted(known | {'screening'})}"
            )
    for name, value in options.items():
        check = checks.get(name)
        if check is not None:
            check.check(solver, name, value)
        else:
            _reject_nan(solver, name, value)
    return dict(options)


class QPBackend(ABC):
    """Base class: a persistent solver for one QP structure.

    Subclasses implement :meth:`setup` (first numbers, build the solver once) and
    :meth:`solve` (new numbers, warm-started solve). ``P`` keeps its sparsity pattern;
    ``P_changed`` tells whether its values moved since the last call.

    Parameters
    ----------
    options : dict, optional
        Solver settings (the ``solver_options`` of :class:`DeePC`); they override the class's
        :attr:`defaults` key by key.
    """

    name = "base"
    #: options a user may pass through ``solver_options``
    defaults: dict = {}
    #: how the backend checks each option (an option without an entry is checked by name only)
    option_checks: dict[str, Option] = {}
    #: names accepted besides :meth:`option_names` but not listed (deprecated spellings)
    option_aliases: frozenset = frozenset()

    def __init__(self, options: dict | None = None) -> None:
        self.options = {**self.defaults, **self.check_options(options)}

    @classmethod
    def option_names(cls) -> set[str] | None:
        """The option names this backend accepts (None: any, the solver checks them).

        Returns
        -------
        set of str or None
            By default the keys of :attr:`defaults`.
        """
        return set(cls.defaults)

    @classmethod
    def check_options(cls, options: Mapping | None, solver: str | None = None) -> dict:
        """Check ``options`` by name and value before anything is built.

        Parameters
        ----------
        options : dict or None
            The solver settings received (without ``"screening"``, taken by
            :func:`~deepc_casadi.backends.make_backend`).
        solver : str, optional
            The name used in messages (default the backend's :attr:`name`).

        Returns
        -------
        dict
            A copy of ``options``.

        Raises
        ------
        TypeError
            If ``options`` is not a dict, or a value has the wrong type.
        ValueError
            For an unknown name, a NaN, or a value out of range; the message names the
            solver, the option and what it accepts.
        """
        return check_named_options(
            options, cls.option_names(), cls.option_checks, solver or cls.name
        )

    @abstractmethod
    def setup(self, P: sp.csc_matrix, q, A: sp.csc_matrix, b, C: sp.csc_matrix, l, u) -> None:
        """Build the solver for this structure with the first numbers.

        Parameters
        ----------
        P : scipy.sparse.csc_matrix, shape (n, n)
            Symmetric positive semidefinite Hessian; its sparsity pattern is fixed from here on.
        q : ndarray, shape (n,)
            Linear cost.
        A : scipy.sparse.csc_matrix, shape (n_eq, n)
            Equality constraint matrix (constant; may have zero rows).
        b : ndarray, shape (n_eq,)
            Right-hand side of ``A z = b``.
        C : scipy.sparse.csc_matrix, shape (n_in, n)
            Inequality constraint matrix (constant; may have zero rows).
        l, u : ndarray, shape (n_in,)
            Lower and upper bounds of ``C z`` (``±inf`` for a missing side).
        """

    @abstractmethod
    def solve(self, P: sp.csc_matrix, P_changed: bool, q, b, l, u) -> BackendResult:
        """Solve with new numbers (same sparsity), warm-started where supported.

        Parameters
        ----------
        P : scipy.sparse.csc_matrix, shape (n, n)
            Hessian with the sparsity pattern given to :meth:`setup`.
        P_changed : bool
            Whether the values of ``P`` changed since the previous call (else the solver may
            reuse its factorization).
        q : ndarray, shape (n,)
            Linear cost.
        b : ndarray, shape (n_eq,)
            Right-hand side of the equalities.
        l, u : ndarray, shape (n_in,)
            Bounds of ``C z`` (``±inf`` for a missing side).

        Returns
        -------
        BackendResult
            Solution and multipliers in the library's sign convention; ``ok=False`` on failure.
        """

    def update_matrices(self, P, q, A, b, C, l, u, x_map=None) -> None:
        """New numbers for every matrix, the sizes unchanged (``DeePC.update_data``).

        Backends with a persistent solver override it to update that object in place and
        keep their warm start, its primal point mapped by ``x_map`` into the new QP's
        variables (the rows keep their meaning, so do their multipliers). The default is
        :meth:`setup` (a new solver set up, the warm start dropped).

        Parameters
        ----------
        P, q, A, b, C, l, u : matrices and ndarrays
            The new QP, as in :meth:`setup` (same shapes as before).
        x_map : callable, optional
            ``z_old -> z_new`` for the warm start
            (:meth:`~deepc_casadi.forms.QPForm.warm_map`); None: the warm start is dropped.
        """
        self.setup(P, q, A, b, C, l, u)

    def setup_and_solve(self, P, q, A, b, C, l, u, warm=None) -> BackendResult:
        """Set up for this problem and solve it once (the row screening's working sets).

        Backends may override ``_solve_set_up`` to skip the copy of the data that a
        :meth:`solve` right after :meth:`setup` would make.

        Parameters
        ----------
        P, q, A, b, C, l, u : matrices and ndarrays
            The QP as in :meth:`setup`.
        warm : tuple of ndarray, optional
            ``(x, y, w)`` to start from (as in :meth:`warm_start`).

        Returns
        -------
        BackendResult
            As :meth:`solve`.
        """
        self.setup(P, q, A, b, C, l, u)
        if warm is not None:
            self.warm_start(*warm)
        return self._solve_set_up(P, q, b, l, u)

    def _solve_set_up(self, P, q, b, l, u) -> BackendResult:
        return self.solve(P, False, q, b, l, u)

    def reset(self) -> None:  # noqa: B027 - optional hook, a no-op by default
        """Forget the warm start."""

    def warm_start(self, x, y, w) -> None:  # noqa: B027 - optional hook, a no-op by default
        """Use ``(x, y, w)`` (this structure's sizes) as the warm start of the next solve.

            A no-op for backends without a warm start.

        Parameters
        ----------
        x : ndarray, shape (n,)
            Primal guess.
        y : ndarray, shape (n_eq,)
            Equality multipliers.
        w : ndarray, shape (n_in,)
            Inequality multipliers (upper side positive).
        """

    def set_deadline(self, deadline: float | None) -> None:  # noqa: B027 - optional hook
        """Start no further solve after ``deadline`` (a :func:`deepc_casadi.clock.now` value).

        The controller's ``time_limit``; None removes it. A no-op for backends that solve in
        one call they cannot interrupt; the row screening stops between working-set rounds,
        OSQP and DAQP get the remaining time as their own time limit.

        Parameters
        ----------
        deadline : float or None
            The time (:func:`deepc_casadi.clock.now`) of the end of the step's budget.
        """

    #: ``clock.now()`` end of the step's budget, for backends whose ``set_deadline``
    #: keeps it (None: no budget)
    _deadline: float | None = None

    def _late(self) -> bool:
        """Whether the kept deadline has passed."""
        return self._deadline is not None and clock.now() > self._deadline

    #: True for backends that use :meth:`predict` (the controller then computes a prediction
    #: every step)
    uses_prediction = False

    #: True for an active-set method: a warm start only picks its first working set, so a
    #: nearly optimal point of another solver is a good start (the controller's fallback)
    active_set = False

    def predict(self, x, y, w) -> None:  # noqa: B027 - optional hook, a no-op by default
        """A guess of the next solution, e.g. the KKT point of the previous active set.

        Unlike :meth:`warm_start` the guess need not be feasible nor have multipliers of the
        right sign; backends that pick a working set of rows use it. A no-op by default.

        Parameters
        ----------
        x, y, w : ndarray
            The guessed primal point and multipliers, shaped as in :meth:`warm_start`.
        """


def dense(M) -> np.ndarray | None:
    """A dense float array of a scipy sparse or array-like matrix.

    Parameters
    ----------
    M : scipy.sparse matrix, array_like or None
        The matrix.

    Returns
    -------
    ndarray or None
        ``M`` as a dense float array; None when ``M`` is None.
    """
    if M is None:
        return None
    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)
