"""The polisher against an independent solution of a QP with a singular Hessian."""

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import lsq_linear

from deepc_casadi.polish import ActiveSetPolisher


def _hessian(rng, n, n_zero, dense_block):
    """``P = blockdiag(0, P_BB)`` with the zero rows scattered (a permutation)."""
    P = np.zeros((n, n))
    B = np.sort(rng.choice(n, n - n_zero, replace=False))
    if dense_block:
        G = rng.normal(size=(B.size, B.size))
        Pbb = G @ G.T + B.size * np.eye(B.size)
    else:
        Pbb = np.diag(rng.uniform(0.1, 10.0, B.size))
    P[np.ix_(B, B)] = Pbb
    return P


@pytest.mark.parametrize("dense_block", [False, True])
def test_polish_finds_the_optimum_of_a_box_qp(dense_block):
    """``min ½xᵀPx + qᵀx, lo <= x <= hi`` with ``P = blockdiag(0, P_BB)``: the polish from
    the right active set gives the optimum that scipy's bounded least squares finds for the
    strictly convex part, and the zero-Hessian coordinates sit on the bound their gradient
    pushes them to."""
    rng = np.random.default_rng(3)
    n = 8
    P = _hessian(rng, n, 3, dense_block)
    q = rng.normal(size=n)
    lo, hi = -np.ones(n), np.ones(n)
    C = np.eye(n)
    Z = np.flatnonzero(~np.any(P, axis=1))
    B = np.flatnonzero(np.any(P, axis=1))
    # the optimum, independently: zero-Hessian coordinates on the bound against their
    # gradient, the rest a bounded least-squares problem in the Cholesky factor of P_BB
    x = np.empty(n)
    x[Z] = np.where(q[Z] > 0, lo[Z], hi[Z])
    L = sla.cholesky(P[np.ix_(B, B)], lower=True)
    ls = sla.solve_triangular(L, -q[B], lower=True)
    x[B] = lsq_linear(L.T, ls, bounds=(lo[B], hi[B]), tol=1e-14, lsmr_tol=1e-14).x
    # multipliers from stationarity: P x + q + w = 0 on the active rows
    w = -(P @ x + q)
    w[np.abs(np.abs(x) - 1) > 1e-9] = 0.0
    pol = ActiveSetPolisher(np.zeros((0, n)), C)
    out = pol(P, q, np.zeros(0), lo, hi, x, w)
    assert out is not None, pol.last_reason
    xp = out[0]
    np.testing.assert_allclose(xp, x, atol=1e-8)
    obj = 0.5 * xp @ P @ xp + q @ xp
    assert obj <= 0.5 * x @ P @ x + q @ x + 1e-12


def _diagonal_box_qp():
    """``min ½xᵀPx + qᵀx, -1 <= x <= 1`` with a diagonal ``P``: its optimum is the clipped
    unconstrained minimizer (x0 = -1, x1 = 1, x5 = -1 at their bounds)."""
    rng = np.random.default_rng(4)
    n = 6
    P = np.diag(rng.uniform(1.0, 2.0, n))
    q = np.array([3.0, -3.0, 0.1, -0.1, 0.2, 5.0])
    lo, hi = -np.ones(n), np.ones(n)
    x_opt = np.clip(-q / np.diag(P), lo, hi)
    w_opt = -(P @ x_opt + q) * (np.abs(x_opt) == 1)
    return n, P, q, lo, hi, x_opt, w_opt


