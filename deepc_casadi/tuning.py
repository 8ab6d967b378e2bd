"""The interface every λ_g tuner implements (implementations live in the ``tuners`` package).

A tuner is asked for λ_g before each control step and told the outcome after it::

    class Tuner(Protocol):
        def reset(self) -> None: ...
        def propose(self, t: int, history: ClosedLoopHistory) -> float: ...
        def observe(self, t: int, history: ClosedLoopHistory) -> None: ...

``propose(t, h)`` sees the history up to step ``t - 1`` (``h.y[:t]``, ``h.u[:t]``);
``observe(t, h)`` sees it up to step ``t`` (the input ``u_t`` applied and ``y_t`` measured).
Offline stages (training, fitting) are ordinary methods of each tuner.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from .simulate import ClosedLoopHistory

__all__ = ["Tuner"]


@runtime_checkable
class Tuner(Protocol):
    """Chooses λ_g online. See the module docstring for the call order."""

    def reset(self) -> None:
        """Forget the state of a previous run (not the learned tables)."""

    def propose(self, t: int, history: ClosedLoopHistory) -> float:
        """λ_g (> 0) to use for the solve at step ``t``."""

    def observe(self, t: int, history: ClosedLoopHistory) -> None:
        """Learn from step ``t`` (a no-op is fine)."""
