"""deepc_casadi.experiments.statistics against hand computations and independent formulas."""

import itertools
import math

import numpy as np
import pytest
from scipy import stats

from deepc_casadi.experiments.statistics import (
    compare_paired,
    holm,
    median_interval,
    paired_wilcoxon,
    rate_interval,
)


def _exact_signed_rank_p(d):
    # enumerate every sign pattern of the ranks: the exact two-sided null distribution
    ranks = stats.rankdata(np.abs(d))
    w_plus = ranks[d > 0].sum()
    sums = [
        sum(r for r, s in zip(ranks, signs, strict=True) if s)
        for signs in itertools.product([0, 1], repeat=len(d))
    ]
    sums = np.array(sums)
    mean = ranks.sum() / 2
    return np.mean(np.abs(sums - mean) >= abs(w_plus - mean) - 1e-12)


def test_wilcoxon_matches_enumeration_of_sign_patterns():
    a = np.array([1.0, -2.0, 3.0, 4.0, 5.0, -0.5, 7.0])
    t = paired_wilcoxon(a + 10.0, np.full(7, 10.0))
    assert t.n == 7 and t.dropped == 0
    assert t.p_value == pytest.approx(_exact_signed_rank_p(a), abs=1e-12)
    # hand: ranks of |d| = 2,3,4,5,6,1,7; the negative ones sum to 3 + 1 = 4
    assert t.statistic == 4.0
    assert t.median_diff == 3.0


def test_wilcoxon_five_pairs_cannot_reach_five_percent():
    t = paired_wilcoxon([1, 2, 3, 4, 5], [0, 0, 0, 0, 0])
    assert t.p_value == pytest.approx(2 / 2**5)
    assert not t.reject


def test_wilcoxon_drops_non_finite_pairs_and_handles_all_ties():
    t = paired_wilcoxon([1.0, np.nan, 3.0, np.inf], [0.0, 1.0, 2.0, 0.0])
    assert (t.n, t.dropped) == (2, 2)
    same = paired_wilcoxon([1.0, 2.0], [1.0, 2.0])
    assert same.p_value == 1.0 and same.median_diff == 0.0
    empty = paired_wilcoxon([np.nan], [1.0])
    assert empty.n == 0 and math.isnan(empty.p_value)
    with pytest.raises(ValueError, match="same number"):
        paired_wilcoxon([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="alternative"):
        paired_wilcoxon([1.0], [1.0], alternative="bigger")


def test_wilcoxon_one_sided_is_half_of_two_sided_in_the_right_direction():
    a, b = np.arange(1.0, 9.0), np.zeros(8)
    two = paired_wilcoxon(a, b).p_value
    assert paired_wilcoxon(a, b, alternative="greater").p_value == pytest.approx(two / 2)
    assert paired_wilcoxon(a, b, alternative="less").p_value == pytest.approx(1.0)


def test_holm_on_known_p_values():
    adj, rej = holm([0.01, 0.02, 0.03, 0.04])
    # 4*0.01, 3*0.02, 2*0.03 -> running max 0.06, 1*0.04 -> 0.06
    np.testing.assert_allclose(adj, [0.04, 0.06, 0.06, 0.06])
    assert rej.tolist() == [True, False, False, False]
    adj, rej = holm([0.5, 0.001, np.nan, 0.2], alpha=0.01)
    # m = 3 finite values: 3*0.001, 2*0.2, 1*0.5
    np.testing.assert_allclose(adj[[1, 3, 0]], [0.003, 0.4, 0.5])
    assert math.isnan(adj[2]) and rej.tolist() == [False, True, False, False]
    assert holm([0.9, 0.8])[0].tolist() == [1.0, 1.0]  # capped at 1
    with pytest.raises(ValueError, match="p_values"):
        holm([1.5])
    with pytest.raises(ValueError, match="alpha"):
        holm([0.1], alpha=1.0)


def test_compare_paired_applies_holm_over_the_family():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=12)
    samples = {"best": ref, "worse": ref + 1.0 + 0.1 * rng.normal(size=12), "same": ref + 0.0}
    out = compare_paired(samples, "best")
    assert [t.a for t in out] == ["worse", "same"]
    raw = [paired_wilcoxon(samples[k], ref).p_value for k in ("worse", "same")]
    np.testing.assert_allclose([t.p_holm for t in out], holm(raw)[0])
    assert out[0].reject and not out[1].reject
    with pytest.raises(KeyError, match="nope"):
        compare_paired(samples, "nope")


