"""The settings of one controller's step, in one documented object.

``DeePC(..., settings=SolverSettings(...))`` sets them all; the constructor keywords
``check_tol``, ``polish`` and ``time_limit``, the ``"screening"`` key of ``solver_options``
and the attributes ``DeePC.check_tol``, ``.polish``, ``.time_limit`` and
``.reuse_active_set`` keep working and read or write this object. Writing them, or assigning
``DeePC.settings``, holds the controller's lock (:mod:`deepc_casadi.concurrency`): a step
that is running finishes with the settings it started with.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from . import validation
from .concurrency import object_lock

__all__ = ["SolverSettings", "POLISH_MODES", "polish_mode", "setting", "settings_slot"]

POLISH_MODES = ("auto", "always", "never")


def polish_mode(value: object) -> str:
    """``value`` as one of :data:`POLISH_MODES` (``True`` is ``"always"``, ``False``
    ``"never"``).

    Parameters
    ----------
    value : object
        The mode.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        For anything else.
    """
    if value is True:
        return "always"
    if value is False:
        return "never"
    if value not in POLISH_MODES:
        raise ValueError(f"polish must be 'auto', 'always', 'never' or a bool, got {value!r}")
    return value  # type: ignore[return-value]


@dataclass
class SolverSettings:
    """How :meth:`DeePC.solve` answers and certifies a step (not what problem it solves).

    Parameters
    ----------
    check_tol : float
        Relative tolerance of the answer checks (optimality gap, residuals, bounds), > 0.
    polish : {"auto", "always", "never"} or bool
        Refine a solver answer on its active set (one small KKT solve), kept only when it
        verifies. ``"always"``: every answer (plans exact to ~1e-10, exact sensitivities);
        ``"auto"``: every answer when ``reg_y="l1"``, otherwise only answers that fail a
        check; ``True`` means ``"always"``, ``False`` ``"never"``.
    reuse_active_set : bool
        Try the previous solved step's active set before calling the solver (one KKT solve
        with a cached factorization, kept only when it passes every check).
    time_limit : float or None
        Wall-clock budget of one :meth:`DeePC.solve` in seconds (None: none). A proxsuite
        solve cannot be stopped midway, so the budget acts between attempts: once it is
        spent, no further working-set round of the ℓ1 screening, no full-problem solve, no
        polish of a failed answer and no fallback solver is started; OSQP and DAQP get the
        time left as their own limit. A step that ends without a certified answer reports
        ``status`` ``"time limit ..."`` (``simulate`` then applies the fallback input); a
        certified answer is kept even when it came late (``info["over_time_limit"]``).
        Steps then depend on the wall clock: leave it None while a tuner trains on
        closed-loop episodes.
    screening : bool
        The exact row screening of proxqp on the ℓ1 dual (``solver_options={"screening":
        False}`` is the same switch).
    reuse_max_misses : int
        Misses in a row of the reused active set after which it is tried only every
        ``reuse_retry_every`` steps (a miss costs a KKT solve), >= 1.
    reuse_retry_every : int
        The spacing of those tries, >= 1. A backend that picks its working set from the
        missed point (the ℓ1 row screening) tries every step, but on tiny windows (answered
        by their ℓ1 limit before the solver).
    reuse_repair_steps : int
        Primal-dual active-set steps (a KKT solve each: violated rows join, wrong-signed
        ones leave) from the reused active set when its own point fails, >= 0. Paced like
        the reuse: after ``reuse_max_misses`` repairs in a row that did not end in a
        certified point, only every ``reuse_retry_every`` steps (on a set that moves by
        dozens of rows they seldom settle and cost their factorizations).

    Examples
    --------
    >>> SolverSettings(polish=True).polish
    'always'
    """

    check_tol: float = 1e-6
    polish: str = "always"
    reuse_active_set: bool = True
    time_limit: float | None = None
    screening: bool = True
    reuse_max_misses: int = 2
    reuse_retry_every: int = 8
    reuse_repair_steps: int = 4

    def __post_init__(self) -> None:
        self.check_tol = validation.check_positive(self.check_tol, "check_tol")
        self.polish = polish_mode(self.polish)
        if self.time_limit is not None:
            self.time_limit = validation.check_positive(self.time_limit, "time_limit")
        for name in ("reuse_active_set", "screening"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be True or False, got {getattr(self, name)!r}")
        self.reuse_max_misses = validation.check_integer(
            self.reuse_max_misses, "reuse_max_misses", 1
        )
        self.reuse_retry_every = validation.check_integer(
            self.reuse_retry_every, "reuse_retry_every", 1
        )
        self.reuse_repair_steps = validation.check_integer(
            self.reuse_repair_steps, "reuse_repair_steps", 0
        )

    def replace(self, **changes) -> SolverSettings:
        """A validated copy with ``changes`` applied.

        Parameters
        ----------
        **changes
            Field names and their new values.

        Returns
        -------
        SolverSettings
            The new settings (this object is unchanged).

        Raises
        ------
        TypeError
            For a name that is no field.
        """
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise TypeError(f"SolverSettings has no field(s) {sorted(unknown)}")
        return replace(self, **changes)


_CHECKS = {
    "check_tol": lambda v: validation.check_positive(v, "check_tol"),
    "time_limit": lambda v: None if v is None else validation.check_positive(v, "time_limit"),
    "polish": polish_mode,
    "reuse_active_set": bool,
}


class setting:  # noqa: N801 - used like ``property``
    """An attribute of an object with a ``settings`` (:class:`SolverSettings`) that reads and
    writes the field of that name, checked as the constructor checks it.

    Parameters
    ----------
    name : str
        The field.
    doc : str
        The attribute's docstring.
    """

    def __init__(self, name: str, doc: str) -> None:
        self.name, self.__doc__ = name, doc
        self._check = _CHECKS[name]

    def __get__(self, obj, objtype=None):
        return self if obj is None else getattr(obj.settings, self.name)

    def __set__(self, obj, value) -> None:
        value = self._check(value)
        with object_lock(obj):  # not in the middle of a step
            setattr(obj.settings, self.name, value)


class settings_slot:  # noqa: N801 - used like ``property``
    """The ``settings`` attribute of an object whose steps read one shared
    :class:`SolverSettings`: assigning one copies its values into the shared object, holding
    the object's lock (:func:`~deepc_casadi.concurrency.object_lock`), so whatever else
    holds that object (the controller's stepper) sees them from its next step on."""

    def __set_name__(self, owner, name: str) -> None:
        self._key = f"_{name}"

    def __get__(self, obj, objtype=None):
        if obj is None:
            return self
        try:
            return obj.__dict__[self._key]
        except KeyError:  # before the first assignment
            raise AttributeError(self._key[1:]) from None

    def __set__(self, obj, value) -> None:
        if not isinstance(value, SolverSettings):
            raise TypeError(f"settings must be a SolverSettings, got {value!r}")
        value = replace(value)  # validated again: its fields may have been set directly
        with object_lock(obj):
            current = obj.__dict__.get(self._key)
            if current is None:
                obj.__dict__[self._key] = value
                return
            for f in fields(value):
                setattr(current, f.name, getattr(value, f.name))
