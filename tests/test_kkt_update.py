"""KKT solves bordered from a nearby factored active set, against ``scipy.linalg.solve`` of the
new KKT matrix itself: rows joining, rows leaving, a row changing sides, unit rows (the
variables the base factorization eliminated), one right-hand side and several."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from deepc_casadi import polish
from deepc_casadi.kkt_update import BorderedLU, positions
from deepc_casadi.polish import ActiveSetPolisher

N, N_EQ, N_GEN = 14, 2, 12


def _qp(rng):
    """``P`` positive definite, 2 equalities, 12 general rows and a lower unit row per
    variable (``x_j >= lo_j``), as in the ℓ1 dual's bound multipliers."""
    G = rng.normal(size=(N, N))
    P = G @ G.T + N * np.eye(N)
    A = rng.normal(size=(N_EQ, N))
    C = np.vstack([rng.normal(size=(N_GEN, N)), np.eye(N)])
    unit = (N_GEN + np.arange(N), np.arange(N), np.ones(N))
    return P, A, C, unit


def _sets(rng, n_up: int, n_dn: int):
    n_in = N_GEN + N
    up, dn = np.zeros(n_in, dtype=bool), np.zeros(n_in, dtype=bool)
    rows = rng.permutation(N_GEN)
    up[rows[:n_up]] = True
    dn[rows[n_up : n_up + n_dn]] = True
    dn[N_GEN + rng.choice(N, 4, replace=False)] = True  # unit rows: eliminated by the base
    return up, dn


def _kkt(P, A, C, up, dn):
    E = np.vstack([A, C[up], C[dn]])
    k = E.shape[0]
    K = np.zeros((N + k, N + k))
    K[:N, :N], K[:N, N:], K[N:, :N] = P, E.T, E
    return K


