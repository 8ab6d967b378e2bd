"""The rank shortcuts of update_data's numerics against NumPy's SVD: the QR row space
(problem.row_space), the condition-estimate test (hankel.clearly_full_rank) and the Gram
test of the persistency check (hankel.gram_full_rank), on matrices with prescribed
singular values."""

from __future__ import annotations

import numpy as np
import pytest

from deepc_casadi.hankel import check_persistency, clearly_full_rank, gram_full_rank, hankel
from deepc_casadi.problem import row_space


def _with_singular_values(s, cols, seed=0):
    rng = np.random.default_rng(seed)
    k = len(s)
    U = np.linalg.qr(rng.normal(size=(k, k)))[0]
    V = np.linalg.qr(rng.normal(size=(cols, k)))[0]
    return (U * np.asarray(s, float)) @ V.T


@pytest.mark.parametrize("cond", [1e1, 1e4, 1e7, 1e9, 1e12, 1e15])
def test_clearly_full_rank_only_where_the_svd_says_full(cond):
    X = _with_singular_values(np.geomspace(1.0, 1.0 / cond, 12), 40)
    s = np.linalg.svd(X, compute_uv=False)
    for rtol in (1e-10, 1e-13):
        if clearly_full_rank(X, rtol):
            assert s[-1] > rtol * s[0]
    assert clearly_full_rank(X, 1e-10) == (cond <= 1e4)  # the margin: 1e3·k·rtol
    # the Gram test: only far from the cut (cond <~ 1e5)
    gram = gram_full_rank(X)
    assert gram == (cond <= 1e4)


@pytest.mark.parametrize("rank", [12, 9, 3])
def test_row_space_spans_the_svd_row_space(rank):
    s = np.r_[np.geomspace(1.0, 1e-3, rank), np.zeros(12 - rank)]
    X = _with_singular_values(s, 40, seed=rank)
    X[:, :] *= np.geomspace(1.0, 1e4, 12)[:, None]  # rows in other units
    space = row_space(X, 1e-10)
    assert space.rank == rank
    V = space.V
    np.testing.assert_allclose(V.T @ V, np.eye(rank), atol=1e-12)
    np.testing.assert_allclose(V @ V.T, np.linalg.pinv(X, rcond=1e-10) @ X, atol=1e-9)
    np.testing.assert_allclose(space.XV, X @ V, atol=1e-10 * np.abs(X).max())
    beta = np.arange(rank, dtype=float)
    np.testing.assert_allclose(space.combine(beta), V @ beta, atol=1e-12)
    g = np.random.default_rng(1).normal(size=40)
    np.testing.assert_allclose(space.coordinates(g), V.T @ g, atol=1e-12)


def test_persistency_shortcut_agrees_with_the_svd():
    rng = np.random.default_rng(2)
    u = rng.normal(size=(300, 2))
    assert check_persistency(u, 10) == 20 == np.linalg.matrix_rank(hankel(u, 10))
    slow = np.cumsum(rng.normal(size=(300, 2)), axis=0)  # a random walk: ill-conditioned
    H = hankel(slow, 10)
    assert check_persistency(slow, 10) == np.linalg.matrix_rank(H)
    t = np.arange(300)[:, None]
    sines = np.hstack([np.sin(0.3 * t), np.cos(0.7 * t)])  # rank 2 per channel
    rank = np.linalg.matrix_rank(hankel(sines, 10))
    assert rank == 4
    with pytest.raises(ValueError, match=f"rank of the input Hankel matrix is {rank},"):
        check_persistency(sines, 10)
