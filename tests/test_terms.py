"""The general problem's terms (issue 21), each against an independent cvxpy formulation
written here in ``g`` itself (Clarabel, tight tolerances), or a closed form.

The cvxpy problem is written from the definitions (docs/problem.md), with the Hankel blocks of
``tests/reference.py``: nothing of the library's QP forms is used.
"""

from __future__ import annotations

import casadi as ca
import cvxpy as cp
import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.forms import FullPrimal, L1Dual, L1DualTerms, ReducedPrimal
from tests.reference import block_hankel, random_data, random_system

T_INI, N = 3, 6
CLARABEL = dict(tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11, max_iter=500)


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(7)
    A, B, C, D = random_system(3, 1, 1, rng)
    u, y = random_data(A, B, C, D, 70, rng, noise_std=1e-3)
    ui, yi = u[-T_INI:], y[-T_INI:]
    return u, y, ui, yi


def cvx_reference(u, y, ui, yi, r, *, lam_g, lam_y, reg_g, reg_y, **t):
    """The general DeePC problem in g, written term by term as in docs/problem.md."""
    m, p = u.shape[1], y.shape[1]
    L = T_INI + N
    Hu, Hy = block_hankel(u, L), block_hankel(y, L)
    Up, Uf, Yp, Yf = Hu[: m * T_INI], Hu[m * T_INI :], Hy[: p * T_INI], Hy[p * T_INI :]
    g = cp.Variable(Hu.shape[1])
    uu, yy = Uf @ g, Yf @ g  # time-major
    Q, R = t.get("Q", 100.0), t.get("R", 1.0)
    r_vec = np.tile(r, N)
    u_ref = np.zeros(m * N)
    J = Q * cp.sum_squares(yy - r_vec) + R * cp.sum_squares(uu - u_ref)
    cons = []
    Phi = np.vstack([Up, Yp, Uf])
    _, sv, Vt = np.linalg.svd(Phi)
    Nb = Vt[int(np.sum(sv > 1e-10 * sv[0] * max(Phi.shape))) :].T  # null(Φ): (I - Π)g = Nb Nbᵀg
    if reg_g == "projection":
        J += lam_g * cp.sum_squares(Nb.T @ g)
    else:
        J += lam_g * (cp.norm1(g) if reg_g == "l1" else cp.sum_squares(g))
    if lam_y is None:
        cons.append(Yp @ g == yi.ravel())
    else:
        sy = Yp @ g - yi.ravel()
        J += lam_y * (cp.norm1(sy) if reg_y == "l1" else cp.sum_squares(sy))
    if t.get("lambda_u") is None:
        cons.append(Up @ g == ui.ravel())
    else:
        su = Up @ g - ui.ravel()
        J += t["lambda_u"] * (cp.norm1(su) if t.get("reg_u", "l1") == "l1" else cp.sum_squares(su))
    prev = np.concatenate([ui[-1], np.zeros(m * (N - 1))])
    du = uu - cp.hstack([np.zeros(m), uu[:-m]]) - prev
    if t.get("R_delta"):
        J += t["R_delta"] * cp.sum_squares(du)
    if t.get("du_max") is not None:
        cons += [du <= t["du_max"], du >= t["du_min"]]
    for lo_k, hi_k, v, c in (("u_min", "u_max", uu, m), ("y_min", "y_max", yy, p)):
        lo, hi = t.get(lo_k), t.get(hi_k)
        soft = v is yy and t.get("y_bounds") == "soft"
        if soft:
            s = cp.Variable(N * p, nonneg=True)
            J += t.get("lambda_s", 1e4) * cp.sum(s)
        else:
            s = 0
        if lo is not None:
            cons.append(v + s >= np.broadcast_to(np.asarray(lo, float), (N, c)).ravel())
        if hi is not None:
            cons.append(v - s <= np.broadcast_to(np.asarray(hi, float), (N, c)).ravel())
    if t.get("lambda_proj"):
        J += t["lambda_proj"] * cp.sum_squares(Nb.T @ g)
    k = t.get("terminal_steps", 0)
    if k:
        cons += [yy[(N - k) * p :] == r_vec[(N - k) * p :], uu[(N - k) * m :] == 0]
    if "cvx_extra" in t:
        J_e, cons_e = t["cvx_extra"](cp.reshape(uu, (N, m), order="C"), yy, g)
        J += J_e
        cons += cons_e
    prob = cp.Problem(cp.Minimize(J), cons)
    prob.solve(solver="CLARABEL", **CLARABEL)
    if prob.status != "optimal":  # Clarabel stalls on some ℓ1 problems: an active-set QP
        prob.solve(solver="DAQP", primal_tol=1e-12, dual_tol=1e-12)
    assert prob.status == "optimal", prob.status
    return prob.value, np.asarray(uu.value).reshape(N, m)