def _move(rng, up, dn):
    """Two general rows join (one per side), one leaves, one switches sides, a unit row
    leaves and another joins."""
    up, dn = up.copy(), dn.copy()
    free = np.flatnonzero(~(up | dn)[:N_GEN])
    up[free[0]], dn[free[1]] = True, True
    on_up = np.flatnonzero(up[:N_GEN] & ~np.isin(np.arange(N_GEN), free[:2]))
    up[on_up[0]] = False
    up[on_up[1]], dn[on_up[1]] = False, True
    units = N_GEN + np.arange(N)
    leave, join = units[dn[units]][0], units[~dn[units]][0]
    dn[leave], dn[join] = False, True
    return up, dn


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bordered_solves_equal_the_new_kkt_matrix_solves(seed):
    rng = np.random.default_rng(seed)
    P, A, C, unit = _qp(rng)
    up0, dn0 = _sets(rng, 3, 2)
    pol = ActiveSetPolisher(A, C, unit)
    _, base = pol._factor((0, up0.tobytes(), dn0.tobytes()), P, up0, dn0)
    assert base.ev.size == 4  # the premise: the base eliminated its unit rows
    up, dn = _move(rng, up0, dn0)
    lu = BorderedLU(base, base.sets, up, dn, C, N, N_EQ)
    assert lu.moved == 7  # 2 joined, 1 left, 1 switched (out and in), a unit row out and in
    K = _kkt(P, A, C, up, dn)
    rhs = rng.normal(size=(K.shape[0], 3))
    np.testing.assert_allclose(lu.solve(rhs), sla.solve(K, rhs), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(lu.solve(rhs[:, 0]), sla.solve(K, rhs[:, 0]), rtol=1e-9, atol=1e-10)


def test_positions_follow_the_kkt_row_order():
    up = np.array([False, True, False, True, False])
    dn = np.array([True, False, False, False, True])
    p_up, p_dn = positions(up, dn, 10)
    np.testing.assert_array_equal(p_up, [-1, 10, -1, 11, -1])
    np.testing.assert_array_equal(p_dn, [12, -1, -1, -1, 13])


def test_a_singular_bordered_matrix_is_refused():
    """A joining row equal to a kept one makes the new KKT matrix singular: refused (the
    polisher then factors the new matrix, regularized)."""
    rng = np.random.default_rng(5)
    P, A, C, unit = _qp(rng)
    C = C.copy()
    up0, dn0 = _sets(rng, 3, 2)
    kept = np.flatnonzero(up0[:N_GEN])[0]
    free = np.flatnonzero(~(up0 | dn0)[:N_GEN])[0]
    C[free] = C[kept]
    pol = ActiveSetPolisher(A, C, unit)
    _, base = pol._factor((0, up0.tobytes(), dn0.tobytes()), P, up0, dn0)
    up = up0.copy()
    up[free] = True
    with pytest.raises(np.linalg.LinAlgError):
        BorderedLU(base, base.sets, up, dn0, C, N, N_EQ)


def test_the_polisher_borders_a_nearby_set_and_polishes_the_same_point(monkeypatch):
    """A box-and-rows QP polished on a set, then on a set a few rows away: the second
    factorization is bordered from the first, and its polished point equals the one with
    bordering off (``BORDER_MAX_MOVE = 0``) to round-off."""
    rng = np.random.default_rng(7)
    P, A, C, unit = _qp(rng)
    up0, dn0 = _sets(rng, 3, 2)
    up, dn = _move(rng, up0, dn0)
    K = _kkt(P, A, C, up, dn)
    x = rng.normal(size=N)
    # data that make (up, dn) the exact active set of the KKT point with multipliers w
    lam = np.abs(rng.normal(size=K.shape[0] - N - N_EQ)) + 0.5
    n_up = int(up.sum())
    lam[n_up:] *= -1.0
    Cx = C @ x
    hi, lo = np.where(up, Cx, Cx + 1.0), np.where(dn, Cx, Cx - 1.0)
    E = np.vstack([A, C[up], C[dn]])
    y = rng.normal(size=N_EQ)
    q = -(P @ x + E.T @ np.concatenate([y, lam]))
    b = A @ x
    results = []
    # (7 rows moved of a KKT matrix of ~30: above the default move, below the default size)
    monkeypatch.setattr(polish, "BORDER_MIN_SIZE", 0)
    for limit in (1.0, 0.0):
        monkeypatch.setattr(polish, "BORDER_MAX_MOVE", limit)
        pol = ActiveSetPolisher(A, C, unit)
        pol._factor((0, up0.tobytes(), dn0.tobytes()), P, up0, dn0)  # the base in the cache
        out = pol.from_guess(P, q, b, lo, hi, 0, (up, dn), steps=0)
        assert out is not None, pol.last_reason
        _, lu = pol._factor((0, up.tobytes(), dn.tobytes()), P, up, dn)
        assert isinstance(lu, BorderedLU) == (limit > 0)
        results.append(out)
    for a, b_ in zip(results[0], results[1], strict=True):
        np.testing.assert_allclose(a, b_, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(results[0][0], x, atol=1e-10)


@pytest.mark.parametrize("n_eq", [0, 3])
def test_kkt_products_equal_the_dense_kkt_matrix(n_eq):
    """The bordered sets' KKT products (no dense matrix formed) equal those of the KKT
    matrix written out in the polisher's row order, for one vector and for several."""
    rng = np.random.default_rng(n_eq)
    n, n_in = 12, 20
    F = rng.normal(size=(n, n))
    P, A, C = F @ F.T, rng.normal(size=(n_eq, n)), rng.normal(size=(n_in, n))
    up, dn = np.zeros(n_in, dtype=bool), np.zeros(n_in, dtype=bool)
    up[[1, 4, 9]], dn[[0, 7]] = True, True
    E = np.vstack([A, C[up], C[dn]])
    k = E.shape[0]
    K = np.block([[P, E.T], [E, np.zeros((k, k))]])
    ops = polish._KKTProducts(P, A, C, up, dn)
    v, V = rng.normal(size=n + k), rng.normal(size=(n + k, 4))
    np.testing.assert_allclose(ops.dot(v), K @ v, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(ops @ V, K @ V, rtol=1e-13, atol=1e-13)
