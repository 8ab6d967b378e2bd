"""Statistics of a tuner comparison: paired tests across seeds, intervals of medians and rates.

* :func:`paired_wilcoxon` — the Wilcoxon signed-rank test of one tuner against another on the
  same (data set, noise seed) pairs (``scipy.stats.wilcoxon``);
* :func:`holm` — Holm's step-down correction of a family of p-values;
* :func:`compare_paired` — every tuner against a reference, Holm-corrected over the family;
* :func:`median_interval` — a seeded bootstrap percentile interval of a median
  (``scipy.stats.bootstrap``);
* :func:`rate_interval` — the Clopper-Pearson exact interval of a rate such as the blow-up rate
  (``scipy.stats.binomtest(...).proportion_ci(method="exact")``);
* :func:`paired_markdown` — a family of paired tests as a Markdown table.

With ``n`` pairs and no ties the smallest two-sided Wilcoxon p-value is ``2 / 2**n``
(0.0625 for 5 pairs): fewer than 6 pairs can never reject at 5 %.

Examples
--------
>>> r = rate_interval(1, 10)
>>> round(r.rate, 2), round(r.low, 4), round(r.high, 4)
(0.1, 0.0025, 0.445)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy import stats

__all__ = [
    "PairedTest",
    "MedianInterval",
    "RateInterval",
    "paired_wilcoxon",
    "holm",
    "compare_paired",
    "median_interval",
    "rate_interval",
    "paired_markdown",
]


@dataclass(frozen=True)
class PairedTest:
    """A paired Wilcoxon signed-rank test of ``a`` against ``b``.

    Attributes
    ----------
    a, b : str
        Names of the two samples (``a − b`` is the paired difference).
    n : int
        Pairs used (both values finite).
    dropped : int
        Pairs left out because a value was NaN or infinite.
    statistic : float
        scipy's statistic (the smaller of the signed-rank sums for a two-sided test); NaN
        when no pair was left.
    p_value : float
        Unadjusted p-value (1.0 when every difference is zero; NaN with no pair).
    p_holm : float
        Holm-adjusted p-value within the family it was tested in (equal to ``p_value`` for
        a single test).
    median_diff : float
        Median of ``a − b`` over the pairs used (negative: ``a`` smaller).
    reject : bool
        ``p_holm < alpha``.
    """

    a: str
    b: str
    n: int
    dropped: int
    statistic: float
    p_value: float
    p_holm: float
    median_diff: float
    reject: bool


@dataclass(frozen=True)
class MedianInterval:
    """The median of a sample with a bootstrap percentile interval.

    Attributes
    ----------
    median : float
        Median of the finite values (NaN if there are none).
    low, high : float
        Bounds of the percentile interval (NaN with fewer than 2 finite values).
    n : int
        Finite values used.
    confidence : float
        Confidence level of the interval.
    """

    median: float
    low: float
    high: float
    n: int
    confidence: float


@dataclass(frozen=True)
class RateInterval:
    """A rate ``k / n`` with its Clopper-Pearson exact interval.

    Attributes
    ----------
    k, n : int
        Events (e.g. blown-up runs) and trials.
    rate : float
        ``k / n``.
    low, high : float
        Bounds of the exact interval.
    confidence : float
        Confidence level of the interval.
    """

    k: int
    n: int
    rate: float
    low: float
    high: float
    confidence: float


def _check_level(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number in (0, 1), got {value!r}")
    if not 0.0 < float(value) < 1.0:
        raise ValueError(f"{name} must be in (0, 1), got {value!r}")
    return float(value)


def _pairs(a, b) -> tuple[np.ndarray, int]:
    x, y = (np.asarray(v, dtype=float).ravel() for v in (a, b))
    if x.shape != y.shape:
        raise ValueError(
            f"a and b must hold the same number of paired values, got {x.size}, {y.size}"
        )
    keep = np.isfinite(x) & np.isfinite(y)
    return x[keep] - y[keep], int((~keep).sum())


def paired_wilcoxon(
    a, b, *, alternative: str = "two-sided", names: tuple[str, str] = ("a", "b")
) -> PairedTest:
    """Wilcoxon signed-rank test of the paired differences ``a − b``.

    Pairs with a NaN or infinite value are dropped (and counted in ``dropped``): a blown-up
    run has no figure to rank, so report blow-ups separately (:func:`rate_interval`). Zero
    differences are dropped by scipy's default ``zero_method="wilcox"``; when every
    difference is zero the p-value is 1.

    Parameters
    ----------
    a, b : array_like, shape (n,)
        One figure per (data set, seed) pair for the two tuners, in the same order.
    alternative : {"two-sided", "less", "greater"}, optional
        Alternative hypothesis on the location of ``a − b`` (default two-sided).
    names : tuple of str, optional
        Names stored in the result.

    Returns
    -------
    PairedTest
        The test, with ``p_holm = p_value`` (a family of one).

    Raises
    ------
    ValueError
        If ``a`` and ``b`` differ in length or ``alternative`` is unknown.

    Examples
    --------
    >>> t = paired_wilcoxon([1.0, 2.0, 3.0, 4.0, 5.0], [0.0, 0.0, 0.0, 0.0, 0.0])
    >>> t.n, t.statistic, t.p_value
    (5, 0.0, 0.0625)
    """
    if alternative not in ("two-sided", "less", "greater"):
        raise ValueError(
            f"alternative must be 'two-sided', 'less' or 'greater', got {alternative!r}"
        )
    d, dropped = _pairs(a, b)
    if d.size == 0:
        stat, p, med = math.nan, math.nan, math.nan
    elif not np.any(d):
        stat, p, med = 0.0, 1.0, 0.0
    else:
        res = stats.wilcoxon(d, alternative=alternative)
        stat, p, med = float(res.statistic), float(res.pvalue), float(np.median(d))
    return PairedTest(
        a=str(names[0]),
        b=str(names[1]),
        n=int(d.size),
        dropped=dropped,
        statistic=stat,
        p_value=p,
        p_holm=p,
        median_diff=med,
        reject=bool(p < 0.05),
    )


def holm(p_values, alpha: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Holm's step-down correction of a family of p-values.

    The ``i``-th smallest of ``m`` p-values is multiplied by ``m − i + 1`` (``i`` from 1),
    the products are made non-decreasing in that order (a running maximum) and capped at 1.
    Rejecting where the adjusted value is below ``alpha`` controls the family-wise error rate
    at ``alpha`` under any dependence between the tests. NaN p-values stay NaN, are never
    rejected, and do not count in ``m``.

    Parameters
    ----------
    p_values : array_like, shape (m,)
        Unadjusted p-values in [0, 1] (or NaN).
    alpha : float, optional
        Family-wise error rate (default 0.05), in (0, 1).

    Returns
    -------
    adjusted : ndarray, shape (m,)
        Holm-adjusted p-values, in the input order.
    reject : ndarray of bool, shape (m,)
        ``adjusted < alpha``.

    Raises
    ------
    ValueError
        If a p-value is outside [0, 1] or ``alpha`` is not in (0, 1).

    Examples
    --------
    >>> adj, rej = holm([0.01, 0.04, 0.03])
    >>> adj.round(4).tolist(), rej.tolist()
    ([0.03, 0.06, 0.06], [True, False, False])
    """
    alpha = _check_level(alpha, "alpha")
    p = np.asarray(p_values, dtype=float).ravel()
    ok = np.isfinite(p)
    if np.any((p[ok] < 0) | (p[ok] > 1)):
        raise ValueError(f"p_values must lie in [0, 1], got {p[ok].tolist()}")
    adjusted = np.full(p.shape, np.nan)
    idx = np.flatnonzero(ok)
    order = idx[np.argsort(p[idx], kind="stable")]
    m = order.size
    scaled = (m - np.arange(m)) * p[order]
    adjusted[order] = np.minimum(np.maximum.accumulate(scaled), 1.0)
    reject = np.where(ok, adjusted < alpha, False)
    return adjusted, reject.astype(bool)


