"""The tuners from the literature (best fixed λ, Mattsson's normalization, the crossing rule)
against hand computations."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from deepc_casadi import Tuner
from tuners import BestFixedTuner, CrossingTuner, DataNormalizedTuner, FixedTuner
from tuners.crossing import crossing


# ------------------------------------------------------------------ best fixed λ
def test_best_fixed_selects_by_median_over_training_seeds_only():
    table = []
    scores = {0.01: [5, 1, 9, 0], 0.1: [3, 4, 100, 0], 1.0: [2, 6, 7, 0]}
    for lam, s in scores.items():
        table += [(lam, seed, v) for seed, v in enumerate(s)]
    # medians over seeds 0-2: 5, 4, 6 -> 0.1; seed 3 (held out) would tie everything at 0
    t = BestFixedTuner(table, train_seeds=[0, 1, 2])
    assert t.lambda_g == 0.1 and t.medians == {0.01: 5.0, 0.1: 4.0, 1.0: 6.0}
    assert isinstance(t, Tuner) and t.propose(0, None) == 0.1
    # held-out seed alone: a tie at 0 goes to the smallest λ
    assert BestFixedTuner(table, train_seeds=[3]).lambda_g == 0.01


def test_best_fixed_counts_blow_ups_as_worst():
    # λ = 1 has the best finite scores but blows up on 2 of 3 seeds: median inf
    table = [(1.0, 0, 0.1), (1.0, 1, math.nan), (1.0, 2, math.inf)]
    table += [(0.5, s, 2.0) for s in range(3)]
    assert BestFixedTuner(np.array(table), train_seeds=range(3)).lambda_g == 0.5
    with pytest.raises(ValueError, match="finite median"):
        BestFixedTuner(table[:3], train_seeds=range(3))
    with pytest.raises(ValueError, match="no row"):
        BestFixedTuner(table, train_seeds=[7])
    with pytest.raises(ValueError, match="rows"):
        BestFixedTuner([(1.0, 0)], train_seeds=[0])


# ------------------------------------------------------------------ λ = β·Nc
def test_data_normalized_scales_with_the_columns():
    assert DataNormalizedTuner(5e-5, nc=600).propose(0, None) == pytest.approx(0.03)
    inner = FixedTuner(0.03)
    t = DataNormalizedTuner(inner, nc=300, nc_ref=600)
    assert t.propose(0, None) == pytest.approx(0.015)
    assert isinstance(t, Tuner) and t.lambda_y is None
    inner.lambda_y = 2.0  # passed through
    assert t.lambda_y == 2.0
    with pytest.raises(ValueError, match="nc_ref is required"):
        DataNormalizedTuner(inner, nc=300)
    with pytest.raises(ValueError, match="only for a tuner"):
        DataNormalizedTuner(0.1, nc=300, nc_ref=600)
    with pytest.raises(ValueError, match="beta"):
        DataNormalizedTuner(-1.0, nc=300)
    with pytest.raises(ValueError, match="nc must be"):
        DataNormalizedTuner(0.1, nc=0)
    with pytest.raises(TypeError, match="inner"):
        DataNormalizedTuner("0.1", nc=10)


def test_data_normalized_keeps_lambda_over_nc_invariant_for_a_real_controller():
    from deepc_casadi import DeePC
    from plants import GaussianNoise, collect_data, paper_lti

    ratios = []
    for T in (200, 400):
        u, y = collect_data(paper_lti(), T=T, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
        ctrl = DeePC(u, y, T_ini=4, horizon=10, codegen=False)
        lam = DataNormalizedTuner(1e-4, nc=ctrl.Nc).propose(0, None)
        ratios.append(lam / ctrl.Nc)
    assert ratios[0] == pytest.approx(ratios[1]) == pytest.approx(1e-4)


# ------------------------------------------------------------------ the crossing rule
def test_crossing_by_hand():
    # f = num - den = 3, 1, -2 at λ = 1, 0.1, 0.01: cross 1/3 of the way (in log λ) below 0.1
    lam = crossing([0.01, 1.0, 0.1], num=[1.0, 4.0, 2.0], den=[3.0, 1.0, 1.0])
    assert lam == pytest.approx(10 ** (-1 - 1 / 3))
    assert crossing([1.0, 0.1], [5.0, 5.0], [1.0, 1.0]) == 0.1  # f > 0: smallest
    assert crossing([1.0, 0.1], [0.0, 0.0], [1.0, 1.0]) == 1.0  # f <= 0: largest
    # a NaN grid value (failed solve) is skipped: the crossing is between 1 and 0.01
    lam = crossing([1.0, 0.1, 0.01], [2.0, np.nan, 0.0], [0.0, np.nan, 2.0])
    assert lam == pytest.approx(0.1)
    with pytest.raises(ValueError, match="no grid value"):
        crossing([1.0], [np.nan], [1.0])


class _FakeDeePC:
    """Solutions with ŷ = c/λ-free prediction and ‖g‖ ∝ 1/λ, to check num/den by hand."""

    m, p, T_ini, horizon = 1, 2, 2, 3

    def __init__(self):
        self.calls = []

    def solve(self, u_ini, y_ini, y_ref, lambda_g):
        self.calls.append(lambda_g)
        y = np.asarray(y_ref) + lambda_g  # tracking error grows with λ
        g = np.full(4, 0.1 / lambda_g)  # the solution shrinks with λ
        return SimpleNamespace(solved=lambda_g != 0.5, y=y, g=g)


def test_crossing_tuner_num_and_den_by_hand():
    ctrl = _FakeDeePC()
    var = np.array([1.0, 4.0])
    t = CrossingTuner(ctrl, noise_var=var, grid=[0.01, 0.1, 0.5, 1.0])
    num, den = t.curves(np.zeros((2, 1)), np.zeros((2, 2)), np.zeros(2))
    # num = 3 steps * λ² (1/1 + 1/4); den = N ‖g‖² = 3 * 4 * (0.1/λ)²; λ = 0.5 is not solved
    lam = np.array([1.0, 0.5, 0.1, 0.01])
    expect_num = 3 * lam**2 * 1.25
    expect_den = 12 * (0.1 / lam) ** 2
    expect_num[1] = expect_den[1] = np.nan
    np.testing.assert_allclose(num, expect_num)
    np.testing.assert_allclose(den, expect_den)
    h = SimpleNamespace(u=np.zeros((10, 1)), y=np.zeros((10, 2)), r=np.zeros((10, 2)))
    assert t.propose(1, h) == t.default  # fewer than T_ini samples
    got = t.propose(5, h)
    want = crossing(lam, expect_num, expect_den)
    assert got == pytest.approx(want) and 0.1 <= got <= 1.0
    # the reference past the end of the run holds its last value (3 rows asked at t = 9)
    assert t.propose(9, h) == pytest.approx(want)


def test_crossing_tuner_running_mean():
    seq = iter([1.0, 3.0, 2.0])
    t = CrossingTuner(_FakeDeePC(), noise_var=1.0, grid=[0.1, 1.0], running_mean=True)
    t.curves = lambda *a: (np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    import tuners.crossing as mod

    real = mod.crossing
    mod.crossing = lambda *a: next(seq)
    try:
        h = SimpleNamespace(u=np.zeros((9, 1)), y=np.zeros((9, 2)), r=np.zeros((9, 2)))
        out = [t.propose(k, h) for k in (3, 4, 5)]
    finally:
        mod.crossing = real
    np.testing.assert_allclose(out, [1.0, 2.0, 2.0])  # means of 1; 1, 3; 1, 3, 2


def test_crossing_tuner_refuses_bad_arguments():
    with pytest.raises(ValueError, match="noise_var"):
        CrossingTuner(_FakeDeePC(), noise_var=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="grid"):
        CrossingTuner(_FakeDeePC(), noise_var=1.0, grid=[1.0])


def test_crossing_tuner_in_a_closed_loop():
    from deepc_casadi import DeePC, simulate
    from plants import GaussianNoise, collect_data, paper_lti

    u, y = collect_data(paper_lti(), T=200, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
    ctrl = DeePC(u, y, T_ini=2, horizon=8, Q=100.0, R=1.0, reg_g="l2", codegen=False)
    grid = np.logspace(-3, 1, 5)
    t = CrossingTuner(ctrl, noise_var=1e-6, grid=grid)
    res = simulate(paper_lti(), ctrl, t, steps=12, x0=[0.05, 0.0], noise=GaussianNoise(1e-6))
    lam = res.lambda_g[res.control_start :]
    assert np.all((lam >= grid[0]) & (lam <= grid[-1]))
    # each proposal is the crossing of that step's curves
    for k, (num, den) in enumerate(zip(t.num, t.den, strict=True)):
        assert lam[k] == pytest.approx(crossing(t.grid, num, den))
