"""The paper's low-rank step: deepc_casadi.lowrank and DeePC(hankel_rank=...)."""

import pickle

import numpy as np
import pytest
import scipy.linalg

from deepc_casadi import DeePC
from deepc_casadi.lowrank import estimate_order, low_rank_approximation


def lti_data(n=2, m=1, p=1, T=120, noise=0.0, seed=0):
    """A random stable order-n system driven by white noise, with optional output noise."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    B, C = rng.normal(size=(n, m)), rng.normal(size=(p, n))
    u = rng.normal(size=(T, m))
    x = rng.normal(size=n)
    y = np.zeros((T, p))
    for t in range(T):
        y[t] = C @ x
        x = A @ x + B @ u[t]
    return u, y + noise * rng.normal(size=(T, p))


def stacked_hankel(u, y, L):
    """H_L([u y]) built per channel with scipy.linalg.hankel and interleaved time-major."""
    w = np.hstack([u, y])
    T, q = w.shape
    H = np.zeros((q * L, T - L + 1))
    for c in range(q):
        H[c::q] = scipy.linalg.hankel(w[:L, c], w[L - 1 :, c])
    return H


def sv(u, y, L):
    return np.linalg.svd(stacked_hankel(u, y, L), compute_uv=False)


# ------------------------------------------------------------------- the approximation
def test_noise_free_data_are_left_unchanged():
    u, y = lti_data(n=3, m=2, p=2, T=150)
    res = low_rank_approximation(u, y, 6)
    assert (res.rank, res.order, res.order_estimated) == (2 * 6 + 3, 3, True)
    assert res.iterations == 0 and res.converged
    assert np.array_equal(res.u, u) and np.array_equal(res.y, y)
    # forced rounds on data already of rank r move them by round-off only
    with pytest.warns(RuntimeWarning, match="max_iter"):
        forced = low_rank_approximation(u, y, 6, order=3, tol=0.0, max_iter=20, memory=0)
    assert forced.iterations == 20
    assert np.abs(forced.y - y).max() <= 1e-12 * np.abs(y).max()


@pytest.mark.parametrize("fix_inputs", [True, False])
def test_noisy_data_reach_the_rank_and_the_distance_never_grows(fix_inputs):
    u, y = lti_data(n=2, m=1, p=2, T=200, noise=0.02, seed=3)
    L = 5
    assert sv(u, y, L)[L + 2] / sv(u, y, L)[0] > 1e-3  # the raw data are far from rank r
    res = low_rank_approximation(u, y, L, order=2, fix_inputs=fix_inputs)
    r = 1 * L + 2
    s = sv(res.u, res.y, L)
    assert res.converged and res.rank == r
    assert s[r] / s[0] <= 1e-8 and res.sv_ratio == pytest.approx(s[r] / s[0], rel=1e-3)
    # the distance to the rank-r matrices never increases (the projections' invariant)
    d = res.distance
    assert len(d) == res.iterations + 1 and res.iterations > 5
    assert np.all(np.diff(d) <= 1e-12 * d[0])
    assert d[0] == pytest.approx(np.sqrt(np.sum(sv(u, y, L)[r:] ** 2)), rel=1e-10)
    assert d[-1] == pytest.approx(np.sqrt(np.sum(s[r:] ** 2)), rel=1e-6, abs=1e-14 * s[0])
    # the residual history is the distance to the data
    w_d, w = np.hstack([u, y]), np.hstack([res.u, res.y])
    assert res.residual[0] == 0.0
    assert res.residual[-1] == pytest.approx(np.linalg.norm(w_d - w), rel=1e-10)
    # a small correction of the noise's size, not a different signal
    assert np.linalg.norm(w_d - w) < 0.02 * np.sqrt(w_d.size)
    if fix_inputs:
        assert np.array_equal(res.u, u)
    else:
        assert not np.array_equal(res.u, u)


def test_plain_rounds_equal_an_independent_alternating_projection():
    """Plain Cadzow (memory=0) against alternating projections written from the
    definitions: scipy's Hankel matrices, the SVD truncation and the Hankel projection as
    the least-squares fit of the structure's linear map (not anti-diagonal averaging)."""
    u, y = lti_data(n=2, m=1, p=1, T=40, noise=0.05, seed=7)
    L, r, rounds = 4, 6, 25
    T, m, p = 40, 1, 1
    # S maps the output samples to the output rows of vec(H_L(w))
    rows = np.arange((m + p) * L).reshape(L, m + p)[:, m:]
    S = np.zeros((L * p * (T - L + 1), T * p))
    k = 0
    for i in range(L):
        for c in range(p):
            for j in range(T - L + 1):
                S[k, (i + j) * p + c] = 1.0
                k += 1
    yk = y.copy()
    for _ in range(rounds):
        U, s, Vt = np.linalg.svd(stacked_hankel(u, yk, L))
        Hr = (U[:, :r] * s[:r]) @ Vt[:r]
        target = Hr[rows.ravel()]  # output rows, in (block i, channel c) order
        yk = np.linalg.lstsq(S, target.ravel(), rcond=None)[0].reshape(T, p)
    with pytest.warns(RuntimeWarning, match="max_iter"):
        res = low_rank_approximation(u, y, L, rank=r, tol=0.0, max_iter=rounds, memory=0)
    assert res.iterations == rounds and not res.converged
    np.testing.assert_allclose(res.y, yk, rtol=0, atol=1e-12 * np.abs(y).max())
    # and the answer moved: the comparison is not between two copies of the data
    assert np.abs(yk - y).max() > 1e-3