CASES = {
    "R_delta": dict(R_delta=5.0),
    "rate_limits": dict(du_min=-0.05, du_max=0.05),
    "soft_bounds": dict(y_bounds="soft", y_max=0.3, y_min=-0.3, lambda_s=20.0),
    "terminal": dict(terminal_steps=2),
    "hard_window": dict(lambda_y=None),
    "lambda_proj": dict(lambda_proj=10.0),
    "u_slack_l2": dict(lambda_u=50.0, reg_u="l2"),
    "u_slack_l1": dict(lambda_u=50.0, reg_u="l1"),
    "combined": dict(R_delta=1.0, du_min=-0.4, du_max=0.4, u_min=-2.0, u_max=2.0, terminal_steps=1),
}


def _solve_both(data, reg_g, reg_y, case, solver="proxqp"):
    u, y, ui, yi = data
    t = dict(CASES[case])
    lam_y = t.pop("lambda_y", 1e3)
    r = np.array([0.4])
    ctrl = DeePC(
        u, y, T_ini=T_INI, horizon=N, lambda_g=1e-2, lambda_y=lam_y, reg_g=reg_g,
        reg_y=reg_y, codegen=False, solver=solver, **t,
    )  # fmt: skip
    sol = ctrl.solve(ui, yi, r)
    ref_cost, ref_u = cvx_reference(
        u, y, ui, yi, r, lam_g=1e-2, lam_y=lam_y, reg_g=reg_g, reg_y=reg_y, **t
    )
    return ctrl, sol, ref_cost, ref_u


REGS = [("l2", "l1"), ("l2", "l2"), ("l1", "l1"), ("l1", "l2"), ("projection", "l1")]


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("reg_g,reg_y", REGS)
def test_each_term_matches_an_independent_formulation(data, case, reg_g, reg_y):
    ctrl, sol, ref_cost, ref_u = _solve_both(data, reg_g, reg_y, case)
    assert sol.solved, sol.status
    if reg_g != "l1":
        assert isinstance(ctrl.form, ReducedPrimal)
    else:  # every term on the dual with the plan terms (lambda_proj as a factor on g)
        assert isinstance(ctrl.form, L1DualTerms)
    assert sol.cost == pytest.approx(ref_cost, rel=1e-6)
    if reg_g == "l2":  # strictly convex in the plan: unique
        np.testing.assert_allclose(sol.u, ref_u, atol=1e-5 * max(1.0, np.abs(ref_u).max()))


@pytest.mark.parametrize("reg_g", ["l2", "l1"])
def test_a_general_controller_copies_and_pickles(data, reg_g):
    import copy
    import pickle

    u, y, ui, yi = data
    ctrl = DeePC(
        u, y, T_ini=T_INI, horizon=N, reg_g=reg_g, codegen=False, R_delta=1.0, lambda_y=None,
        du_min=-0.5, du_max=0.5, per_call_bounds=True,
    )  # fmt: skip
    r = np.array([0.4])
    want = ctrl.solve(ui, yi, r, u_max=[1.0])
    for other in (copy.deepcopy(ctrl), pickle.loads(pickle.dumps(ctrl))):
        got = other.solve(ui, yi, r, u_max=[1.0])
        assert got.solved and got.cost == pytest.approx(want.cost, rel=1e-9)
        assert other.spec.general_terms() == ctrl.spec.general_terms()


@pytest.mark.parametrize("solver", ["osqp", "daqp"])
def test_the_terms_on_other_solvers(data, solver):
    for reg_g in ("l2", "l1"):
        _, sol, ref_cost, _ = _solve_both(data, reg_g, "l2", "combined", solver)
        assert sol.solved, sol.status
        assert sol.cost == pytest.approx(ref_cost, rel=1e-6)