def test_polish_rejects_a_wrong_active_set():
    """Given a wrong active set the KKT point is not the optimum: the polish reports it
    (row violation or multiplier sign) instead of returning it."""
    n, P, q, lo, hi, x_opt, w_opt = _diagonal_box_qp()
    pol = ActiveSetPolisher(np.zeros((0, n)), np.eye(n))
    out = pol(P, q, np.zeros(0), lo, hi, x_opt, w_opt)
    assert out is not None and np.allclose(out[0], x_opt, atol=1e-12)
    # a row left out of the active set: the KKT point violates it
    w_missing = w_opt.copy()
    w_missing[5] = 0.0
    missing = pol.active_sets(w_missing, lo, hi)
    assert pol(P, q, np.zeros(0), lo, hi, None, None, active=missing) is None
    assert "row violation" in pol.last_reason
    # an inactive row forced active at its upper bound: its multiplier has the wrong sign
    w_extra = w_opt.copy()
    w_extra[2] = 1.0
    up, dn = pol.active_sets(w_extra, lo, hi)
    assert pol(P, q, np.zeros(0), lo, hi, None, None, active=(up, dn)) is None
    assert "multiplier sign" in pol.last_reason
    # read from the multipliers, the same wrong set fails first; then the rows whose
    # multiplier exceeds their slack at x (row 2: 1 < its slack 1 - x_2) give the optimum
    out = pol(P, q, np.zeros(0), lo, hi, x_opt, w_extra)
    assert out is not None and np.allclose(out[0], x_opt, atol=1e-12)
    np.testing.assert_allclose(out[2], w_opt, atol=1e-12)


def test_active_set_steps_repair_both_wrong_guesses():
    """When the set read from the multipliers and the complementarity set are both wrong
    (an answer stopped short of its optimum: a row too many at its bound, or one missing),
    primal-dual active-set steps from the KKT point (wrong-signed rows out, violated rows
    in) reach the optimum, the clipped unconstrained minimizer of this diagonal QP."""
    n, P, q, lo, hi, x_opt, w_opt = _diagonal_box_qp()
    pol = ActiveSetPolisher(np.zeros((0, n)), np.eye(n))
    # row 2 at its bound with a multiplier above its slack: both guesses include it
    x_bad, w_bad = x_opt.copy(), w_opt.copy()
    x_bad[2], w_bad[2] = 1.0, 1.0
    assert pol.complementarity_sets(x_bad, w_bad, lo, hi)[0][2]
    # and row 5 missing from both (no multiplier, and x_5 inside its bounds)
    x_bad[5], w_bad[5] = 0.0, 0.0
    out = pol(P, q, np.zeros(0), lo, hi, x_bad, w_bad)
    assert out is not None, pol.last_reason
    np.testing.assert_allclose(out[0], x_opt, atol=1e-12)
    np.testing.assert_allclose(out[2], w_opt, atol=1e-12)


def test_complementarity_sets_recover_an_interior_point_answer():
    """An interior-point-like answer (every multiplier nonzero, w_i·s_i = μ on every row)
    defeats the relative threshold of ``active_sets`` but not the complementarity sets;
    the polished point equals the optimum computed independently (box-constrained QP with a
    diagonal Hessian: a clip)."""
    rng = np.random.default_rng(5)
    n = 8
    d = rng.uniform(1.0, 2.0, n)
    P, q = np.diag(d), rng.normal(scale=3.0, size=n)
    lo, hi = -np.ones(n), np.ones(n)
    x_opt = np.clip(-q / d, lo, hi)
    w_opt = -(d * x_opt + q)
    assert np.count_nonzero(np.abs(x_opt) == 1) >= 2  # some rows active
    # a central-path point with μ = 1e-8: active rows keep their multiplier and get a slack
    # of μ / |w|, inactive ones a multiplier of μ / slack
    mu = 1e-8
    x, w = x_opt.copy(), w_opt.copy()
    for i in range(n):
        if abs(x_opt[i]) == 1.0:
            x[i] -= np.sign(x_opt[i]) * mu / abs(w_opt[i])
        else:
            w[i] = mu / (1.0 - x_opt[i]) - mu / (x_opt[i] + 1.0)
    pol = ActiveSetPolisher(np.zeros((0, n)), np.eye(n))
    up, dn = pol.active_sets(w, lo, hi)
    assert np.count_nonzero(up | dn) == n  # the threshold sees every row active
    up_c, dn_c = pol.complementarity_sets(x, w, lo, hi)
    np.testing.assert_array_equal(up_c | dn_c, np.abs(x_opt) == 1.0)
    out = pol(P, q, np.zeros(0), lo, hi, x, w)
    assert out is not None, pol.last_reason
    np.testing.assert_allclose(out[0], x_opt, atol=1e-12)


