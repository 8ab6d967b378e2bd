"""The best fixed λ_g of a sweep, chosen on training seeds: the bar every tuner must clear.

A tuner that changes λ_g online, or fits it from the data, is worth its machinery only if it
beats the one λ_g an engineer would pick from a sweep. :class:`BestFixedTuner` picks that λ_g
from a table of ``(λ, seed, score)`` rows by the median score over the *training* seeds; the
comparison then evaluates it on held-out seeds, where its advantage of having seen the sweep
is gone, as for every other tuner.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from .fixed import FixedTuner

__all__ = ["BestFixedTuner"]


class BestFixedTuner(FixedTuner):
    """One λ_g for every step: the sweep's best by median score over the training seeds.

    Lower scores are better (e.g. the stage cost or ``J``). A run without a finite score
    (blown up, failed) counts as ``+inf``, so a λ that blows up on more than half of the
    training seeds has an infinite median. Ties go to the smallest λ.

    Parameters
    ----------
    table : iterable of (float, int, float)
        Rows ``(lambda_g, seed, score)`` of a sweep (a sequence of triples or an (n, 3)
        array). A seed may carry several rows per λ (e.g. one per data set): all enter the
        median.
    train_seeds : iterable of int
        The seeds the choice may look at; rows of other seeds are ignored (held out).

    Attributes
    ----------
    lambda_g : float
        The chosen λ_g.
    medians : dict of float to float
        Median training score of every λ of the table.

    Raises
    ------
    ValueError
        If the table has no row of a training seed, a row is not a triple, a λ is not finite
        and > 0, or no λ has a finite median.

    Examples
    --------
    >>> table = [(0.01, 0, 5.0), (0.01, 1, 1.0), (0.01, 2, 9.0),   # median 5
    ...          (0.1, 0, 3.0), (0.1, 1, 4.0), (0.1, 2, 100.0),    # median 4
    ...          (1.0, 0, 0.5), (1.0, 1, float("nan")), (1.0, 2, float("inf"))]
    >>> BestFixedTuner(table, train_seeds=[0, 1, 2]).lambda_g
    0.1
    >>> BestFixedTuner(table, train_seeds=[0]).lambda_g     # seed 0 alone prefers 1.0
    1.0
    """

    def __init__(self, table: Iterable, train_seeds: Iterable[int]) -> None:
        rows = np.asarray(list(table) if not isinstance(table, np.ndarray) else table, float)
        if rows.ndim != 2 or rows.shape[1] != 3:
            raise ValueError(
                f"table must hold (lambda_g, seed, score) rows, got shape {rows.shape}"
            )
        seeds = {int(s) for s in train_seeds}
        rows = rows[np.isin(rows[:, 1], list(seeds))]
        if rows.size == 0:
            raise ValueError(f"table has no row of the training seeds {sorted(seeds)}")
        lam = rows[:, 0]
        if not np.all(np.isfinite(lam) & (lam > 0)):
            raise ValueError("table: every lambda_g must be finite and > 0")
        score = np.where(np.isfinite(rows[:, 2]), rows[:, 2], np.inf)
        self.medians = {float(v): float(np.median(score[lam == v])) for v in np.unique(lam)}
        best = min(self.medians.items(), key=lambda kv: (kv[1], kv[0]))
        if not math.isfinite(best[1]):
            raise ValueError("no lambda_g of the table has a finite median training score")
        super().__init__(best[0])