def test_acceleration_reaches_the_plain_iterations_limit():
    """Anderson mixing changes the path and lands on another point of the rank-r Hankel
    set, but one next to plain Cadzow's limit: the two differ by under 1 % of the correction
    (0.4 % here) and their distances to the data agree to 1e-3."""
    u, y = lti_data(n=2, m=1, p=1, T=60, noise=0.01, seed=5)
    fast = low_rank_approximation(u, y, 5, order=2, tol=1e-10)
    plain = low_rank_approximation(u, y, 5, order=2, tol=1e-10, memory=0, max_iter=200_000)
    assert fast.converged and plain.converged and fast.iterations < plain.iterations / 5
    assert np.abs(fast.y - plain.y).max() < 1e-2 * np.abs(fast.y - y).max()
    assert fast.residual[-1] == pytest.approx(plain.residual[-1], rel=1e-3)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_order_is_estimated_from_the_singular_value_gap(n):
    u, y = lti_data(n=n, m=2, p=2, T=300, noise=1e-4, seed=n)
    est, s = estimate_order(u, y, 8)
    assert est == n
    np.testing.assert_allclose(s, sv(u, y, 8), rtol=1e-10)


def test_max_iter_reached_warns_and_says_so():
    u, y = lti_data(noise=0.05)
    with pytest.warns(RuntimeWarning, match="max_iter = 3"):
        res = low_rank_approximation(u, y, 5, order=2, max_iter=3)
    assert not res.converged and res.iterations == 3 and "converged=False" in repr(res)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        (dict(rank=2 * 5 + 1), ValueError, "larger than the data allow"),
        (dict(rank=4), ValueError, "below m·L = 5"),
        (dict(rank=0), ValueError, "rank must be an integer >= 1"),
        (dict(rank=6.0), TypeError, "rank must be an int"),
        (dict(order=-1), ValueError, "order must be an integer >= 0"),
        (dict(order=6), ValueError, r"m·L \+ order = 1·5 \+ 6 = 11 is larger"),
        (dict(depth=500), ValueError, "depth must satisfy"),
        (dict(depth=2.0), TypeError, "depth must be an int"),
        (dict(tol=-1.0), ValueError, "tol must be finite and >= 0"),
        (dict(tol="1e-8"), TypeError, "tol must be a float"),
        (dict(max_iter=True), TypeError, "max_iter must be an int"),
        (dict(memory=-1), ValueError, "memory must be an integer >= 0"),
        (dict(fix_inputs=1), TypeError, "fix_inputs must be a bool"),
    ],
)
def test_bad_arguments_are_refused_by_name(kwargs, exc, match):
    u, y = lti_data(noise=0.01)
    args = {"depth": 5, **kwargs}
    with pytest.raises(exc, match=match):
        low_rank_approximation(u, y, **args)


def test_bad_data_are_refused_by_name():
    u, y = lti_data()
    with pytest.raises(ValueError, match="same number of samples"):
        low_rank_approximation(u, y[:-1], 5)
    bad = y.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="y contains NaN"):
        low_rank_approximation(u, bad, 5)


# ------------------------------------------------------------------- DeePC(hankel_rank=...)
@pytest.fixture(scope="module")
def small():
    return lti_data(n=2, m=1, p=1, T=150, noise=0.01, seed=11)


