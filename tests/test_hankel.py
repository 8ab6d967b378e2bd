import numpy as np
import pytest

from deepc_casadi import DeePC, check_persistency, hankel


def test_hankel_matches_definition(rng):
    w = rng.normal(size=(9, 3))
    L = 4
    H = hankel(w, L)
    assert H.shape == (L * 3, 9 - L + 1)
    for j in range(H.shape[1]):
        col = np.concatenate([w[j + i] for i in range(L)])
        np.testing.assert_array_equal(H[:, j], col)


def test_hankel_scalar_signal():
    np.testing.assert_array_equal(hankel(np.arange(4.0), 2), [[0, 1, 2], [1, 2, 3]])


@pytest.mark.parametrize("depth", [0, 10, 2.5])
def test_hankel_bad_depth(depth):
    with pytest.raises((ValueError, TypeError), match="depth"):
        hankel(np.zeros((9, 1)), depth)


def test_hankel_rejects_nan():
    w = np.zeros((5, 2))
    w[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        hankel(w, 2)


def test_persistency_pass_and_fail(rng):
    L = 6
    assert check_persistency(rng.normal(size=(100, 2)), L) == 2 * L
    # a sum of two sinusoids is exciting of order 4 only: rank 4 < m·L = 6
    t = np.arange(100.0)
    u = (np.sin(0.3 * t) + np.sin(1.1 * t))[:, None]
    with pytest.raises(ValueError) as e:
        check_persistency(u, L)
    msg = str(e.value)
    assert "rank" in msg and "is 4" in msg and "needed m·L = 6" in msg
    assert "T = (m+1)·L - 1 = 11" in msg


def test_persistency_too_short(rng):
    with pytest.raises(ValueError, match=r"T = \(m\+1\)·L - 1 = 26 samples"):
        check_persistency(rng.normal(size=(20, 2)), 9)


def test_controller_checks_excitation():
    u = np.ones((100, 1))
    y = np.ones((100, 1))
    with pytest.raises(ValueError, match="not persistently exciting"):
        DeePC(u, y, T_ini=2, horizon=5)


@pytest.mark.parametrize("T, depth", [(5, 1), (5, 5), (9, 4)])
def test_hankel_is_a_fresh_writeable_copy(T, depth):
    # one row (depth 1) or one column (depth T) used to return a read-only alias of w
    w = np.arange(float(T))
    H = hankel(w, depth)
    assert H.flags.writeable and H.flags.c_contiguous
    assert not np.shares_memory(H, w)
    w[0] = 99.0
    assert H[0, 0] == 0.0


def test_persistency_message_with_the_order(rng):
    # depth L = 14, n = 2: the rank needed is m·(L+n) = 32 and the length (m+1)·(L+n) - 1 = 47
    u = rng.normal(size=(100, 2))
    u[:, 1] = 0.0
    with pytest.raises(ValueError) as e:
        check_persistency(u, 14, order=2)
    msg = str(e.value)
    rank = np.linalg.matrix_rank(hankel(u, 16))
    assert f"is {rank}, needed m·(L+n) = 32" in msg
    assert "T = (m+1)·(L+n) - 1 = 47" in msg


@pytest.mark.parametrize("order", [None, 2])
def test_persistency_too_short_names_the_rank(rng, order):
    # T = 20, depth 9 (+2): the Hankel matrix has T - L + 1 columns, fewer than m·L rows
    L = 9 + (order or 0)
    with pytest.raises(ValueError) as e:
        check_persistency(rng.normal(size=(20, 2)), 9, order=order)
    msg = str(e.value)
    cols = 20 - L + 1
    assert f"rank is at most {cols}, needed m·{'(L+n)' if order else 'L'} = {2 * L}" in msg
    assert f"T = (m+1)·{'(L+n)' if order else 'L'} - 1 = {3 * L - 1}" in msg


def test_controller_too_short_names_the_rank(rng):
    # T = 40, L = 14: 27 columns, rank needed 28, at least 41 samples
    with pytest.raises(ValueError, match=r"rank is at most 27, needed m·\(T_ini \+ horizon\) = 28"):
        DeePC(rng.normal(size=(40, 2)), rng.normal(size=(40, 2)), T_ini=2, horizon=12)
