"""The working sets' initial inequality penalty μ_in, chosen per controller by time.

Which μ_in makes proxqp's working sets of an ℓ1 dual with bounds fastest depends on the case,
and not only through the iteration counts (proxsuite's μ updates refactorize its KKT matrix;
docs/performance.md, "the tail of unstable-2x2").
:class:`PenaltyChoice` tries each value on alternate steps, then keeps the one whose steps'
sets took the least time (median over its last steps: robust to a step slowed by the
machine), trying the others again now and then. A choice changes no answer: every set is
solved to the same tolerance and checked as before. The times come from
:func:`deepc_casadi.clock.now` (injected in tests).
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["PenaltyChoice"]


class PenaltyChoice:
    """Pick one of ``values`` per step from the time its working sets took.

    Parameters
    ----------
    values : tuple
        The candidates (None: the backend's configured μ_in).
    trials : int
        Steps solved with each value, alternately, before choosing.
    every : int
        After that, every ``every``-th step tries the next value other than the best.
    memory : int
        Steps remembered per value (the median over them decides).
    """

    def __init__(
        self, values: tuple = (None, 1e-4), trials: int = 4, every: int = 16, memory: int = 8
    ) -> None:
        if len(values) < 1:
            raise ValueError("values must name at least one μ_in")
        if trials < 1 or every < 2 or memory < 1:
            raise ValueError(
                f"trials >= 1, every >= 2 and memory >= 1 needed, got {trials}, {every}, {memory}"
            )
        self.values = tuple(values)
        self.trials, self.every = int(trials), int(every)
        self._hist = [deque(maxlen=int(memory)) for _ in self.values]
        self._n = 0
        self._last = 0
        self._other = 0

    def best(self) -> int:
        """Index of the value with the least median time (untried ones first): the median,
        since one step in a few takes several times the others'.

        Returns
        -------
        int
            Position in :attr:`values`.
        """
        meds = [float(np.median(h)) if h else -1.0 for h in self._hist]
        return min(range(len(meds)), key=meds.__getitem__)

    def pick(self):
        """The value for the next step (and remember which, for :meth:`record`).

        Returns
        -------
        float or None
            One of :attr:`values`.
        """
        k, n = len(self.values), self._n
        self._n += 1
        if n < self.trials * k:
            i = n % k
        else:
            i = self.best()
            if k > 1 and n % self.every == 0:
                self._other = (self._other + 1) % (k - 1)
                i = [j for j in range(k) if j != i][self._other]
        self._last = i
        return self.values[i]

    def record(self, seconds: float) -> None:
        """The time the step solved with the last picked value took.

        Parameters
        ----------
        seconds : float
            That step's time (its working sets, the full problem if solved).
        """
        self._hist[self._last].append(float(seconds))