def compare_paired(
    samples: Mapping[str, object],
    reference: str,
    *,
    alpha: float = 0.05,
    alternative: str = "two-sided",
) -> list[PairedTest]:
    """Every sample against ``reference`` (paired Wilcoxon), Holm-corrected over the family.

    Parameters
    ----------
    samples : mapping of str to array_like
        One figure per (data set, seed) pair for each tuner, all in the same pair order.
    reference : str
        The key every other sample is compared with (e.g. the best-fixed-λ row).
    alpha : float, optional
        Family-wise error rate of the Holm correction (default 0.05).
    alternative : {"two-sided", "less", "greater"}, optional
        Alternative on ``sample − reference``.

    Returns
    -------
    list of PairedTest
        One per key other than ``reference``, in the mapping's order, with ``p_holm`` and
        ``reject`` from :func:`holm` over these tests.

    Raises
    ------
    KeyError
        If ``reference`` is not a key of ``samples``.
    ValueError
        As :func:`paired_wilcoxon` and :func:`holm`.

    Examples
    --------
    >>> r = compare_paired({"best": [1, 1, 1, 1, 1, 1], "x": [2, 3, 4, 5, 6, 7]}, "best")
    >>> r[0].a, r[0].b, r[0].p_value, r[0].reject
    ('x', 'best', 0.03125, True)
    """
    if reference not in samples:
        raise KeyError(f"reference {reference!r} is not one of {list(samples)}")
    tests = [
        paired_wilcoxon(v, samples[reference], alternative=alternative, names=(k, reference))
        for k, v in samples.items()
        if k != reference
    ]
    adjusted, reject = holm([t.p_value for t in tests], alpha)
    return [
        PairedTest(**{**t.__dict__, "p_holm": float(pa), "reject": bool(rj)})
        for t, pa, rj in zip(tests, adjusted, reject, strict=True)
    ]