def _exact_solve(K, rhs):
    """Gaussian elimination in rational arithmetic (an independent, exact reference)."""
    from fractions import Fraction

    n = len(rhs)
    M = [
        [Fraction(int(v)) for v in row] + [Fraction(int(r))] for row, r in zip(K, rhs, strict=True)
    ]
    for c in range(n):
        p = next(r for r in range(c, n) if M[r][c] != 0)
        M[c], M[p] = M[p], M[c]
        for r in range(n):
            if r != c and M[r][c] != 0:
                f = M[r][c] / M[c][c]
                M[r] = [a - f * b for a, b in zip(M[r], M[c], strict=True)]
    return np.array([float(M[r][n] / M[r][r]) for r in range(n)])


def test_refinement_stops_at_round_off(monkeypatch):
    """An ill-conditioned KKT system whose residual cannot reach 1e-14·|rhs| (large
    entries, large solution): the refinement stops once the residual stalls, after at most
    two steps, and the answer equals the exact rational solution to round-off."""
    import deepc_casadi.polish as polish

    calls = []
    getrs = polish.dgetrs
    monkeypatch.setattr(polish, "dgetrs", lambda *a, **k: calls.append(1) or getrs(*a, **k))
    # min ½xᵀPx + qᵀx  s.t.  A x = b with integer data (entries of P up to ~1e4, a solution
    # of ~150, cond(K) ~ 1.5e6: the residual stalls at 3-6x the refinement's 1e-14 target)
    rng = np.random.default_rng(0)
    G = rng.integers(-50, 50, size=(5, 5)).astype(float)
    P = G @ G.T
    A = rng.integers(-5, 5, size=(2, 5)).astype(float)
    q = rng.integers(-3, 3, size=5).astype(float)
    b = rng.integers(-3, 3, size=2).astype(float)
    K = np.block([[P, A.T], [A, np.zeros((2, 2))]])
    exact = _exact_solve(K, np.concatenate([-q, b]))
    pol = polish.ActiveSetPolisher(A, np.zeros((0, 5)))
    out = pol(P, q, b, np.zeros(0), np.zeros(0), np.zeros(5), np.zeros(0))
    assert out is not None, pol.last_reason
    np.testing.assert_allclose(out[0], exact[:5], rtol=1e-11)
    np.testing.assert_allclose(out[1], exact[5:], rtol=1e-11)
    assert len(calls) <= 3, f"{len(calls)} triangular solves: the refinement did not stop"


def test_row_violation_is_judged_against_the_rows_own_bound():
    # min ½(x0 - (0.03 + 1e-6))² + ½x1², x0 <= 0.03, x1 <= 1e4: with no row taken as active
    # the KKT point violates the small row by 1e-6, 3e-5 of its bound; one scale for all rows
    # (1 + 1e4) accepted it, which is how a λ_y row let the ℓ1 dual's λ_g rows through
    P = np.eye(2)
    q = np.array([-(0.03 + 1e-6), 0.0])
    lo, hi = np.full(2, -np.inf), np.array([0.03, 1e4])
    pol = ActiveSetPolisher(np.zeros((0, 2)), np.eye(2))
    none = (np.zeros(2, dtype=bool), np.zeros(2, dtype=bool))
    assert pol(P, q, np.zeros(0), lo, hi, None, None, active=none) is None
    assert "row violation" in pol.last_reason
    # the right active set (row 0 at its upper bound) verifies
    at_hi = (np.array([True, False]), np.zeros(2, dtype=bool))
    x, _, w = pol(P, q, np.zeros(0), lo, hi, None, None, active=at_hi)
    np.testing.assert_allclose(x, [0.03, 0.0], atol=1e-15)
    assert w[0] == pytest.approx(1e-6, rel=1e-6)