@pytest.mark.parametrize("reg_g", ["l1", "l2", "projection"])
def test_deepc_on_low_rank_data_solves_and_pickles(small, reg_g):
    u, y = small
    ctrl = DeePC(u, y, T_ini=3, horizon=6, reg_g=reg_g, lambda_g=0.1, solver="daqp",
                 hankel_rank="auto", order=2)  # fmt: skip
    lr = ctrl.low_rank
    assert lr.rank == 9 + 2 and lr.order == 2 and not lr.order_estimated and lr.converged
    assert "low-rank data: hankel_rank=11, n=2 (given)" in repr(ctrl)
    # the problem's Hankel blocks come from the approximated data; u_data stays the given
    H = stacked_hankel(lr.u, lr.y, 9)
    np.testing.assert_array_equal(ctrl.spec.Yf, H[2 * 3 :][1::2])
    np.testing.assert_array_equal(ctrl.spec.Up, H[: 2 * 3][0::2])
    assert np.array_equal(ctrl.u_data, u) and np.array_equal(ctrl.y_data, y)
    sol = ctrl.solve(u[-3:], y[-3:], [0.5])
    assert sol.status == "solved"
    copy = pickle.loads(pickle.dumps(ctrl))
    assert copy._init_args["hankel_rank"] == "auto"
    np.testing.assert_array_equal(copy.low_rank.y, lr.y)
    np.testing.assert_array_equal(copy.spec.Yf, ctrl.spec.Yf)
    again = copy.solve(u[-3:], y[-3:], [0.5])
    assert again.status == "solved"
    np.testing.assert_allclose(again.u, sol.u, atol=1e-9)


def test_deepc_hankel_rank_int_and_none(small):
    u, y = small
    raw = DeePC(u, y, T_ini=3, horizon=6, reg_g="l2", solver="daqp")
    assert raw.low_rank is None and "low-rank" not in repr(raw)
    np.testing.assert_array_equal(raw.spec.Yf, stacked_hankel(u, y, 9)[6:][1::2])
    ctrl = DeePC(u, y, T_ini=3, horizon=6, reg_g="l2", solver="daqp", hankel_rank=12)
    assert ctrl.low_rank.rank == 12 and ctrl.low_rank.order == 3
    assert "hankel_rank=12, n=3 (given)" in repr(ctrl)
    est = DeePC(u, y, T_ini=3, horizon=6, reg_g="l2", solver="daqp", hankel_rank="auto")
    assert est.low_rank.order == 2 and "n=2 (estimated)" in repr(est)


@pytest.mark.parametrize(
    "value, exc, match",
    [
        (0, ValueError, "hankel_rank must be None, 'auto' or an int >= 1, got 0"),
        (-3, ValueError, "hankel_rank must be None, 'auto' or an int >= 1"),
        (11.0, TypeError, "hankel_rank must be None, an int or 'auto', got float"),
        (True, TypeError, "hankel_rank must be None, an int or 'auto', got bool"),
        ("full", ValueError, "hankel_rank must be None, an int or 'auto', got 'full'"),
        (19, ValueError, "hankel_rank = 19 is larger than the data allow"),
        (8, ValueError, r"hankel_rank = 8 is below m·L = 1·9 = 9"),
    ],
)
def test_deepc_bad_hankel_rank_is_refused_by_name(small, value, exc, match):
    u, y = small
    with pytest.raises(exc, match=match):
        DeePC(u, y, T_ini=3, horizon=6, hankel_rank=value)


def test_deepc_auto_rank_with_too_large_an_order(small):
    u, y = small
    # order = 10 passes the persistency check (T = 150) but m·L + n = 19 > (m+p)·L = 18
    with pytest.raises(ValueError, match=r"hankel_rank='auto' \(m·L \+ order = 1·9 \+ 10"):
        DeePC(u, y, T_ini=3, horizon=6, hankel_rank="auto", order=10)


def test_paper_data_auto_rank(paper_data):
    """The paper's 2×2 data set: n = 2 found, σ₃₁/σ₁ <= 1e-8 reached, a window solved."""
    from deepc_casadi.presets import PAPER_LOW_RANK

    _, u, y = paper_data
    ctrl = DeePC(u, y, **dict(PAPER_LOW_RANK, order=None), solver="daqp")
    lr = ctrl.low_rank
    assert (lr.rank, lr.order, lr.order_estimated, lr.converged) == (30, 2, True, True)
    s = sv(lr.u, lr.y, 14)
    assert s[30] / s[0] <= 1e-8
    assert np.all(np.diff(lr.distance) <= 1e-12 * lr.distance[0])
    assert ctrl.solve(u[-2:], y[-2:], [0.0, 0.0]).status == "solved"
