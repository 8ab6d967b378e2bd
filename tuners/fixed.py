"""The paper's baseline: one λ_g for every step."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FixedTuner"]


class FixedTuner:
    """Propose the same λ_g at every step (the paper's baseline uses 0.03).

    Parameters
    ----------
    lambda_g : float
        The weight, finite and > 0.

    Examples
    --------
    >>> from tuners import FixedTuner
    >>> t = FixedTuner(0.03)
    >>> t.propose(0, None)
    0.03
    """

    def __init__(self, lambda_g: float = 0.03) -> None:
        v = float(lambda_g)
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"lambda_g must be a finite number > 0, got {lambda_g!r}")
        self.lambda_g = v
        self.history: list[float] = []

    def reset(self) -> None:
        """Forget the proposals of a previous run."""
        self.history = []

    def propose(self, t: int, history) -> float:
        """The fixed λ_g (recorded in :attr:`lambda_history`).

        Parameters
        ----------
        t : int
            Current step.
        history : ClosedLoopHistory
            The run so far (not used).

        Returns
        -------
        float
            ``lambda_g``.
        """
        self.history.append(self.lambda_g)
        return self.lambda_g

    def observe(self, t: int, history) -> None:
        """Nothing to learn.

        Parameters
        ----------
        t : int
            Current step.
        history : ClosedLoopHistory
            The run so far (not used).
        """

    @property
    def lambda_history(self) -> np.ndarray:
        """λ_g proposed at each controlled step."""
        return np.asarray(self.history)
