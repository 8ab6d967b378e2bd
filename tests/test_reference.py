"""Checks of the independent reference formulations (tests/reference.py) against closed forms.

These tests exercise only the reference itself (no ``deepc_casadi`` import): the DeePC
problem of DESIGN.md §4 solved by cvxpy/Clarabel (+ certified polish) must agree with

(a) the KKT system of the all-quadratic problem solved in numpy,
(b) the model-based MPC plan on noise-free data (Coulson et al. equivalence),
(c) its own bounds, and a local-optimality probe for the l1 problem,
(d) a hand-written block Hankel matrix.
"""

from __future__ import annotations

import numpy as np
import pytest

try:
    from reference import (
        block_hankel,
        evaluate_deepc,
        mpc_reference,
        observability_index,
        projection_matrix,
        random_data,
        random_system,
        reference_deepc,
        state_from_window,
        window_from_sim,
    )
except ImportError:  # collected as part of a ``tests`` package
    from tests.reference import (
        block_hankel,
        evaluate_deepc,
        mpc_reference,
        observability_index,
        projection_matrix,
        random_data,
        random_system,
        reference_deepc,
        state_from_window,
        window_from_sim,
    )

# every cvxpy/numpy warning (DPP, inaccurate solution, reshape order, ...) is a failure here
pytestmark = pytest.mark.filterwarnings("error")

n_, m_, p_ = 3, 2, 2
T_INI, N_H, T_DATA = 3, 8, 120


def _rel(a, b) -> float:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


@pytest.fixture(scope="module")
def system():
    rng = np.random.default_rng(12345)
    A, B, C, D = random_system(n_, m_, p_, rng)
    return A, B, C, D


@pytest.fixture(scope="module")
def clean(system):
    """Noise-free data and a fresh window with its true state."""
    rng = np.random.default_rng(7)
    A, B, C, D = system
    u, y = random_data(A, B, C, D, T_DATA, rng)
    u_ini, y_ini, x_t = window_from_sim(A, B, C, D, T_INI, rng)
    return u, y, u_ini, y_ini, x_t


@pytest.fixture(scope="module")
def noisy(system):
    rng = np.random.default_rng(8)
    A, B, C, D = system
    u, y = random_data(A, B, C, D, T_DATA, rng, noise_std=0.05)
    u_ini, y_ini, x_t = window_from_sim(A, B, C, D, T_INI, rng)
    y_ini = y_ini + 0.05 * rng.standard_normal(y_ini.shape)
    return u, y, u_ini, y_ini, x_t


# ---------------------------------------------------------------------------------------------
# (d) block Hankel
# ---------------------------------------------------------------------------------------------


def test_block_hankel_hand_example():
    w = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0]])
    H = block_hankel(w, 2)
    expected = np.array(
        [
            [1.0, 2.0, 3.0],
            [10.0, 20.0, 30.0],
            [2.0, 3.0, 4.0],
            [20.0, 30.0, 40.0],
        ]
    )
    assert H.shape == (4, 3)
    np.testing.assert_array_equal(H, expected)
    # one channel given as 1-D; depth T gives one column; depth 1 is w' itself
    np.testing.assert_array_equal(block_hankel([1.0, 2.0, 3.0], 2), [[1, 2], [2, 3]])
    np.testing.assert_array_equal(block_hankel(w, 4), w.reshape(-1, 1))
    np.testing.assert_array_equal(block_hankel(w, 1), w.T)
    with pytest.raises(ValueError):
        block_hankel(w, 5)


def test_block_hankel_columns_are_windows():
    rng = np.random.default_rng(0)
    w = rng.standard_normal((9, 3))
    L = 4
    H = block_hankel(w, L)
    assert H.shape == (L * 3, 9 - L + 1)
    for j in range(H.shape[1]):
        np.testing.assert_array_equal(H[:, j], w[j : j + L].reshape(-1))


# ---------------------------------------------------------------------------------------------
# data generators and the model-based helpers
# ---------------------------------------------------------------------------------------------


def test_random_system_and_data(system):
    A, B, C, D = system
    rho = np.max(np.abs(np.linalg.eigvals(A)))
    assert 0.5 <= rho <= 0.95 + 1e-12
    ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n_)])
    obsv = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n_)])
    assert np.linalg.matrix_rank(ctrb) == n_
    assert np.linalg.matrix_rank(obsv) == n_
    np.testing.assert_array_equal(D, np.zeros((p_, m_)))
    rng = np.random.default_rng(1)
    x0 = rng.standard_normal(n_)
    u, y = random_data(A, B, C, D, 30, np.random.default_rng(2), x0=x0)
    assert u.shape == (30, m_) and y.shape == (30, p_)
    x = x0.copy()
    for t in range(30):
        np.testing.assert_allclose(y[t], C @ x + D @ u[t], rtol=0, atol=1e-12)
        x = A @ x + B @ u[t]


