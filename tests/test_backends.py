"""The QP backends on QPs built here, against cvxpy (Clarabel) on the same problem."""

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp

import deepc_casadi.backends.daqp as daqp_backend


def _qp(seed: int, n: int = 40, n_eq: int = 4, n_in: int = 30, cond: float = 1e10):
    """A QP ``min ½zᵀPz + qᵀz, A z = b, l <= C z <= u`` with a definite but ill-conditioned
    ``P`` (eigenvalues from 1 down to ``1/cond``) and several active rows."""
    rng = np.random.default_rng(seed)
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    P = (V * np.logspace(0, -np.log10(cond), n)) @ V.T
    P = 0.5 * (P + P.T)
    A, C = rng.normal(size=(n_eq, n)), rng.normal(size=(n_in, n))
    return P, 10.0 * rng.normal(size=n), A, rng.normal(size=n_eq), C, -np.ones(n_in), np.ones(n_in)


def _cvxpy(P, q, A, b, C, l, u):
    z = cp.Variable(P.shape[0])
    eq, low, up = A @ z == b, C @ z >= l, C @ z <= u
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, cp.psd_wrap(P)) + q @ z), [eq, low, up])
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    assert prob.status == "optimal", prob.status
    # the backends' convention: Lagrangian ½zᵀPz + qᵀz + yᵀ(Az − b) + wᵀCz, w > 0 at u
    return z.value, prob.value, eq.dual_value, up.dual_value - low.dual_value


def _solve(backend, P, q, A, b, C, l, u):
    backend.setup(sp.csc_matrix(P), q, sp.csc_matrix(A), b, sp.csc_matrix(C), l, u)
    return backend.solve(sp.csc_matrix(P), False, q, b, l, u)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_daqp_definite_hessian_solved_in_factored_variables(seed):
    """A definite Hessian is factorized once and DAQP solves for Lᵀz with an identity
    Hessian: the answer and the multipliers are those of the QP as given."""
    P, q, A, b, C, l, u = _qp(seed)
    z_ref, J_ref, y_ref, w_ref = _cvxpy(P, q, A, b, C, l, u)
    assert np.sum(np.abs(w_ref) > 1e-6) >= 3  # rows really are active
    be = daqp_backend.DAQPBackend()
    res = _solve(be, P, q, A, b, C, l, u)
    assert res.ok, res.status
    assert be._factor is not None and be._settings["eps_prox"] == 0.0
    np.testing.assert_allclose(be._H, np.eye(P.shape[0]))  # what DAQP was given
    J = 0.5 * res.x @ P @ res.x + q @ res.x
    assert J == pytest.approx(J_ref, rel=1e-7)
    np.testing.assert_allclose(A @ res.x, b, atol=1e-8)
    assert np.all(C @ res.x <= u + 1e-8) and np.all(C @ res.x >= l - 1e-8)
    np.testing.assert_allclose(res.y, y_ref, atol=1e-5 * (1 + np.abs(y_ref).max()))
    np.testing.assert_allclose(res.w, w_ref, atol=1e-5 * (1 + np.abs(w_ref).max()))
    # stationarity in the original variables, independently of cvxpy
    grad = P @ res.x + q + A.T @ res.y + C.T @ res.w
    assert np.abs(grad).max() <= 1e-7 * (1 + np.abs(q).max())


def test_daqp_singular_hessian_keeps_proximal_iterations():
    """A Hessian with a zero block (as the ℓ1 dual's) is given to DAQP as it is, with the
    fixed proximal weight; a new Hessian of the same pattern is checked again."""
    P, q, A, b, C, l, u = _qp(3, cond=1e4)
    P[:5, :] = 0.0
    P[:, :5] = 0.0
    q[:5] = 0.1  # linear cost on the flat directions, bounded by the rows
    C = np.vstack([C, np.eye(P.shape[0])[:5]])
    l, u = np.concatenate([l, -np.ones(5)]), np.concatenate([u, np.ones(5)])
    _, J_ref, _, _ = _cvxpy(P, q, A, b, C, l, u)
    be = daqp_backend.DAQPBackend()
    res = _solve(be, P, q, A, b, C, l, u)
    assert res.ok, res.status
    assert be._factor is None and be._settings["eps_prox"] == daqp_backend.PROX_WEIGHT
    assert be._H is not None and np.array_equal(be._H, P)
    assert 0.5 * res.x @ P @ res.x + q @ res.x == pytest.approx(J_ref, rel=1e-6, abs=1e-9)
    # the same pattern with a definite Hessian: factorized from then on
    P2 = P + np.eye(P.shape[0])
    _, J2_ref, _, _ = _cvxpy(P2, q, A, b, C, l, u)
    res = be.solve(sp.csc_matrix(P2), True, q, b, l, u)
    assert res.ok and be._factor is not None and be._settings["eps_prox"] == 0.0
    assert 0.5 * res.x @ P2 @ res.x + q @ res.x == pytest.approx(J2_ref, rel=1e-7)


