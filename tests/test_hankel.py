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
    with pytest.raises(ValueError, match="T >= 26"):
        check_persistency(rng.normal(size=(20, 2)), 9)


def test_controller_checks_excitation():
    u = np.ones((100, 1))
    y = np.ones((100, 1))
    with pytest.raises(ValueError, match="not persistently exciting"):
        DeePC(u, y, T_ini=2, horizon=5)