def test_the_constraints_hold_in_the_plan(data):
    u, y, ui, yi = data
    ctrl = DeePC(
        u, y, T_ini=T_INI, horizon=N, lambda_g=1e-2, reg_g="l2", codegen=False,
        du_min=-0.5, du_max=0.5, terminal_steps=2,
    )  # fmt: skip
    r = np.array([0.4])
    sol = ctrl.solve(ui, yi, r)
    assert sol.solved
    du = np.diff(np.vstack([ui[-1:], sol.u]), axis=0)
    assert np.all(np.abs(du) <= 0.5 + 1e-8) and np.abs(du).max() > 0.49  # a limit is active
    np.testing.assert_allclose(sol.y[-2:], 0.4, atol=1e-7)
    np.testing.assert_allclose(sol.u[-2:], 0.0, atol=1e-7)
    assert sol.info["term_violation"] <= ctrl.check_tol
    # limits that cannot be met with the terminal steps: refused, never "solved"
    tight = DeePC(
        u, y, T_ini=T_INI, horizon=N, lambda_g=1e-2, reg_g="l2", codegen=False,
        du_min=-0.05, du_max=0.05, terminal_steps=2,
    )  # fmt: skip
    assert not tight.solve(ui, yi, r).solved


def test_problems_without_new_terms_keep_the_fast_forms(data):
    u, y, _, _ = data
    assert isinstance(DeePC(u, y, T_ini=T_INI, horizon=N, codegen=False).form, L1Dual)
    c = DeePC(u, y, T_ini=T_INI, horizon=N, codegen=False, reg_g="l2", R_delta=0.0)
    assert isinstance(c.form, ReducedPrimal) and "terms" not in repr(c)


@pytest.mark.parametrize("form", [FullPrimal, L1DualTerms])
def test_l1_with_per_call_bounds_equals_the_dual(data, form, monkeypatch):
    """The same basic ℓ1 problem through a general form (per_call_bounds forces one: the dual
    with the plan terms, or the full primal when it is the only general ℓ1 form) and through
    the Fenchel dual: one optimum."""
    import deepc_casadi.forms as forms

    monkeypatch.setattr(forms, "GENERAL", [f for f in forms.GENERAL if f in (form, FullPrimal)])
    u, y, ui, yi = data
    kw = dict(T_ini=T_INI, horizon=N, lambda_g=1e-2, u_min=-0.3, u_max=0.3, codegen=False)
    a = DeePC(u, y, **kw)
    b = DeePC(u, y, per_call_bounds=True, **kw)
    assert type(b.form) is form
    r = np.array([0.4])
    sa, sb = a.solve(ui, yi, r), b.solve(ui, yi, r)
    assert sa.solved and sb.solved
    assert sb.cost == pytest.approx(sa.cost, rel=1e-7)


def test_per_call_bounds_are_parameters(data):
    u, y, ui, yi = data
    kw = dict(T_ini=T_INI, horizon=N, lambda_g=1e-2, reg_g="l2", codegen=False)
    ctrl = DeePC(u, y, u_min=-1.0, u_max=1.0, y_max=1.0, per_call_bounds=True, **kw)
    r = np.array([0.4])
    hi = np.linspace(0.05, 0.3, N)[:, None]
    sol = ctrl.solve(ui, yi, r, u_max=hi, y_max=[0.35])
    ref_cost, ref_u = cvx_reference(
        u, y, ui, yi, r, lam_g=1e-2, lam_y=1e4, reg_g="l2", reg_y="l1",
        u_min=-1.0, u_max=hi, y_max=0.35,
    )  # fmt: skip
    assert sol.solved, sol.status
    assert np.all(sol.u <= hi + 1e-9)
    assert sol.cost == pytest.approx(ref_cost, rel=1e-6)
    # the next call without them is back at the constructor's bounds
    base = DeePC(u, y, u_min=-1.0, u_max=1.0, y_max=1.0, **kw).solve(ui, yi, r)
    assert ctrl.solve(ui, yi, r).cost == pytest.approx(base.cost, rel=1e-7)
    # a side not bounded at construction: per_call_bounds=True has its rows too
    evaluator = ctrl.evaluator
    sol = ctrl.solve(ui, yi, r, y_min=[0.39])
    assert sol.solved and sol.y.min() >= 0.39 - 1e-8 and ctrl.evaluator is evaluator
    with pytest.raises(ValueError, match="u_max"):
        ctrl.solve(ui, yi, r, u_max=np.ones((N + 1, 1)))
    with pytest.raises(ValueError, match="u_min > u_max"):
        ctrl.solve(ui, yi, r, u_min=[0.5], u_max=[0.2])
    with pytest.raises(ValueError, match="y_max"):
        ctrl.solve(ui, yi, r, y_max=[np.nan])
    # a plain controller is rebuilt once with the rows of every bound
    plain = DeePC(u, y, u_max=1.0, **kw)
    again = plain.solve(ui, yi, r, u_max=hi, y_max=[0.35], u_min=-1.0)
    assert again.solved and plain.spec.per_call_bounds
    assert again.cost == pytest.approx(ref_cost, rel=1e-6)