def test_active_set_steps_stop_when_asked():
    """``repair`` as a callable (the controller's time budget) is asked before every step:
    answering no ends the steps and the polish reports the answer unverified."""
    n, P, q, lo, hi, x_opt, w_opt = _diagonal_box_qp()
    x_bad, w_bad = x_opt.copy(), w_opt.copy()
    x_bad[2], w_bad[2], x_bad[5], w_bad[5] = 1.0, 1.0, 0.0, 0.0
    pol = ActiveSetPolisher(np.zeros((0, n)), np.eye(n))
    asked = []

    def budget():
        asked.append(1)
        return False

    assert pol(P, q, np.zeros(0), lo, hi, x_bad, w_bad, repair=budget) is None
    assert asked == [1] and "active-set steps" in pol.last_reason
    assert pol(P, q, np.zeros(0), lo, hi, x_bad, w_bad, repair=False) is None
    out = pol(P, q, np.zeros(0), lo, hi, x_bad, w_bad, repair=lambda: True)
    assert out is not None and np.allclose(out[0], x_opt, atol=1e-12)


def test_lower_row_violation_is_judged_against_the_rows_own_bound():
    # mirror of the upper-side test: min ½(x0 + 0.03 + 1e-6)² + ½x1², x0 >= -0.03,
    # x1 >= -1e4. With no row active the KKT point is 1e-6 below the small row's bound
    # (3e-5 of it); a lower bound measured against a wrong scale (that of the large row,
    # or any scale far above 1 + |bound|) lets it through
    P = np.eye(2)
    q = np.array([0.03 + 1e-6, 0.0])
    lo, hi = np.array([-0.03, -1e4]), np.full(2, np.inf)
    pol = ActiveSetPolisher(np.zeros((0, 2)), np.eye(2))
    none = (np.zeros(2, dtype=bool), np.zeros(2, dtype=bool))
    assert pol(P, q, np.zeros(0), lo, hi, None, None, active=none) is None
    assert "row violation" in pol.last_reason
    at_lo = (np.zeros(2, dtype=bool), np.array([True, False]))
    x, _, w = pol(P, q, np.zeros(0), lo, hi, None, None, active=at_lo)
    np.testing.assert_allclose(x, [-0.03, 0.0], atol=1e-15)
    assert w[0] == pytest.approx(-1e-6, rel=1e-6)  # lower side: negative multiplier


def test_active_set_steps_add_a_violated_upper_row():
    """The upper-side mirror of the repair test: row 2 too many (at its upper bound) and
    row 1 missing from both guesses; row 1's KKT value is then above its upper bound, so
    the steps must take it in at that bound (and only the upper set changes)."""
    n, P, q, lo, hi, x_opt, w_opt = _diagonal_box_qp()
    assert x_opt[1] == 1.0  # the clipped minimizer: row 1 active at its upper bound
    pol = ActiveSetPolisher(np.zeros((0, n)), np.eye(n))
    x_bad, w_bad = x_opt.copy(), w_opt.copy()
    x_bad[2], w_bad[2] = 1.0, 1.0
    x_bad[1], w_bad[1] = 0.0, 0.0
    out = pol(P, q, np.zeros(0), lo, hi, x_bad, w_bad)
    assert out is not None, pol.last_reason
    np.testing.assert_allclose(out[0], x_opt, atol=1e-12)
    np.testing.assert_allclose(out[2], w_opt, atol=1e-12)