def test_state_from_window_recovers_true_state(system, clean):
    A, B, C, D = system
    *_, u_ini, y_ini, x_t = clean
    assert observability_index(A, C) <= T_INI
    np.testing.assert_allclose(state_from_window(A, B, C, D, u_ini, y_ini), x_t, atol=1e-9)


def test_state_from_window_needs_observability_index():
    rng = np.random.default_rng(3)
    A, B, C, D = random_system(4, 1, 1, rng)  # observability index 4
    u_ini, y_ini, _ = window_from_sim(A, B, C, D, 2, rng)
    with pytest.raises(ValueError, match="observability"):
        state_from_window(A, B, C, D, u_ini, y_ini)


def test_mpc_unconstrained_matches_normal_equations(system):
    A, B, C, D = system
    rng = np.random.default_rng(4)
    x0 = rng.standard_normal(n_)
    Q = np.diag([3.0, 0.5])
    R = np.array([[1.0, 0.2], [0.2, 2.0]])
    r = rng.standard_normal((N_H, p_))
    res = mpc_reference(A, B, C, D, x0, N_H, r, Q, R, u_ref=[0.1, -0.2])

    # brute-force prediction by simulation of the unit responses
    def simulate(u):
        x = x0.copy()
        ys = []
        for k in range(N_H):
            ys.append(C @ x + D @ u[k])
            x = A @ x + B @ u[k]
        return np.array(ys)

    free = simulate(np.zeros((N_H, m_))).reshape(-1)
    Gam = np.zeros((N_H * p_, N_H * m_))
    for j in range(N_H * m_):
        e = np.zeros(N_H * m_)
        e[j] = 1.0
        Gam[:, j] = simulate(e.reshape(N_H, m_)).reshape(-1) - free
    Qb = np.kron(np.eye(N_H), Q)
    Rb = np.kron(np.eye(N_H), R)
    ur = np.tile([0.1, -0.2], N_H)
    u = np.linalg.solve(Gam.T @ Qb @ Gam + Rb, Gam.T @ Qb @ (r.reshape(-1) - free) + Rb @ ur)
    assert _rel(res["u"].reshape(-1), u) < 1e-10
    y = free + Gam @ u
    J = (y - r.reshape(-1)) @ Qb @ (y - r.reshape(-1)) + (u - ur) @ Rb @ (u - ur)
    assert res["cost"] == pytest.approx(J, rel=1e-10)


# ---------------------------------------------------------------------------------------------
# (a) all-quadratic DeePC = KKT system in numpy
# ---------------------------------------------------------------------------------------------


def _kkt_deepc(u, y, u_ini, y_ini, r, ur, Q, R, lam_g, lam_y, W):
    """min g'Hg - 2f'g + c s.t. Up g = u_ini, with sigma = Yp g - y_ini eliminated.

    ``W`` is the (PSD) matrix of the g regulariser: I for "l2", I - Pi for "projection".
    Block Hankel written here with slicing, independently of reference.block_hankel.
    """
    L = T_INI + N_H
    Nc = u.shape[0] - L + 1
    Hu = np.column_stack([u[j : j + L].reshape(-1) for j in range(Nc)])
    Hy = np.column_stack([y[j : j + L].reshape(-1) for j in range(Nc)])
    Up, Uf = Hu[: m_ * T_INI], Hu[m_ * T_INI :]
    Yp, Yf = Hy[: p_ * T_INI], Hy[p_ * T_INI :]
    Qb = np.kron(np.eye(N_H), Q)
    Rb = np.kron(np.eye(N_H), R)
    rv, urv, ui, yi = r.reshape(-1), ur.reshape(-1), u_ini.reshape(-1), y_ini.reshape(-1)
    H = Yf.T @ Qb @ Yf + Uf.T @ Rb @ Uf + lam_g * W + lam_y * Yp.T @ Yp
    f = Yf.T @ Qb @ rv + Uf.T @ Rb @ urv + lam_y * Yp.T @ yi
    c = rv @ Qb @ rv + urv @ Rb @ urv + lam_y * yi @ yi
    k = Up.shape[0]
    K = np.block([[2 * H, Up.T], [Up, np.zeros((k, k))]])
    sol = np.linalg.solve(K, np.concatenate([2 * f, ui]))
    g = sol[:Nc]
    J = g @ H @ g - 2 * f @ g + c
    return {
        "g": g,
        "cost": J,
        "u": (Uf @ g).reshape(N_H, m_),
        "y": (Yf @ g).reshape(N_H, p_),
        "sigma_y": (Yp @ g - yi).reshape(T_INI, p_),
        "Phi": np.vstack([Up, Yp, Uf]),
    }


