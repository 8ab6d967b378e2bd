"""The polisher's reduced KKT solves (variables fixed by active unit rows eliminated) against
one LU of the whole KKT matrix, on QPs shaped like the ℓ1 slacks: the fixed variables have no
Hessian block, general rows couple them to the others, some unit rows have coefficients
other than 1."""

import numpy as np
import pytest
import scipy.linalg as sla

from deepc_casadi import polish
from deepc_casadi.polish import ActiveSetPolisher


def _slack_qp(rng, coefs):
    """``min ½zᵀHz + qᵀz + cᵀs`` with ``s`` (no Hessian) bounded below by unit rows
    ``coef·s_j >= lo_j`` and coupled to ``z`` by equalities ``A [z; s] = b``; the optimum has
    every ``s`` on its bound (``c > 0`` and large)."""
    nz, ns = 6, coefs.size
    n = nz + ns
    G = rng.normal(size=(nz, nz))
    P = np.zeros((n, n))
    P[:nz, :nz] = G @ G.T + nz * np.eye(nz)
    q = np.concatenate([rng.normal(size=nz), 50.0 + rng.uniform(size=ns)])
    A = np.hstack([rng.normal(size=(2, nz)), rng.normal(size=(2, ns))])
    b = rng.normal(size=2)
    C = np.zeros((ns, n))
    C[np.arange(ns), nz + np.arange(ns)] = coefs
    lo = rng.uniform(-1.0, 1.0, ns)
    hi = np.full(ns, np.inf)
    unit = (np.arange(ns), nz + np.arange(ns), coefs)
    return P, q, A, b, C, lo, hi, unit


def _all_lower(ns):
    return np.zeros(ns, dtype=bool), np.ones(ns, dtype=bool)


