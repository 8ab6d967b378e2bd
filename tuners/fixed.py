"""The paper's baseline: one λ_g for every step."""

from __future__ import annotations

import numpy as np

from deepc_casadi import validation

__all__ = ["FixedTuner"]


class FixedTuner:
    """Propose the same λ_g at every step (the paper's baseline uses 0.03).

    Parameters
    ----------
    lambda_g : float
        The weight: a real number (Python or numpy; not a string or a bool), finite and > 0.

    Raises
    ------
    TypeError
        If ``lambda_g`` is not a number (strings and bools included).
    ValueError
        If it is NaN, infinite or ``<= 0``.

    Examples
    --------
    >>> from tuners import FixedTuner
    >>> t = FixedTuner(0.03)
    >>> t.propose(0, None)
    0.03
    """

    def __init__(self, lambda_g: float = 0.03) -> None:
        # the checks of DeePC's own weights: strings and bools are refused, not converted
        self.lambda_g = validation.check_positive(lambda_g, "lambda_g")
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