@pytest.mark.parametrize("polish", [True, False])
@pytest.mark.parametrize("data", ["clean", "noisy"])
def test_l2_l2_matches_kkt(request, data, polish):
    u, y, u_ini, y_ini, _ = request.getfixturevalue(data)
    Q = np.array([[50.0, 5.0], [5.0, 20.0]])
    R = np.diag([1.0, 0.3])
    rng = np.random.default_rng(5)
    r = rng.standard_normal((N_H, p_))
    ur = np.array([0.2, -0.1])
    lam_g, lam_y = 0.7, 300.0
    ref = reference_deepc(
        u, y, T_INI, N_H, u_ini, y_ini, r, Q=Q, R=R, lambda_g=lam_g, lambda_y=lam_y,
        reg_g="l2", reg_y="l2", u_ref=ur, polish=polish,
    )  # fmt: skip
    Nc = T_DATA - T_INI - N_H + 1
    kkt = _kkt_deepc(u, y, u_ini, y_ini, r, np.tile(ur, (N_H, 1)), Q, R, lam_g, lam_y, np.eye(Nc))
    assert ref["status"] == "optimal"
    assert ref["cost"] == pytest.approx(kkt["cost"], rel=1e-7)
    assert _rel(ref["u"], kkt["u"]) < 1e-7
    assert _rel(ref["y"], kkt["y"]) < 1e-7
    assert _rel(ref["sigma_y"], kkt["sigma_y"]) < 1e-7
    assert _rel(ref["g"], kkt["g"]) < 1e-6
    assert ref["u"].shape == (N_H, m_) and ref["y"].shape == (N_H, p_)
    assert ref["sigma_y"].shape == (T_INI, p_)


def test_projection_l2_matches_kkt(noisy):
    u, y, u_ini, y_ini, _ = noisy
    r = np.array([1.0, -0.5])  # (p,) reference, broadcast over the horizon
    lam_g, lam_y = 2.0, 1e3
    Nc = T_DATA - T_INI - N_H + 1
    kkt0 = _kkt_deepc(u, y, u_ini, y_ini, np.tile(r, (N_H, 1)), np.zeros((N_H, m_)),
                      100.0 * np.eye(p_), np.eye(m_), 0.0, lam_y, np.zeros((Nc, Nc)))  # fmt: skip
    Phi = kkt0["Phi"]
    W = np.eye(Nc) - np.linalg.pinv(Phi) @ Phi  # numpy's own pinv
    kkt = _kkt_deepc(u, y, u_ini, y_ini, np.tile(r, (N_H, 1)), np.zeros((N_H, m_)),
                     100.0 * np.eye(p_), np.eye(m_), lam_g, lam_y, W)  # fmt: skip
    Pi, rank = projection_matrix(Phi)
    assert rank == Phi.shape[0]
    np.testing.assert_allclose(Pi, np.linalg.pinv(Phi) @ Phi, atol=1e-10)
    ref = reference_deepc(
        u, y, T_INI, N_H, u_ini, y_ini, r, lambda_g=lam_g, lambda_y=lam_y,
        reg_g="projection", reg_y="l2",
    )  # fmt: skip
    assert ref["cost"] == pytest.approx(kkt["cost"], rel=1e-7)
    assert _rel(ref["u"], kkt["u"]) < 1e-7
    assert _rel(ref["y"], kkt["y"]) < 1e-7


# ---------------------------------------------------------------------------------------------
# (b) Coulson equivalence: noise-free data, lambda_g -> 0, no bounds: DeePC plan = MPC plan
# ---------------------------------------------------------------------------------------------


def test_coulson_equivalence(system, clean):
    A, B, C, D = system
    u, y, u_ini, y_ini, x_t = clean
    r = np.array([1.0, -0.5])
    x_hat = state_from_window(A, B, C, D, u_ini, y_ini)
    mpc = mpc_reference(A, B, C, D, x_hat, N_H, r, 100.0, 1.0)
    ref = reference_deepc(
        u, y, T_INI, N_H, u_ini, y_ini, r, Q=100.0, R=1.0, lambda_g=1e-8, lambda_y=1e8,
        reg_g="l2", reg_y="l2",
    )  # fmt: skip
    assert _rel(ref["u"], mpc["u"]) < 1e-5
    assert _rel(ref["y"], mpc["y"]) < 1e-5
    assert ref["cost"] == pytest.approx(mpc["cost"], rel=1e-5)
    assert np.max(np.abs(ref["sigma_y"])) < 1e-4  # O(gradient / lambda_y)
    np.testing.assert_allclose(x_hat, x_t, atol=1e-9)