def test_daqp_given_proximal_weight_is_used_as_given(monkeypatch):
    """``eps_prox`` given by the user: DAQP gets that weight and the Hessian unchanged."""
    P, q, A, b, C, l, u = _qp(4, cond=1e3)
    seen = []
    solve = daqp_backend._daqp.solve

    def recording(H, *args, **kw):
        seen.append((np.array(H), kw["eps_prox"]))
        return solve(H, *args, **kw)

    monkeypatch.setattr(daqp_backend._daqp, "solve", recording)
    res = _solve(daqp_backend.DAQPBackend({"eps_prox": 1e-7}), P, q, A, b, C, l, u)
    assert res.ok, res.status
    ((H, eps),) = seen
    assert eps == 1e-7 and np.array_equal(H, P)
    _, J_ref, _, _ = _cvxpy(P, q, A, b, C, l, u)
    assert 0.5 * res.x @ P @ res.x + q @ res.x == pytest.approx(J_ref, rel=1e-7)


def test_cholesky_refuses_round_off_pivots():
    """A Hessian that is singular up to round-off is not factorized (its factor would be
    noise); a clearly definite one is, and its factor is the Cholesky factor."""
    rng = np.random.default_rng(5)
    G = rng.normal(size=(30, 10))
    singular = G @ G.T + 1e-18 * np.eye(30)  # rank 10, positive diagonal
    assert daqp_backend._cholesky(singular) is None
    definite = G @ G.T + 1e-6 * np.eye(30)
    L = daqp_backend._cholesky(definite)
    np.testing.assert_allclose(L @ L.T, definite, atol=1e-12 * np.abs(definite).max())
    assert np.allclose(L, np.tril(L))
    assert daqp_backend._cholesky(np.zeros((0, 0))) is None
    # blocks of very different scale (the spring: 2λ_y = 2e4 beside 2λ_g = 2e-10) are definite
    scaled = np.diag(np.concatenate([np.full(10, 2e4), np.full(20, 2e-11)]))
    scaled[:10, 10:20] = scaled[10:20, :10] = 1e-4 * np.eye(10)  # Schur: 2e-11 - 5e-13 > 0
    assert np.linalg.eigvalsh(scaled).min() > 1e-11
    L = daqp_backend._cholesky(scaled)
    assert L is not None
    np.testing.assert_allclose(L @ L.T, scaled, rtol=1e-12, atol=1e-24)


def test_osqp_unknown_option_names_it_and_the_accepted_ones():
    """An osqp ``solver_options`` typo gave OSQP's bare "Unrecognized settings"; proxqp and
    daqp name the solver and list what they accept, and osqp now does the same."""
    import ast

    import osqp

    from deepc_casadi.backends import make_backend
    from deepc_casadi.backends.osqp import OSQPBackend

    with pytest.raises(ValueError) as info:
        make_backend("osqp", {"eps_abss": 1e-8, "eps_abs": 1e-9})
    msg = str(info.value)
    head = "solver_options for solver='osqp': unknown option(s) ['eps_abss']; accepted: "
    assert msg.startswith(head)
    accepted = set(ast.literal_eval(msg[len(head) :]))
    # OSQP itself refuses the typo and takes every listed setting (but the screening switch)
    P, q, A, b, C, l, u = _qp(0, n=6, n_eq=1, n_in=4, cond=10)
    K = sp.csc_matrix(np.vstack([A, C]))
    lk, uk = np.concatenate([b, l]), np.concatenate([b, u])
    with pytest.raises(ValueError, match="Unrecognized settings"):
        osqp.OSQP().setup(sp.triu(P, format="csc"), q, K, lk, uk, eps_abss=1e-8)
    ref = osqp.OSQP()
    ref.setup(sp.triu(P, format="csc"), q, K, lk, uk, verbose=False)
    for name in sorted(accepted - {"screening", "solver_type", "cg_preconditioner"}):
        ref.update_settings(**{name: getattr(ref.settings, name)})  # raises if unknown
    assert {"eps_abs", "polishing", "time_limit", "rho", "solver_type"} <= accepted
    assert set(OSQPBackend.defaults) <= accepted