def test_extra_cost_and_constraints_with_parameters(data):
    u, y, ui, yi = data
    w = np.array([0.1])

    def cost(uu, yy, g, prm):  # a linear term in u with a parameter, and a weight on u_0
        return 3.0 * ca.sumsqr(uu[0, :]) + ca.dot(prm["w"], uu[1, :].T)

    def cons(uu, yy, g, prm):
        return [yy[-1, 0] - 0.35, uu[2, 0] + uu[3, 0] - prm["c"]]

    kw = dict(T_ini=T_INI, horizon=N, lambda_g=1e-2, reg_g="l2", codegen=False)
    ctrl = DeePC(u, y, extra_cost=cost, extra_constraints=cons, params={"w": w, "c": 0.1}, **kw)
    assert isinstance(ctrl.form, ReducedPrimal)
    r = np.array([0.4])

    def cvx_extra(uu, yy, g, wv=0.5, c=0.1):
        return 3.0 * cp.sum_squares(uu[0, :]) + wv * uu[1, 0], [
            yy[-1] <= 0.35,
            uu[2, 0] + uu[3, 0] <= c,
        ]

    sol = ctrl.solve(ui, yi, r, params={"w": [0.5]})
    ref_cost, ref_u = cvx_reference(
        u, y, ui, yi, r, lam_g=1e-2, lam_y=1e4, reg_g="l2", reg_y="l1", cvx_extra=cvx_extra
    )
    assert sol.solved, sol.status
    assert sol.cost == pytest.approx(ref_cost, rel=1e-6)
    np.testing.assert_allclose(sol.u, ref_u, atol=1e-5)
    S = ctrl.sensitivity()
    assert S["u"].shape[1] == ctrl.spec.n_params


def test_extra_terms_reading_g_use_the_full_primal(data):
    u, y, ui, yi = data
    kw = dict(T_ini=T_INI, horizon=N, lambda_g=1e-2, reg_g="l2", codegen=False)
    ctrl = DeePC(u, y, extra_cost=lambda uu, yy, g: 0.5 * ca.sumsqr(g), **kw)
    assert isinstance(ctrl.form, FullPrimal)
    r = np.array([0.4])
    sol = ctrl.solve(ui, yi, r)

    def cvx_extra(uu, yy, g):
        return 0.5 * cp.sum_squares(g), []

    ref_cost, _ = cvx_reference(
        u, y, ui, yi, r, lam_g=1e-2, lam_y=1e4, reg_g="l2", reg_y="l1", cvx_extra=cvx_extra
    )
    assert sol.solved, sol.status
    assert sol.cost == pytest.approx(ref_cost, rel=1e-6)


