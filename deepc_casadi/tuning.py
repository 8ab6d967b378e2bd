"""The interface every λ_g tuner implements (implementations live in the ``tuners`` package).

A tuner is asked for λ_g before each control step and told the outcome after it::

    class Tuner(Protocol):
        def reset(self) -> None: ...
        def propose(self, t: int, history: ClosedLoopHistory) -> float: ...
        def observe(self, t: int, history: ClosedLoopHistory) -> None: ...

``propose(t, h)`` sees the history up to step ``t - 1`` (``h.y[:t]``, ``h.u[:t]``);
``observe(t, h)`` sees it up to step ``t`` (the input ``u_t`` applied and ``y_t`` measured).
Offline stages (training, fitting) are ordinary methods of each tuner.

A tuner that also chooses λ_y has an optional attribute ``lambda_y`` (a float, or None for
the controller's own). :func:`~deepc_casadi.simulate.simulate` reads it at every step right
after ``propose`` and passes it to that step's solve; it must then be finite and > 0
(``ValueError`` naming the step otherwise). A tuner without the attribute, or with
``lambda_y = None``, leaves the controller's ``lambda_y`` in place. The attribute is not part
of the structural check: ``isinstance(obj, Tuner)`` needs the three methods only.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from .simulate import ClosedLoopHistory

__all__ = ["Tuner"]


@runtime_checkable
class Tuner(Protocol):
    """Chooses λ_g online (and λ_y, through an optional ``lambda_y`` attribute). See the
    module docstring for the call order and the attribute.

    A structural protocol: any object with these three methods is a tuner (no base class
    needed), and ``isinstance(obj, Tuner)`` checks that the methods exist.

    Examples
    --------
    >>> from deepc_casadi import Tuner
    >>> class Constant:
    ...     def reset(self): pass
    ...     def propose(self, t, history): return 0.1
    ...     def observe(self, t, history): pass
    >>> isinstance(Constant(), Tuner), isinstance(object(), Tuner)
    (True, False)
    """

    def reset(self) -> None:
        """Forget the state of a previous run (not the learned tables).

        Called by :func:`deepc_casadi.simulate` once at the start of every run.
        """

    def propose(self, t: int, history: ClosedLoopHistory) -> float:
        """λ_g to use for the solve at step ``t``.

        Parameters
        ----------
        t : int
            The step about to be controlled.
        history : ClosedLoopHistory
            The run so far: samples ``0 .. t-1`` are valid (``history.t == t``).

        Returns
        -------
        float
            λ_g, finite and > 0 (``simulate`` raises ``ValueError`` otherwise).
        """

    def observe(self, t: int, history: ClosedLoopHistory) -> None:
        """Learn from step ``t`` (a no-op is fine).

        Parameters
        ----------
        t : int
            The step just completed.
        history : ClosedLoopHistory
            Now including step ``t`` (``history.t == t + 1``): ``u[t]``, ``y[t]``,
            ``lambda_g[t]`` and ``status[t]``.
        """