@pytest.mark.parametrize("coefs", [np.ones(4), np.array([1.0, 2.5, 0.5, 3.0])])
def test_reduced_solve_without_the_fixed_variables_hessian_block(coefs):
    """The fixed variables' Hessian block is zero (its product is skipped) and the unit
    coefficients are 1 or not (the division skipped or not): the reduced LU's solves, one
    right-hand side or several, equal ``scipy.linalg.solve`` of the whole KKT matrix."""
    rng = np.random.default_rng(11)
    P, q, A, b, C, lo, hi, unit = _slack_qp(rng, coefs)
    up, dn = _all_lower(coefs.size)
    pol = ActiveSetPolisher(A, C, unit)
    K, lu = pol._factor((0, up.tobytes(), dn.tobytes()), P, up, dn)
    assert lu.ev.size == coefs.size and lu.K_ee is None
    assert lu.scaled == (not np.all(coefs == 1.0))
    rhs = rng.normal(size=(K.shape[0], 3))
    ref = sla.solve(K, rhs)
    np.testing.assert_allclose(lu.solve(rhs), ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(lu.solve(rhs[:, 1]), ref[:, 1], rtol=1e-10, atol=1e-10)


def test_nothing_eliminated_factors_the_whole_kkt_matrix():
    """No unit row active: the LU is of ``K`` itself (no reduced blocks) and its solves
    equal ``scipy.linalg.solve`` (two slacks, two equalities: ``K`` is regular)."""
    rng = np.random.default_rng(12)
    P, q, A, b, C, lo, hi, unit = _slack_qp(rng, np.ones(2))
    up = dn = np.zeros(2, dtype=bool)
    pol = ActiveSetPolisher(A, C, unit)
    assert pol._eliminated(up, dn, P.shape[0])[0].size == 0
    K, lu = pol._factor((0, up.tobytes(), dn.tobytes()), P, up, dn)
    assert lu.R is None and lu.sets_unit_rows  # no active unit row to set
    rhs = rng.normal(size=K.shape[0])
    np.testing.assert_allclose(lu.solve(rhs), sla.solve(K, rhs), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("refine", [False, True])
def test_fixed_variables_are_exactly_on_their_bounds(refine, monkeypatch):
    """The polished point equals that of one LU of the whole KKT matrix (no unit rows), and
    each fixed variable is ``lo / coef`` to the last bit: from the reduced solve itself when
    no refinement step was taken, reset after one (forced here by a perturbed first solve)."""
    rng = np.random.default_rng(13)
    coefs = np.array([2.5, 1.0, 0.7, 3.0, 1.3])
    P, q, A, b, C, lo, hi, unit = _slack_qp(rng, coefs)
    up, dn = _all_lower(coefs.size)
    whole = ActiveSetPolisher(A, C)
    ref = whole(P, q, b, lo, hi, None, None, active=(up, dn))
    assert ref is not None, whole.last_reason
    if refine:
        solve = polish._ReducedLU.solve
        calls = []

        def perturbed(self, rhs):
            out = solve(self, rhs)
            calls.append(1)
            return out * (1.0 + 1e-7) if len(calls) == 1 else out

        monkeypatch.setattr(polish._ReducedLU, "solve", perturbed)
    pol = ActiveSetPolisher(A, C, unit)
    out = pol(P, q, b, lo, hi, None, None, active=(up, dn))
    assert out is not None, pol.last_reason
    if refine:
        assert len(calls) > 1  # a refinement step was taken
    x = out[0]
    s = x[unit[1]]
    assert s.tobytes() == (lo / coefs).tobytes()
    np.testing.assert_allclose(x, ref[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out[2], ref[2], rtol=1e-8, atol=1e-10)


def test_a_pinned_unit_row_is_kept_and_its_variable_set():
    """A unit row active on both sides (``lo == hi``) is not eliminated; the solve then does
    not set every active unit row itself, and the polished variable is still exactly on
    its bound (set after the solve), as the whole KKT's point is up to round-off."""
    rng = np.random.default_rng(14)
    coefs = np.array([2.0, 1.0, 4.0])
    P, q, A, b, C, lo, hi, unit = _slack_qp(rng, coefs)
    hi = hi.copy()
    hi[0] = lo[0]
    up, dn = _all_lower(coefs.size)
    up = up.copy()
    up[0] = True
    pol = ActiveSetPolisher(A, C, unit)
    K, lu = pol._factor((0, up.tobytes(), dn.tobytes()), P, up, dn)
    assert lu.ev.size == 2 and not lu.sets_unit_rows
    ref = ActiveSetPolisher(A, C)._solve(P, q, b, lo, hi, 0, (up, dn))
    out = pol._solve(P, q, b, lo, hi, 0, (up, dn))
    # a pinned row's two multipliers are not unique: the point is, and it verifies or not
    # alike; compared is the point of the KKT solve
    x = pol.last_point[0]
    assert x[unit[1]].tobytes() == (lo / coefs).tobytes()
    whole = ActiveSetPolisher(A, C)
    whole._solve(P, q, b, lo, hi, 0, (up, dn))
    np.testing.assert_allclose(x, whole.last_point[0], rtol=1e-8, atol=1e-10)
    assert (out is None) == (ref is None)


def test_every_variable_fixed_leaves_nothing_to_factor():
    """A box QP with every variable on a bound: the reduced system is empty (LAPACK refuses a
    0 x 0 factorization); the solve is the fixed values and their multipliers, equal to
    ``scipy.linalg.solve`` of the whole KKT matrix."""
    n = 4
    P = np.diag([1.0, 2.0, 3.0, 4.0])
    C = np.eye(n)
    unit = (np.arange(n), np.arange(n), np.ones(n))
    pol = ActiveSetPolisher(np.zeros((0, n)), C, unit)
    up = np.array([True, False, True, False])
    K, lu = pol._factor((0, up.tobytes(), (~up).tobytes()), P, up, ~up)
    assert lu.lu is None and lu.R.size == 0
    rhs = np.arange(1.0, 2 * n + 1)
    np.testing.assert_allclose(lu.solve(rhs), sla.solve(K, rhs), rtol=1e-12, atol=1e-12)
    # the polish of min ½xᵀPx + qᵀx on 0 <= x <= 1 with every bound reached (closed form)
    q = np.array([-5.0, 1.0, -9.0, 2.0])
    out = pol.from_guess(P, q, np.zeros(0), np.zeros(n), np.ones(n), 0, (up, ~up), steps=0)
    assert out is not None, pol.last_reason
    np.testing.assert_allclose(out[0], [1.0, 0.0, 1.0, 0.0], atol=1e-14)