def test_active_set_steps_take_up_to_three_steps():
    """A dense 4 x 4 box QP (seeded) where the guessed active set (rows 0 and 2 at their
    upper bound, both wrong) needs all three primal-dual steps: the polish must still
    reach the optimum that scipy's bounded least squares gives."""
    rng = np.random.default_rng(3)
    n = 4
    G = rng.normal(size=(n, n))
    P = G @ G.T + 0.5 * np.eye(n)
    q = 3.0 * rng.normal(size=n)
    lo, hi = -np.ones(n), np.ones(n)
    L = sla.cholesky(P, lower=True)
    ls = sla.solve_triangular(L, -q, lower=True)
    x_opt = lsq_linear(L.T, ls, bounds=(lo, hi), tol=1e-14, lsmr_tol=1e-14).x
    guess_up = np.array([True, False, True, False])
    assert not np.any(x_opt[guess_up] == 1.0)  # both rows of the guess are wrong
    # both guesses of the polish read this set: multiplier 1 on the rows, at their bound
    w = guess_up * 1.0
    x = np.where(guess_up, hi, 0.0)
    pol = ActiveSetPolisher(np.zeros((0, n)), np.eye(n))
    out = pol(P, q, np.zeros(0), lo, hi, x, w)
    assert out is not None, pol.last_reason
    np.testing.assert_allclose(out[0], x_opt, atol=1e-9)


@pytest.mark.parametrize("scale", [1.0, 1e3])
def test_singular_kkt_system_is_solved_to_round_off(scale):
    """A repeated equality row makes the KKT matrix singular, so the polish factors a
    regularized one; iterative refinement on the exact system must still give the exact
    solution, the projection of -q onto {x0 + x1 = 1, x2 - x3 = 1/2} (closed form), to
    round-off, also with the rows scaled by 1e3."""
    n = 4
    A = scale * np.array([[1.0, 1.0, 0, 0], [1.0, 1.0, 0, 0], [0, 0, 1.0, -1.0]])
    b = scale * np.array([1.0, 1.0, 0.5])
    q = np.array([0.3, -0.7, 0.2, 0.1])
    x = -q
    x = x + np.array([1, 1, 0, 0]) * (1.0 - x[0] - x[1]) / 2
    x = x + np.array([0, 0, 1, -1]) * (0.5 - x[2] + x[3]) / 2
    pol = ActiveSetPolisher(A, np.zeros((0, n)))
    out = pol(np.eye(n), q, b, np.zeros(0), np.zeros(0), np.zeros(n), np.zeros(0))
    assert out is not None, pol.last_reason
    np.testing.assert_allclose(out[0], x, rtol=0, atol=1e-14)


def test_unit_rows_put_active_variables_exactly_on_their_bounds():
    """Rows that bound one variable (``C = diag(c)``, the bounds ``±c``: the same box
    ``-1 <= x <= 1``) are declared as unit rows: the polished point is the clipped
    minimizer with the active variables exactly at -1 or +1 (both sides occur), and the
    multipliers are the box's divided by ``c`` (stationarity: ``Cᵀw = w_box``)."""
    n, P, q, lo, hi, x_opt, w_opt = _diagonal_box_qp()
    c = np.array([2.0, 0.5, 4.0, 1.0, 0.25, 3.0])
    rows = np.arange(n)
    pol = ActiveSetPolisher(np.zeros((0, n)), np.diag(c), unit_rows=(rows, rows, c))
    out = pol(P, q, np.zeros(0), -c, c, x_opt, w_opt / c)
    assert out is not None, pol.last_reason
    act = np.abs(x_opt) == 1.0
    assert set(x_opt[act]) == {-1.0, 1.0}
    np.testing.assert_array_equal(out[0][act], x_opt[act])
    np.testing.assert_allclose(out[0], x_opt, atol=1e-12)
    np.testing.assert_allclose(out[2], w_opt / c, atol=1e-12)


def test_unbounded_qp_with_a_small_slope_is_not_polished():
    """min ½x₀² + 1e-5·x₁ s.t. x₁ <= 1 is unbounded below (no KKT point). The regularized
    solve of the singular KKT system gives x₁ ≈ -1e6 with a stationarity residual of 1e-5,
    far above the polish's 1e-9 but small in absolute terms: it must not be returned."""
    P, q = np.diag([1.0, 0.0]), np.array([0.0, 1e-5])
    C, lo, hi = np.array([[0.0, 1.0]]), np.array([-np.inf]), np.array([1.0])
    pol = ActiveSetPolisher(np.zeros((0, 2)), C)
    none = (np.zeros(1, dtype=bool), np.zeros(1, dtype=bool))
    assert pol(P, q, np.zeros(0), lo, hi, None, None, active=none) is None
    assert "stationarity" in pol.last_reason