@pytest.mark.parametrize(
    "kw,err,match",
    [
        (dict(R_delta=-1.0), ValueError, "R_delta must be positive semidefinite"),
        (dict(R_delta=np.ones((2, 2))), ValueError, "R_delta must be a scalar"),
        (dict(du_min=0.5, du_max=0.1), ValueError, "du_min > du_max"),
        (dict(du_max=[np.nan]), ValueError, "du_max contains NaN"),
        (dict(du_max=np.ones(3)), ValueError, "du_max must be None"),
        (dict(y_bounds="loose"), ValueError, "y_bounds must be one of"),
        (dict(lambda_s=0.0), ValueError, "lambda_s"),
        (dict(lambda_u=-1.0), ValueError, "lambda_u"),
        (dict(reg_u="l3"), ValueError, "reg_u must be one of"),
        (dict(lambda_proj=-1.0), ValueError, "lambda_proj"),
        (dict(lambda_proj="1"), TypeError, "lambda_proj"),
        (dict(terminal_steps=N + 1), ValueError, "terminal_steps must be <="),
        (dict(terminal_steps=1.5), TypeError, "terminal_steps"),
        (dict(extra_cost=3.0), TypeError, "extra_cost must be callable"),
        (dict(extra_cost=lambda u, y, g: -ca.sumsqr(u)), ValueError, "extra_cost must be convex"),
        (
            dict(extra_cost=lambda u, y, g: ca.sum1(u**4)),
            ValueError,
            "extra_cost must be a quadratic",
        ),
        (
            dict(extra_cost=lambda u, y, g: ca.sum1(ca.fabs(u))),
            ValueError,
            "extra_cost must be a quadratic",
        ),
        (dict(extra_cost=lambda u, y, g: u), ValueError, "extra_cost must return a scalar"),
        (
            dict(extra_constraints=lambda u, y, g: [u[0, 0] ** 2 - 1]),
            ValueError,
            "row 0 is not affine",
        ),
        (dict(extra_constraints=lambda u, y, g: [ca.sin(u[0, 0])]), ValueError, "not affine"),
        (
            dict(params={"w": [np.nan]}, extra_cost=lambda u, y, g, p: 0),
            ValueError,
            "params\\['w'\\]",
        ),
        (dict(params={"w": 1.0}), ValueError, "params are the parameters of extra_cost"),
        (dict(per_call_bounds=1), TypeError, "per_call_bounds"),
    ],
)
def test_bad_input_names_the_argument(data, kw, err, match):
    u, y, _, _ = data
    with pytest.raises(err, match=match):
        DeePC(u, y, T_ini=T_INI, horizon=N, codegen=False, **kw)


def test_bad_per_call_input(data):
    u, y, ui, yi = data
    ctrl = DeePC(
        u, y, T_ini=T_INI, horizon=N, reg_g="l2", codegen=False, lambda_y=None,
        extra_cost=lambda uu, yy, g, p: ca.dot(p["w"], uu[0, :].T), params={"w": [1.0]},
    )  # fmt: skip
    r = np.array([0.4])
    with pytest.raises(ValueError, match="unknown names"):
        ctrl.solve(ui, yi, r, params={"v": [1.0]})
    with pytest.raises(ValueError, match="must have shape"):
        ctrl.solve(ui, yi, r, params={"w": [1.0, 2.0]})
    with pytest.raises(ValueError, match="hard past window"):
        ctrl.solve(ui, yi, r, lambda_y=1.0)
    with pytest.raises(ValueError, match="chosen at construction"):
        ctrl.lambda_y = 10.0
    assert ctrl.solve(ui, yi, r).solved


def test_to_function_picks_a_solver_and_takes_the_new_inputs(data):
    u, y, ui, yi = data
    f = DeePC(u, y, T_ini=T_INI, horizon=N, codegen=False).to_function()  # the ℓ1 dual
    assert f.name_in() == ["u_ini", "y_ini", "y_ref", "lambda_g"]
    kw = dict(T_ini=T_INI, horizon=N, lambda_g=1e-2, codegen=False, R_delta=2.0)
    kw.update(u_min=-2.0, u_max=2.0, du_min=-0.8, du_max=0.8, terminal_steps=1)
    r = np.array([0.4])
    for reg_g in ("l2", "l1"):
        ctrl = DeePC(u, y, reg_g=reg_g, **kw)
        f = ctrl.to_function()
        assert f.name_in()[4:] == ["u_ref", "lambda_y", "u_min", "u_max", "y_min", "y_max"]
        hi = np.full((N, 1), 1.5)
        big = np.full((N, 1), 1e9)
        out = f(ui, yi, r, 1e-2, 0.0, 1e4, -2.0 * np.ones((N, 1)), hi, -big, big)
        sol = ctrl.solve(ui, yi, r, u_max=hi)
        assert sol.solved, sol.status
        np.testing.assert_allclose(np.asarray(out[0]), sol.u, atol=1e-6)
        # the basic inputs: everything else frozen at the controller's values
        fb = ctrl.to_function(inputs="basic")
        plain = ctrl.solve(ui, yi, r)
        np.testing.assert_allclose(np.asarray(fb(ui, yi, r, 1e-2)[0]), plain.u, atol=1e-6)