@pytest.mark.slow
def test_coulson_equivalence_with_input_bounds(system, clean):
    A, B, C, D = system
    u, y, u_ini, y_ini, x_t = clean
    r = np.array([3.0, -2.0])
    free = mpc_reference(A, B, C, D, x_t, N_H, r, 100.0, 1.0)
    u_max = 0.5 * float(np.max(np.abs(free["u"])))
    mpc = mpc_reference(A, B, C, D, x_t, N_H, r, 100.0, 1.0, u_min=-u_max, u_max=u_max)
    assert np.max(np.abs(mpc["u"])) == pytest.approx(u_max, rel=1e-9)  # bounds active
    assert mpc["certified"]
    ref = reference_deepc(
        u, y, T_INI, N_H, u_ini, y_ini, r, lambda_g=1e-8, lambda_y=1e8, reg_g="l2",
        reg_y="l2", u_min=-u_max, u_max=u_max,
    )  # fmt: skip
    assert _rel(ref["u"], mpc["u"]) < 1e-5
    assert _rel(ref["y"], mpc["y"]) < 1e-5
    assert ref["cost"] == pytest.approx(mpc["cost"], rel=1e-5)


# ---------------------------------------------------------------------------------------------
# (c) bounds; the l1 problem; the cost definition
# ---------------------------------------------------------------------------------------------


def _cost_from_solution(ref, r, ur, Q, R, lam_g, lam_y, reg_g, reg_y):
    """J of §4 from the returned plan (vectorised, independent of reference.deepc_cost)."""
    ey = (ref["y"] - r).reshape(-1)
    eu = (ref["u"] - ur).reshape(-1)
    J = ey @ np.kron(np.eye(N_H), Q) @ ey + eu @ np.kron(np.eye(N_H), R) @ eu
    g, s = ref["g"], ref["sigma_y"].reshape(-1)
    J += lam_g * (np.abs(g).sum() if reg_g == "l1" else g @ g)
    J += lam_y * (np.abs(s).sum() if reg_y == "l1" else s @ s)
    return J


@pytest.mark.slow
def test_bounds_respected_l1(noisy):
    u, y, u_ini, y_ini, _ = noisy
    r = np.array([4.0, -3.0])
    free = reference_deepc(u, y, T_INI, N_H, u_ini, y_ini, r)
    # bounds that the unconstrained (default l1/l1) plan violates: scalar lower input bound,
    # per-channel upper input bound, one-sided per-channel output bounds (+-inf = none)
    fu, fy = free["u"], free["y"]
    u_lo = -0.5 * float(np.max(np.abs(fu)))
    u_hi = 0.6 * np.max(fu, axis=0)
    y_hi0 = 0.8 * float(np.max(fy[:, 0]))
    y_lo1 = 0.8 * float(np.min(fy[:, 1]))
    assert np.min(fu) < u_lo and np.all(u_hi > 0) and np.any(fu > u_hi)
    assert np.max(fy[:, 0]) > y_hi0 > 0 and np.min(fy[:, 1]) < y_lo1 < 0
    bounds = dict(u_min=u_lo, u_max=u_hi, y_min=[-np.inf, y_lo1], y_max=[y_hi0, np.inf])
    ref = reference_deepc(u, y, T_INI, N_H, u_ini, y_ini, r, **bounds)
    assert ref["status"] == "optimal"
    tol = 1e-8
    assert np.all(ref["u"] >= u_lo - tol)
    assert np.all(ref["u"] <= u_hi + tol)
    assert np.all(ref["y"][:, 1] >= y_lo1 - tol)
    assert np.all(ref["y"][:, 0] <= y_hi0 + tol)
    # some bound is active
    gaps = np.concatenate(
        [(ref["u"] - u_lo).ravel(), (u_hi - ref["u"]).ravel()]
        + [ref["y"][:, 1] - y_lo1, y_hi0 - ref["y"][:, 0]]
    )
    assert np.min(gaps) < 1e-7
    assert ref["cost"] >= free["cost"] - 1e-9 * abs(free["cost"])
    Q, R = 100.0 * np.eye(p_), np.eye(m_)
    J = _cost_from_solution(ref, r, 0.0, Q, R, 0.03, 1e4, "l1", "l1")
    assert ref["cost"] == pytest.approx(J, rel=1e-10)
    ev = evaluate_deepc(u, y, T_INI, N_H, u_ini, y_ini, r, ref["g"], ref["sigma_y"])
    assert ev["cost"] == pytest.approx(ref["cost"], rel=1e-12)
    assert np.max(np.abs(ev["eq_u"])) < 1e-9 and np.max(np.abs(ev["eq_y"])) < 1e-9
    np.testing.assert_allclose(ev["u"], ref["u"], atol=1e-12)