def test_median_interval_is_seeded_and_matches_a_numpy_bootstrap():
    x = np.array([0.3, 1.2, 0.7, 5.0, 2.2, 0.9, 1.1, 3.3, 0.4, 1.8, np.nan])
    a = median_interval(x, seed=3)
    assert a == median_interval(x, seed=3)
    assert a.n == 10 and a.median == pytest.approx(np.median(x[:-1]))
    # an independent percentile bootstrap agrees up to resampling noise
    rng = np.random.default_rng(123)
    xs = x[:-1]
    meds = np.median(xs[rng.integers(0, xs.size, (20000, xs.size))], axis=1)
    lo, hi = np.percentile(meds, [2.5, 97.5])
    assert a.low == pytest.approx(lo, abs=0.15) and a.high == pytest.approx(hi, abs=0.3)
    assert a.low <= a.median <= a.high
    assert median_interval([2.0, 2.0, 2.0]).low == 2.0
    assert math.isnan(median_interval([1.0]).low)
    with pytest.raises(ValueError, match="confidence"):
        median_interval(x, confidence=95)


def test_rate_interval_is_clopper_pearson():
    for k, n in [(0, 10), (1, 10), (3, 25), (25, 25)]:
        r = rate_interval(k, n)
        # the beta-quantile form of the exact interval
        lo = 0.0 if k == 0 else stats.beta.ppf(0.025, k, n - k + 1)
        hi = 1.0 if k == n else stats.beta.ppf(0.975, k + 1, n - k)
        assert (r.low, r.high) == pytest.approx((lo, hi), abs=1e-9)
        assert r.rate == k / n
    # one blow-up in 10 seeds: anything from 0.25 % to 44.5 %
    r = rate_interval(1, 10)
    assert (round(r.low, 4), round(r.high, 3)) == (0.0025, 0.445)
    with pytest.raises(ValueError, match="k must"):
        rate_interval(11, 10)
    with pytest.raises(ValueError, match="n must"):
        rate_interval(0, 0)
    with pytest.raises(TypeError, match="k must"):
        rate_interval(1.0, 10)


def test_paired_markdown_has_one_row_per_test():
    from deepc_casadi.experiments.statistics import paired_markdown

    tests = compare_paired({"ref": [0.0] * 8, "a": np.arange(1.0, 9.0), "b": [0.0] * 8}, "ref")
    lines = paired_markdown(tests, "stage cost").splitlines()
    assert len(lines) == 4 and lines[0].startswith("| stage cost: a − b")
    assert lines[2].startswith("| a − ref | 8 (0) | 4.5 |") and lines[2].endswith("| yes |")
    assert lines[3] == "| b − ref | 8 (0) | 0 | 0 | 1 | 1 | no |"  # all ties: p = 1


def test_wilcoxon_equals_scipy_exact_on_fixed_inputs():
    # distinct |differences| (no ties, no zeros): scipy's exact method is the reference
    a = np.array([2.1, 0.4, 3.3, -1.7, 5.2, 0.9, -0.3, 4.4, 1.25, 2.6])
    b = np.array([1.0, 0.5, 1.0, 0.1, 1.0, 0.2, 0.3, 1.1, 0.2, 0.4])
    for alt in ("two-sided", "less", "greater"):
        ours = paired_wilcoxon(a, b, alternative=alt)
        ref = stats.wilcoxon(a, b, alternative=alt, method="exact")
        assert ours.p_value == pytest.approx(ref.pvalue, rel=1e-12)
    # scipy's two-sided statistic is min(W+, W-)
    assert paired_wilcoxon(a, b).statistic == stats.wilcoxon(a, b, method="exact").statistic


def test_rate_interval_equals_scipy_binomtest_exact_interval():
    for k, n in [(0, 25), (3, 25), (14, 25), (24, 25), (25, 25), (1, 7)]:
        ours = rate_interval(k, n, confidence=0.9)
        ref = stats.binomtest(k, n).proportion_ci(confidence_level=0.9, method="exact")
        assert (ours.low, ours.high) == pytest.approx((ref.low, ref.high), abs=1e-10)


def test_median_interval_agrees_with_scipy_bootstrap_percentile():
    x = np.array([0.3, 1.2, 0.7, 5.0, 2.2, 0.9, 1.1, 3.3, 0.4, 1.8, 2.9, 0.6])
    ours = median_interval(x, seed=1)
    ref = stats.bootstrap(
        (x,), np.median, n_resamples=20000, method="percentile", random_state=5
    ).confidence_interval
    # two bootstraps differ by their resampling noise only
    assert ours.low == pytest.approx(ref.low, abs=0.15)
    assert ours.high == pytest.approx(ref.high, abs=0.3)