def test_osqp_verbose_option_is_taken():
    """``solver_options={"verbose": False}`` raised TypeError (the backend passed verbose
    itself as well); it now reaches OSQP, which solves the QP as cvxpy does."""
    from deepc_casadi.backends.osqp import OSQPBackend

    P, q, A, b, C, l, u = _qp(1, cond=1e3)
    res = _solve(OSQPBackend({"verbose": False}), P, q, A, b, C, l, u)
    z, _, _, _ = _cvxpy(P, q, A, b, C, l, u)
    assert res.ok
    np.testing.assert_allclose(res.x, z, atol=1e-6 * max(1.0, np.abs(z).max()))


# mutation pass 3 (backends, simulate, to_function, export, fileio): each test kills a
# mutant that the suite let through
def test_daqp_iteration_limit_is_a_failure():
    """Kills d02 (DAQP's "iteration limit" exit counted as success): its point is not the
    optimum, so the result must say ok=False."""
    P, q, A, b, C, l, u = _qp(0)
    _, J_ref, _, _ = _cvxpy(P, q, A, b, C, l, u)
    res = _solve(daqp_backend.DAQPBackend({"iter_limit": 2}), P, q, A, b, C, l, u)
    assert res.status == "iteration limit" and not res.ok
    assert 0.5 * res.x @ P @ res.x + q @ res.x != pytest.approx(J_ref, rel=1e-6)


def test_cholesky_judges_pivots_by_their_square():
    """Kills d08 (the pivot test on L_ii/H_ii instead of L_ii²/H_ii): a Hessian whose second
    pivot is one ulp of its diagonal (condition 1.6e16) is refused, not factorized."""
    H = np.array([[1.0, 1.0], [1.0, 1.0 + 2.0**-52]])
    ev = np.linalg.eigvalsh(H)
    assert ev.min() <= 2 * np.finfo(float).eps * ev.max()  # singular to working precision
    assert daqp_backend._cholesky(H) is None


def test_daqp_cycling_on_a_factored_hessian_is_retried(monkeypatch):
    """Kills d13 (the cycling retry skipped when eps_prox = 0, the factored path) and d15
    (the retry's iterations replacing the first solve's): a cycling exit is answered by a
    second solve with DAQP's automatic proximal weight, and both solves' iterations count."""
    P, q, A, b, C, l, u = _qp(1, cond=1e3)
    _, J_ref, _, _ = _cvxpy(P, q, A, b, C, l, u)
    calls, iters = [], []
    solve = daqp_backend._daqp.solve

    def cycling_once(H, *args, **kw):
        calls.append(kw["eps_prox"])
        x, fval, flag, info = solve(H, *args, **kw)
        iters.append(int(info["iterations"]))
        return (x, fval, -2, info) if len(calls) == 1 else (x, fval, flag, info)

    monkeypatch.setattr(daqp_backend._daqp, "solve", cycling_once)
    res = _solve(daqp_backend.DAQPBackend(), P, q, A, b, C, l, u)
    assert calls == [0.0, -1.0]
    assert res.ok and "after cycling" in res.status
    assert iters[0] > 0 and res.iterations == sum(iters)
    assert 0.5 * res.x @ P @ res.x + q @ res.x == pytest.approx(J_ref, rel=1e-7)


def test_proxqp_uses_a_changed_hessian():
    """Kills p05 (proxqp's update ignoring P_changed): after a new Hessian of the same pattern
    the answer is the new QP's optimum."""
    from deepc_casadi.backends.proxqp import ProxQPBackend

    P, q, A, b, C, l, u = _qp(6, cond=1e3)
    be = ProxQPBackend()
    assert _solve(be, P, q, A, b, C, l, u).ok
    P2 = P + 5.0 * np.eye(P.shape[0])
    z_ref, J_ref, _, _ = _cvxpy(P2, q, A, b, C, l, u)
    res = be.solve(sp.csc_matrix(P2), True, q, b, l, u)
    assert res.ok, res.status
    assert 0.5 * res.x @ P2 @ res.x + q @ res.x == pytest.approx(J_ref, rel=1e-7)
    np.testing.assert_allclose(res.x, z_ref, atol=1e-6 * (1 + np.abs(z_ref).max()))