@pytest.mark.parametrize("eps", [1e-5, 1e-7])
def test_slightly_inconsistent_equalities_are_not_polished(eps):
    """x₀ = 1 and x₀ = 1 + eps cannot both hold: the regularized solve's compromise
    (x₀ ≈ 1 + eps/2) misses each equality by eps/2, far above the polish's 1e-9 relative
    tolerance, and must not be returned."""
    A, b = np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([1.0, 1.0 + eps])
    pol = ActiveSetPolisher(A, np.zeros((0, 2)))
    out = pol(np.eye(2), np.zeros(2), b, np.zeros(0), np.zeros(0), np.zeros(2), np.zeros(0))
    assert out is None
    assert "equality / active-row residual" in pol.last_reason


@pytest.mark.parametrize("side", [1.0, -1.0], ids=["upper", "lower"])
def test_a_slightly_wrong_multiplier_sign_is_refused(side):
    """min ½‖x - c‖², -1 <= x <= 1, with c₀ = ±3 (active, multiplier ±2) and c₁ = ±(1 - 1e-6)
    (inside its bound by 1e-6). Forcing row 1 active on that side gives it the multiplier
    ∓1e-6, of the wrong sign by 5e-7 of the largest one, far above the polish's 1e-9: the
    point is not the optimum (which has x₁ = c₁) and must be refused."""
    c = side * np.array([3.0, 1.0 - 1e-6])
    P, q = np.eye(2), -c
    lo, hi = -np.ones(2), np.ones(2)
    pol = ActiveSetPolisher(np.zeros((0, 2)), np.eye(2))
    both = np.array([True, True])
    active = (both, ~both) if side > 0 else (~both, both)
    assert pol(P, q, np.zeros(0), lo, hi, None, None, active=active) is None
    assert "multiplier sign" in pol.last_reason
    # the right set (row 0 only) gives the clipped minimizer
    right = np.array([True, False])
    active = (right, ~both) if side > 0 else (~both, right)
    x, _, w = pol(P, q, np.zeros(0), lo, hi, None, None, active=active)
    np.testing.assert_allclose(x, np.clip(c, lo, hi), atol=1e-15)
    np.testing.assert_allclose(w, [side * 2.0, 0.0], atol=1e-15)