def test_mpc_bounds_respected(system):
    A, B, C, D = system
    x0 = np.array([2.0, -1.0, 0.5])
    r = np.array([3.0, -2.0])
    res = mpc_reference(A, B, C, D, x0, N_H, r, 100.0, 1.0, u_min=-0.3, u_max=[0.3, 0.2])
    assert np.all(res["u"] >= -0.3 - 1e-9)
    assert np.all(res["u"] <= np.array([0.3, 0.2]) + 1e-9)
    assert np.min(np.abs(np.abs(res["u"]) - np.array([0.3, 0.2]))) < 1e-9


@pytest.mark.parametrize("reg_g", ["l1", "projection"])
def test_l1_solution_constraints_and_local_optimality(noisy, reg_g):
    """Feasibility and a random-perturbation probe of optimality (the problem is convex)."""
    u, y, u_ini, y_ini, _ = noisy
    r = np.array([1.0, -0.5])
    ref = reference_deepc(u, y, T_INI, N_H, u_ini, y_ini, r, reg_g=reg_g)
    L = T_INI + N_H
    Nc = T_DATA - L + 1
    Hu = np.column_stack([u[j : j + L].reshape(-1) for j in range(Nc)])
    Hy = np.column_stack([y[j : j + L].reshape(-1) for j in range(Nc)])
    Up, Uf = Hu[: m_ * T_INI], Hu[m_ * T_INI :]
    Yp, Yf = Hy[: p_ * T_INI], Hy[p_ * T_INI :]
    g, s = ref["g"], ref["sigma_y"].reshape(-1)
    np.testing.assert_allclose(Up @ g, u_ini.reshape(-1), atol=1e-9)
    np.testing.assert_allclose(Yp @ g, y_ini.reshape(-1) + s, atol=1e-9)
    np.testing.assert_allclose(Uf @ g, ref["u"].reshape(-1), atol=1e-12)
    np.testing.assert_allclose(Yf @ g, ref["y"].reshape(-1), atol=1e-12)
    W = np.eye(Nc) - np.linalg.pinv(np.vstack([Up, Yp, Uf])) @ np.vstack([Up, Yp, Uf])
    rv = np.tile(r, N_H)

    def J(gg):
        ss = Yp @ gg - y_ini.reshape(-1)
        reg = np.abs(gg).sum() if reg_g == "l1" else gg @ W @ gg
        ey = Yf @ gg - rv
        return 100.0 * ey @ ey + (Uf @ gg) @ (Uf @ gg) + 0.03 * reg + 1e4 * np.abs(ss).sum()

    J0 = J(g)
    # (sigma recomputed from g here: its 1e-12 constraint residual is weighted by lambda_y)
    assert J0 == pytest.approx(ref["cost"], rel=1e-8)
    # feasible directions: null space of Up (sigma follows Yp g)
    _, sv, Vt = np.linalg.svd(Up)
    Nup = Vt[np.sum(sv > 1e-10 * sv[0]) :].T
    rng = np.random.default_rng(6)
    worst = np.inf
    for _ in range(300):
        d = Nup @ rng.standard_normal(Nup.shape[1])
        d /= np.linalg.norm(d)
        for t in (1e-2, 1e-4, 1e-6):
            worst = min(worst, J(g + t * d) - J0)
    assert worst >= -1e-9 * max(1.0, abs(J0))


def test_input_validation(noisy):
    u, y, u_ini, y_ini, _ = noisy
    r = np.zeros(p_)
    with pytest.raises(ValueError):
        reference_deepc(u, y, T_INI, N_H, u_ini, y_ini, r, reg_g="l3")
    with pytest.raises(ValueError):
        reference_deepc(u, y, T_INI, N_H, u_ini, y_ini, np.zeros(p_ + 1))
    with pytest.raises(ValueError):
        reference_deepc(u, y, T_INI, N_H, u_ini, y_ini, r, u_min=1.0, u_max=-1.0)
    with pytest.raises(ValueError):
        reference_deepc(u, y, T_INI, N_H, u_ini, y_ini, r, Q=-np.eye(p_))