def test_proxqp_iteration_limit_is_a_failure():
    """Kills p07 (any proxqp status but "primal infeasible" counted as success): a solve
    stopped by max_iter = 1 is not the optimum and must say ok=False."""
    from deepc_casadi.backends.proxqp import ProxQPBackend

    P, q, A, b, C, l, u = _qp(0)
    _, J_ref, _, _ = _cvxpy(P, q, A, b, C, l, u)
    res = _solve(ProxQPBackend({"max_iter": 1, "warm_start": False}), P, q, A, b, C, l, u)
    assert "MAX_ITER" in res.status and not res.ok
    assert 0.5 * res.x @ P @ res.x + q @ res.x != pytest.approx(J_ref, rel=1e-6)


def test_proxqp_setup_with_new_sizes_builds_a_new_solver():
    """Kills p08 (the solver object reused whatever the sizes): one backend set up for a
    second QP of other sizes solves that QP."""
    from deepc_casadi.backends.proxqp import ProxQPBackend

    be = ProxQPBackend()
    assert _solve(be, *_qp(1, n=30, n_eq=3, n_in=20, cond=1e3)).ok
    P, q, A, b, C, l, u = _qp(2, n=40, n_eq=4, n_in=30, cond=1e3)
    z_ref, _, _, _ = _cvxpy(P, q, A, b, C, l, u)
    res = _solve(be, P, q, A, b, C, l, u)
    assert res.ok, res.status
    np.testing.assert_allclose(res.x, z_ref, atol=1e-6 * (1 + np.abs(z_ref).max()))


def test_osqp_iteration_limit_is_a_failure():
    """Kills o03 (OSQP's "solved inaccurate" / "maximum iterations reached" counted as
    success): only OSQP's "solved" status is ok."""
    from deepc_casadi.backends.osqp import OSQPBackend

    P, q, A, b, C, l, u = _qp(0, cond=1e3)
    res = _solve(OSQPBackend({"max_iter": 5, "polishing": False}), P, q, A, b, C, l, u)
    assert "maximum iterations" in res.status.lower() and not res.ok


def test_osqp_multipliers_follow_the_library_convention():
    """Kills o04 (the sign of OSQP's row multipliers flipped): w > 0 at an active upper
    bound, w < 0 at an active lower one, as cvxpy's duals give them."""
    from deepc_casadi.backends.osqp import OSQPBackend

    P, q, A, b, C, l, u = _qp(0, cond=1e3)
    z_ref, _, y_ref, w_ref = _cvxpy(P, q, A, b, C, l, u)
    assert (w_ref > 1e-6).any() and (w_ref < -1e-6).any()  # both sides active
    res = _solve(OSQPBackend(), P, q, A, b, C, l, u)
    assert res.ok, res.status
    np.testing.assert_allclose(res.w, w_ref, atol=1e-6 * (1 + np.abs(w_ref).max()))
    np.testing.assert_allclose(res.y, y_ref, atol=1e-6 * (1 + np.abs(y_ref).max()))


def test_osqp_default_polishes_its_answer():
    """Kills o08 (OSQP's polishing off by default): the default answer is exact to ~1e-10
    (unpolished, OSQP's 1e-8 tolerances leave errors of ~3e-9 here)."""
    from deepc_casadi.backends.osqp import OSQPBackend

    P, q, A, b, C, l, u = _qp(0, cond=1e3)
    z_ref, _, _, _ = _cvxpy(P, q, A, b, C, l, u)
    res = _solve(OSQPBackend(), P, q, A, b, C, l, u)
    assert res.ok, res.status
    assert np.abs(res.x - z_ref).max() <= 5e-10


def test_qpsolvers_multipliers_follow_the_library_convention():
    """Kills g03 (the lower sides' multipliers mapped back with the wrong sign) and g04 (the
    equality multipliers' sign flipped) of the qpsolvers backend (Clarabel through qpsolvers
    against cvxpy's duals)."""
    from deepc_casadi.backends.generic import QpsolversBackend

    P, q, A, b, C, l, u = _qp(0, cond=1e3)
    z_ref, _, y_ref, w_ref = _cvxpy(P, q, A, b, C, l, u)
    assert (w_ref < -1e-6).any() and np.abs(y_ref).max() > 1e-3
    res = _solve(QpsolversBackend("clarabel"), P, q, A, b, C, l, u)
    assert res.ok, res.status
    np.testing.assert_allclose(res.x, z_ref, atol=1e-6 * (1 + np.abs(z_ref).max()))
    np.testing.assert_allclose(res.w, w_ref, atol=1e-5 * (1 + np.abs(w_ref).max()))
    np.testing.assert_allclose(res.y, y_ref, atol=1e-5 * (1 + np.abs(y_ref).max()))