def test_active_sets_follow_the_documented_threshold():
    """A row is active when its multiplier exceeds 1e-9 of the largest in magnitude, with
    the sign of its side (upper positive), and only when that side is finite."""
    w = np.array([1.0, 2e-9, -2e-9, 5e-10, -5e-10, 0.5, -0.5, 0.0])
    hi = np.array([1.0, 1.0, 1.0, 1.0, 1.0, np.inf, 1.0, 1.0])
    lo = np.array([-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -np.inf, -1.0])
    pol = ActiveSetPolisher(np.zeros((0, 1)), np.zeros((w.size, 1)))
    up, dn = pol.active_sets(w, lo, hi)
    np.testing.assert_array_equal(up, [1, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(dn, [0, 0, 1, 0, 0, 0, 0, 0])


def test_kkt_solve_of_a_singular_system_is_exact():
    """``kkt_solve`` (the sensitivities) on the repeated-equality QP of the test above: the
    derivative of the optimum with respect to ``q`` is minus the projector onto the null
    space of ``A`` (closed form ``I - A⁺A``), also through the regularized factorization."""
    n = 4
    A = np.array([[1.0, 1.0, 0, 0], [1.0, 1.0, 0, 0], [0, 0, 1.0, -1.0]])
    pol = ActiveSetPolisher(A, np.zeros((0, n)))
    rhs = np.vstack([-np.eye(n), np.zeros((3, n))])  # d(stationarity)/dq = I
    dx, _, dw = pol.kkt_solve(np.eye(n), np.zeros(0), np.zeros(0), np.zeros(0), rhs)
    assert dw.shape == (0, n)
    np.testing.assert_allclose(dx, -(np.eye(n) - np.linalg.pinv(A) @ A), rtol=0, atol=1e-14)


def test_degenerate_means_more_rows_than_variables():
    """``degenerate``: equality rows plus active rows above the number of variables (one
    equality and 3 variables: two active rows are not degenerate, three are, whichever
    side they are on)."""
    pol = ActiveSetPolisher(np.ones((1, 3)), np.eye(4, 3))
    t, f = True, False
    assert not pol.degenerate((np.array([t, t, f, f]), np.array([f, f, f, f])), 3)
    assert not pol.degenerate((np.array([t, f, f, f]), np.array([f, t, f, f])), 3)
    assert pol.degenerate((np.array([t, t, f, f]), np.array([f, f, t, f])), 3)
    assert pol.degenerate((np.array([f, f, f, f]), np.array([t, t, t, f])), 3)


def test_a_failed_polish_states_each_reason_once():
    """Two inconsistent equalities (x0 = 1 and x0 = 1 + 1e-5), no rows: neither guess
    verifies and no active-set step can be taken, so the reason names the residual of the
    first guess and that of the second, and no empty 'active-set steps' part (it used to
    repeat the whole reason after it)."""
    A = np.array([[1.0, 0.0], [1.0, 0.0]])
    b = np.array([1.0, 1.0 + 1e-5])
    pol = ActiveSetPolisher(A, np.zeros((0, 2)))
    out = pol(np.eye(2), np.zeros(2), b, np.zeros(0), np.zeros(0), np.zeros(2), np.zeros(0))
    assert out is None
    assert "active-set steps" not in pol.last_reason, pol.last_reason
    assert pol.last_reason.count("rows with multiplier > slack") <= 1, pol.last_reason


def test_eliminating_active_unit_rows_gives_the_full_kkt_solution():
    """Variables fixed by an active unit row (``x_j >= 0``, as the ℓ1 dual's bound
    multipliers) are eliminated from the KKT factorization: the point, the multipliers and
    the sensitivities' KKT solve equal those of the polisher without unit rows (one LU of the
    whole KKT matrix), on a QP with a singular Hessian and general rows."""
    rng = np.random.default_rng(5)
    n, n_gen = 10, 12
    P = _hessian(rng, n, 4, True)
    G = rng.normal(size=(n_gen, n))
    C = np.vstack([G, np.eye(n)])  # general rows, then x_j >= 0 for every j
    A = np.zeros((0, n))
    rows = np.arange(n_gen, n_gen + n)
    unit = (rows, np.arange(n), np.ones(n))
    # an active set with most unit rows at their bound, one general row up, one down
    up, dn = np.zeros(n_gen + n, bool), np.zeros(n_gen + n, bool)
    up[0], dn[1] = True, True
    dn[rows[:7]] = True
    whole = ActiveSetPolisher(A, C)
    reduced = ActiveSetPolisher(A, C, unit)
    assert reduced._eliminated(up, dn, n)[0].size == 7
    K, lu_whole = whole._factor((0, up.tobytes(), dn.tobytes()), P, up, dn)
    K2, lu_red = reduced._factor((0, up.tobytes(), dn.tobytes()), P, up, dn)
    np.testing.assert_array_equal(K, K2)
    rhs = rng.normal(size=(K.shape[0], 3))
    ref = sla.solve(K, rhs)
    np.testing.assert_allclose(lu_red.solve(rhs), ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(lu_red.solve(rhs[:, 0]), ref[:, 0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(lu_whole.solve(rhs), ref, rtol=1e-9, atol=1e-9)