def median_interval(
    values, *, confidence: float = 0.95, n_resamples: int = 9999, seed: int = 0
) -> MedianInterval:
    """The median with a seeded bootstrap percentile interval (``scipy.stats.bootstrap``).

    Parameters
    ----------
    values : array_like, shape (n,)
        The sample (e.g. one figure over seeds); NaN and infinite entries are dropped.
    confidence : float, optional
        Confidence level (default 0.95), in (0, 1).
    n_resamples : int, optional
        Bootstrap resamples (default 9999), >= 1.
    seed : int, optional
        Seed of the resampling: the same seed gives the same interval.

    Returns
    -------
    MedianInterval
        Median and percentile bounds; NaN bounds with fewer than 2 finite values, and
        ``low = high = median`` when every value is the same.

    Raises
    ------
    ValueError
        If ``confidence`` is not in (0, 1) or ``n_resamples < 1``.

    Examples
    --------
    >>> m = median_interval([1.0, 2.0, 3.0, 4.0, 100.0], n_resamples=999, seed=1)
    >>> m.median, m.low <= m.median <= m.high
    (3.0, True)
    """
    confidence = _check_level(confidence, "confidence")
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)):
        raise TypeError(f"n_resamples must be an integer, got {n_resamples!r}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    x = np.asarray(values, dtype=float).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return MedianInterval(math.nan, math.nan, math.nan, 0, confidence)
    med = float(np.median(x))
    if x.size < 2:
        return MedianInterval(med, math.nan, math.nan, 1, confidence)
    if np.all(x == x[0]):
        return MedianInterval(med, med, med, int(x.size), confidence)
    res = stats.bootstrap(
        (x,),
        np.median,
        n_resamples=int(n_resamples),
        confidence_level=confidence,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    return MedianInterval(med, float(ci.low), float(ci.high), int(x.size), confidence)


def rate_interval(k: int, n: int, *, confidence: float = 0.95) -> RateInterval:
    """A rate ``k / n`` (e.g. blown-up runs of ``n``) with its Clopper-Pearson interval.

    Parameters
    ----------
    k : int
        Events, in ``[0, n]``.
    n : int
        Trials, >= 1.
    confidence : float, optional
        Confidence level (default 0.95), in (0, 1).

    Returns
    -------
    RateInterval
        The rate and the exact interval of
        ``scipy.stats.binomtest(k, n).proportion_ci(confidence, method="exact")``.

    Raises
    ------
    TypeError
        If ``k`` or ``n`` is not an integer.
    ValueError
        If ``n < 1`` or ``k`` is outside ``[0, n]``.

    Examples
    --------
    >>> r = rate_interval(0, 25)
    >>> r.low, round(r.high, 4)
    (0.0, 0.1372)
    """
    for name, v in (("k", k), ("n", n)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must be an integer, got {v!r}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if not 0 <= k <= n:
        raise ValueError(f"k must be in [0, n] = [0, {n}], got {k}")
    confidence = _check_level(confidence, "confidence")
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence, method="exact")
    return RateInterval(int(k), int(n), k / n, float(ci.low), float(ci.high), confidence)


def paired_markdown(tests: list[PairedTest], metric: str = "score") -> str:
    """A family of paired tests as a Markdown table (one row per test).

    Parameters
    ----------
    tests : list of PairedTest
        E.g. the output of :func:`compare_paired`.
    metric : str, optional
        Name of the compared figure, for the header.

    Returns
    -------
    str
        Columns ``a − b``, pairs (dropped), median difference, W, p, Holm p and "differs"
        (``yes``/``no`` at the family's level), without a trailing newline.

    Examples
    --------
    >>> t = compare_paired({"best": [1, 1, 1, 1, 1, 1], "x": [2, 3, 4, 5, 6, 7]}, "best")
    >>> print(paired_markdown(t, "J"))  # doctest: +NORMALIZE_WHITESPACE
    | J: a − b | pairs (dropped) | median diff | W | p | Holm p | differs |
    |---|---|---|---|---|---|---|
    | x − best | 6 (0) | 3.5 | 0 | 0.0312 | 0.0312 | yes |
    """
    lines = [
        f"| {metric}: a − b | pairs (dropped) | median diff | W | p | Holm p | differs |",
        "|---|---|---|---|---|---|---|",
    ]
    for t in tests:
        lines.append(
            f"| {t.a} − {t.b} | {t.n} ({t.dropped}) | {t.median_diff:.3g} | "
            f"{t.statistic:.3g} | {t.p_value:.3g} | {t.p_holm:.3g} | "
            f"{'yes' if t.reject else 'no'} |"
        )
    return "\n".join(lines)