def test_export_c_refuses_what_its_solvers_cannot_do(data, tmp_path):
    """The general terms export (tests/test_export_general.py); the full primal form of
    reg_g='l1' is refused with a solver, naming the terms."""
    u, y, _, _ = data
    ctrl = DeePC(u, y, T_ini=T_INI, horizon=N, codegen=False, reg_g="l2", R_delta=1.0)
    assert "deepc_qp_data.c" in ctrl.export_c(tmp_path / "ok")

    def lone(uu, yy, g):  # a linear cost on g the dual cannot absorb: the full primal form
        return 0.1 * ca.sum1(g)

    full = DeePC(u, y, T_ini=T_INI, horizon=N, codegen=False, reg_g="l1", extra_cost=lone)
    assert type(full.form).__name__ == "FullPrimal"
    with pytest.raises(ValueError, match="solver='daqp'.*extra_cost"):
        full.export_c(tmp_path / "x", solver="daqp")
    assert not (tmp_path / "x").exists()


def test_rate_terms_equal_a_model_based_mpc_on_exact_data():
    """Coulson's equivalence with the Δu terms: on noise-free data, with the hard past window
    and a tiny λ_g, the DeePC plan is the MPC plan of the true model with the same Δu cost
    and limits (that MPC written here in cvxpy from the state)."""
    from tests.reference import state_from_window

    rng = np.random.default_rng(3)
    A, B, C, D = random_system(3, 1, 1, rng)
    u, y = random_data(A, B, C, D, 60, rng)
    ui, yi = u[-T_INI:], y[-T_INI:]
    r, Rd, dlim = 0.5, 3.0, 0.3
    ctrl = DeePC(
        u, y, T_ini=T_INI, horizon=N, Q=10.0, R=0.1, reg_g="l2", lambda_g=1e-10, lambda_y=None,
        R_delta=Rd, du_min=-dlim, du_max=dlim, codegen=False,
    )  # fmt: skip
    sol = ctrl.solve(ui, yi, [r])
    assert sol.solved, sol.status
    x = cp.Variable((3, N + 1))
    uu = cp.Variable((1, N))
    x0 = state_from_window(A, B, C, D, ui, yi)
    cons = [x[:, 0] == x0] + [x[:, k + 1] == A @ x[:, k] + B @ uu[:, k] for k in range(N)]
    du = cp.hstack([uu[:, :1] - ui[-1], uu[:, 1:] - uu[:, :-1]])
    cons += [du <= dlim, du >= -dlim]
    J = 10.0 * cp.sum_squares(C @ x[:, :N] - r) + 0.1 * cp.sum_squares(uu) + Rd * cp.sum_squares(du)
    prob = cp.Problem(cp.Minimize(J), cons)
    prob.solve(solver="CLARABEL", **CLARABEL)
    assert np.abs(du.value).max() > dlim - 1e-6  # a limit is active
    np.testing.assert_allclose(sol.u.ravel(), uu.value.ravel(), atol=1e-6)
    assert sol.cost == pytest.approx(prob.value, rel=1e-6)


@pytest.mark.slow
def test_coupled_masses_with_the_peers_rate_limits_closed_loop():
    """The zoo's coupled masses with DeePC-Sandbox's |Δu| <= 2: every controlled step
    certified, the limits met by the applied inputs."""
    from deepc_casadi.simulate import simulate
    from plants import zoo

    case = zoo.coupled_masses(steps=200)
    ctrl = DeePC(
        case.u, case.y, T_ini=case.T_ini, horizon=case.horizon, Q=case.Q, R=case.R,
        reg_g="l2", lambda_g=10.0, reg_y="l1", lambda_y=1e4, u_min=-5.0, u_max=5.0,
        du_min=-2.0, du_max=2.0,
    )  # fmt: skip
    res = simulate(case.plant, ctrl, steps=200, reference=case.reference, x0=case.x0, seed=1)
    controlled = [s for s in res.status if s != "open-loop"]
    assert controlled and all(s == "solved" for s in controlled), set(res.status)
    assert np.abs(np.diff(res.u, axis=0)).max() <= 2.0 + 1e-6
    assert np.abs(res.u).max() <= 5.0 + 1e-9