def test_screening_fixes_nonnegative_variables_and_frees_the_wrong_ones():
    """``min ½xᵀPx - cᵀx, x >= 0`` (unit rows; P = I + a coupling of rank one) plus 40
    screenable rows ``|a_iᵀx| <= 100`` that never bind, for new targets c: every answer is
    the optimum (cvxpy, Clarabel); a solve from a previous solution fixes coordinates at 0
    (fewer variables than the QP has) and, where the coupling moves them, frees those whose
    multiplier has the wrong sign in another round."""
    import scipy.sparse as sp

    from deepc_casadi.backends.proxqp import ProxQPBackend
    from deepc_casadi.backends.screening import ScreenedBackend

    rng = np.random.default_rng(2)
    n, n_rows = 12, 40
    G = rng.normal(size=(n_rows, n))
    C = np.vstack([G, np.eye(n)])
    lo = np.concatenate([np.full(n_rows, -100.0), np.zeros(n)])
    hi = np.concatenate([np.full(n_rows, 100.0), np.full(n, np.inf)])
    v = np.ones(n) / np.sqrt(n)
    Pd = np.eye(n) + 20.0 * np.outer(v, v)
    P = sp.csc_matrix(Pd)
    none = sp.csc_matrix((0, n))
    seen = []

    def factory(rows, bounded=False):
        seen.append(bounded)
        return ProxQPBackend({})

    be = ScreenedBackend(factory, np.arange(n_rows), sizes=(16, 24, 32))
    be.setup(P, np.zeros(n), none, np.zeros(0), sp.csc_matrix(C), lo, hi)
    np.testing.assert_array_equal(be._vars, np.arange(n))
    rounds, fixed = [], []
    for k in range(8):
        c = rng.normal(size=n) + (2.0 if k % 2 else -0.5)
        res = be.solve(P, False, -c, np.zeros(0), lo, hi)
        assert res.ok, res.status
        x = cp.Variable(n)
        cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, Pd) - c @ x), [x >= 0]).solve(
            solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11
        )
        np.testing.assert_allclose(res.x, x.value, atol=1e-6)
        # stationarity with the fixed variables' multipliers filled in (lower side: <= 0)
        np.testing.assert_allclose(Pd @ res.x - c + C.T @ res.w, 0.0, atol=1e-7)
        assert np.all(res.w[n_rows:] <= 1e-9)
        if k:  # (the first solve: no previous solution, no free variable: a full one)
            assert "full" not in be.last_info, be.last_info
            rounds.append(be.last_info["rounds"])
            fixed.append(n - be.last_info["variables"])
    assert max(fixed) > 0 and max(rounds) >= 2, (fixed, rounds)
    assert len(seen) > 1 and all(seen[1:])  # (seen[0]: the full problem's backend)


def test_proxqp_runs_on_the_threads_asked_and_restores_the_setting():
    """The ``threads`` option: refused when not a positive integer; a solve leaves the
    calling thread's OpenMP setting as it was."""
    import scipy.sparse as sp

    from deepc_casadi.backends import proxqp as pqb

    for bad in (0, -1, 1.5, "one"):
        with pytest.raises((TypeError, ValueError), match="threads"):
            pqb.ProxQPBackend({"threads": bad})
    if not pqb._OMP:
        pytest.skip("no OpenMP runtime loaded")
    before = pqb._OMP[0].omp_get_max_threads()
    seen = []
    real = pqb._OmpThreads.__enter__

    def spy(self):
        out = real(self)
        seen.append(pqb._OMP[0].omp_get_max_threads())
        return out

    be = pqb.ProxQPBackend({"threads": 1})
    P = sp.identity(3, format="csc")
    C = sp.csc_matrix(np.eye(3))
    try:
        pqb._OmpThreads.__enter__ = spy
        be.setup(
            P,
            -np.ones(3),
            sp.csc_matrix((0, 3)),
            np.zeros(0),
            C,
            -np.ones(3) * 0.5,
            np.ones(3) * 0.5,
        )
        res = be.solve(P, False, -np.ones(3), np.zeros(0), -np.ones(3) * 0.5, np.ones(3) * 0.5)
    finally:
        pqb._OmpThreads.__enter__ = real
    assert res.ok
    np.testing.assert_allclose(res.x, 0.5, atol=1e-8)
    assert seen and set(seen) == {1}
    assert pqb._OMP[0].omp_get_max_threads() == before
