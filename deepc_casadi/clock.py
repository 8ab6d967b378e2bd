"""The clock of the per-step time budgets (``DeePC(time_limit=...)``).

The controller and the backends read the time of a budget only through :func:`now`, so that
a test can replace it (``monkeypatch.setattr(deepc_casadi.clock, "now", fake)``) and make a
budget's outcome independent of the machine's load.
"""

from __future__ import annotations

import time

__all__ = ["now"]


def now() -> float:
    """Seconds on a monotonic clock (``time.perf_counter()``).

    Returns
    -------
    float
        The current time; only differences of two values have a meaning.

    Examples
    --------
    >>> from deepc_casadi import clock
    >>> clock.now() <= clock.now()
    True
    """
    return time.perf_counter()