def test_sensitivity_of_a_general_problem_matches_finite_differences(data):
    u, y, ui, yi = data
    ctrl = DeePC(
        u, y, T_ini=T_INI, horizon=N, lambda_g=1e-2, reg_g="l2", reg_y="l2", codegen=False,
        R_delta=2.0, y_bounds="soft", y_max=0.45, lambda_s=5.0, terminal_steps=1,
    )  # fmt: skip
    r = np.array([0.4])
    assert ctrl.solve(ui, yi, r).solved
    S = ctrl.sensitivity()
    sl = S["slices"]["y_ref"]
    h = 1e-6
    fd = []
    for k in range(N):
        rr = np.tile(r, (N, 1))
        rr[k] += h
        up = ctrl.solve(ui, yi, rr).u.ravel()
        rr[k] -= 2 * h
        dn = ctrl.solve(ui, yi, rr).u.ravel()
        fd.append((up - dn) / (2 * h))
    np.testing.assert_allclose(S["u"][:, sl], np.array(fd).T, atol=1e-4)


def test_the_checks_refuse_an_answer_that_breaks_a_new_constraint(data):
    """The term checks on a certified answer, then on the same answer moved off each new
    constraint: a rate limit, a terminal equality, a user constraint, a per-call bound."""
    u, y, ui, yi = data
    ctrl = DeePC(
        u, y, T_ini=T_INI, horizon=N, lambda_g=1e-2, reg_g="l2", codegen=False,
        du_min=-5.0, du_max=5.0, terminal_steps=1, u_max=2.0, per_call_bounds=True,
        extra_constraints=lambda uu, yy, g: [uu[1, 0] - 0.3],
    )  # fmt: skip
    r = np.array([0.4])
    sol = ctrl.solve(ui, yi, r, u_max=[1.5])
    assert sol.solved, sol.status
    chk, att = ctrl._checker, ctrl._stepper
    prm, sl = att._params, att._sl
    Mg = ctrl.form.M @ sol.g
    info: dict = {}
    assert chk.terms.check(Mg, sol.g, prm, sl, 1e-6, info) == ""
    k_u = (ctrl.m + ctrl.p) * T_INI  # u_0 in M g
    k_y = k_u + ctrl.m * N
    for where, delta, text in (
        (k_u, 6.0, "input-rate limit"),
        (k_y + N - 1, 1e-3, "terminal equality"),
        (k_u + 1, 0.31 - Mg[k_u + 1], "extra_constraints"),
    ):
        bad = Mg.copy()
        bad[where] += delta
        if text == "input-rate limit":
            bad[k_u + 1] += delta  # the next step's rate unchanged, the first one broken
        assert text in chk.terms.check(bad, sol.g, prm, sl, 1e-6, info)
    bad = Mg.copy()
    bad[k_u + 2] = 1.6  # above this call's u_max = 1.5 (the constructor's 2.0 is met)
    reason = chk._window_and_bounds(bad, sol.sigma_y.ravel(), prm, sl, 1e-6, info)
    assert "bound violated" in reason


def test_to_function_of_l1_with_plan_terms(data):
    """ℓ1 with the plan terms (the dual with the plan terms): to_function picks a plugin
    that solves it, equal to solve(); osqp and daqp are refused naming the solver."""
    u, y, ui, yi = data
    kw = dict(T_ini=T_INI, horizon=N, lambda_g=1e-2, R_delta=1.0, du_min=-0.3, du_max=0.3)
    ctrl = DeePC(u, y, codegen=False, **kw)
    assert isinstance(ctrl.form, L1DualTerms)
    r = np.array([0.4])
    sol = ctrl.solve(ui, yi, r)
    assert sol.solved, sol.status
    f = ctrl.to_function()
    free = dict(u_min=-np.inf, u_max=np.inf, y_min=-np.inf, y_max=np.inf)
    out = f(u_ini=ui, y_ini=yi, y_ref=r, lambda_g=1e-2, lambda_y=ctrl.lambda_y, u_ref=0, **free)
    np.testing.assert_allclose(np.asarray(out["u_plan"]).reshape(sol.u.shape), sol.u, atol=1e-7)
    for solver in ("osqp", "daqp"):
        with pytest.raises(ValueError, match=f"solver='{solver}'"):
            ctrl.to_function(solver=solver, differentiable=False)
