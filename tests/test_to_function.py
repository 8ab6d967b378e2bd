"""DeePC.to_function(): one call vs solve(), a mapaccum closed loop vs simulate(), AD vs FD."""

import casadi as ca
import numpy as np
import pytest

from deepc_casadi import DeePC, simulate
from plants import GaussianNoise, collect_data, paper_lti

STEPS = 30
REF = np.array([0.01, 0.0])
X0 = np.array([0.02, 0.001])


@pytest.fixture(scope="module")
def setup():
    plant = paper_lti()
    u, y = collect_data(plant, T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=4)
    ctrl = DeePC(
        u,
        y,
        T_ini=2,
        horizon=12,
        reg_g="l2",
        reg_y="l2",
        lambda_g=1e-2,
        u_min=-0.5,
        u_max=0.5,
        solver="daqp",
    )
    return plant, u, y, ctrl


@pytest.mark.slow
@pytest.mark.parametrize(
    "reg_g, reg_y, solver",
    [
        ("l2", "l2", "daqp"),
        ("projection", "l2", "daqp"),
        ("l2", "l1", "daqp"),
        ("l2", "l2", "osqp"),
        ("l1", "l1", "qpoases"),
    ],
)
def test_one_call_matches_solve(setup, reg_g, reg_y, solver):
    plant, u, y, _ = setup
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg_g, reg_y=reg_y, u_min=-0.5, u_max=0.5)
    F = ctrl.to_function(solver)
    ui, yi, r = u[100:102], y[100:102], np.array([1.0, 0.5])
    sol = ctrl.solve(ui, yi, r)
    assert sol.solved
    u_plan, y_plan = (o.full() for o in F(ui, yi, r, ctrl.lambda_g))
    assert u_plan.shape == (12, 2) and y_plan.shape == (12, 2)
    np.testing.assert_allclose(u_plan, sol.u, atol=1e-6)
    np.testing.assert_allclose(y_plan, sol.y, atol=1e-6)


def test_trajectory_reference(setup):
    _, u, y, ctrl = setup
    F = ctrl.to_function("daqp", reference="trajectory")
    r = np.column_stack([np.linspace(0, 1, 12), np.full(12, 0.3)])
    sol = ctrl.solve(u[50:52], y[50:52], r)
    np.testing.assert_allclose(F(u[50:52], y[50:52], r, 1e-2)[0].full(), sol.u, atol=1e-6)


def _closed_loop(plant, F, Ti: int, m: int, p: int, steps: int):
    """``lambda_g -> (u, y)`` over ``Ti + steps`` samples: ``Ti`` open-loop zero inputs (as in
    ``simulate``), then ``steps`` controlled steps through ``mapaccum``."""
    lam = ca.MX.sym("lambda_g")
    x = ca.DM(X0)
    us, ys = [], []
    for _ in range(Ti):
        x, yk = plant.step(x, ca.DM.zeros(m))
        us.append(ca.DM.zeros(m))
        ys.append(yk)
    # state: plant state, then the time-major windows of past inputs and outputs
    s = ca.MX.sym("s", plant.nx + Ti * (m + p))
    lk = ca.MX.sym("lk")
    xk = s[: plant.nx]
    uw = s[plant.nx : plant.nx + Ti * m]
    yw = s[plant.nx + Ti * m :]
    u_plan = F(ca.reshape(uw, m, Ti).T, ca.reshape(yw, p, Ti).T, ca.DM(REF), lk)[0]
    u_t = u_plan[0, :].T
    x_next, y_t = plant.step(xk, u_t)
    s_next = ca.vertcat(x_next, uw[m:], u_t, yw[p:], y_t)
    step = ca.Function("cl_step", [s, lk], [s_next, ca.vertcat(u_t, y_t)])
    loop = step.mapaccum("cl", steps)
    s0 = ca.vertcat(x, *us, *ys)
    _, traj = loop(s0, ca.repmat(lam, 1, steps))
    u_all = ca.horzcat(*us, traj[:m, :]).T
    y_all = ca.horzcat(*ys, traj[m:, :]).T
    return ca.Function("closed_loop", [lam], [u_all, y_all])


def test_mapaccum_closed_loop_matches_simulate(setup):
    plant, _, _, ctrl = setup
    Ti, m, p = ctrl.T_ini, ctrl.m, ctrl.p
    cl = _closed_loop(plant, ctrl.to_function("daqp"), Ti, m, p, STEPS)
    u_cl, y_cl = (o.full() for o in cl(ctrl.lambda_g))
    res = simulate(plant, ctrl, steps=Ti + STEPS, reference=REF, x0=X0)
    assert all(s == "solved" for s in res.status[Ti:])
    assert np.abs(res.u).max() > 1e-3  # the loop does something
    np.testing.assert_allclose(u_cl, res.u, atol=1e-6)
    np.testing.assert_allclose(y_cl, res.y, atol=1e-6)


def test_closed_loop_gradient_wrt_lambda_g_matches_fd(setup):
    plant, _, _, ctrl = setup
    Ti, m, p = ctrl.T_ini, ctrl.m, ctrl.p
    Qm, Rm = ctrl.spec.Q, ctrl.spec.R
    lam = ca.MX.sym("lam")
    cl = _closed_loop(plant, ctrl.to_function("daqp"), Ti, m, p, STEPS)
    U, Y = cl(lam)
    E = Y - ca.repmat(ca.DM(REF).T, Ti + STEPS, 1)
    J = ca.sum1(ca.sum2(ca.mtimes(E, ca.DM(Qm)) * E)) + ca.sum1(
        ca.sum2(ca.mtimes(U, ca.DM(Rm)) * U)
    )
    JF = ca.Function("J", [lam], [J, ca.gradient(J, lam)])
    lam0 = ctrl.lambda_g
    _, dJ = (float(v) for v in JF(lam0))
    h = 1e-6 * lam0
    fd = (float(JF(lam0 + h)[0]) - float(JF(lam0 - h)[0])) / (2 * h)
    assert abs(dJ) > 0
    assert abs(dJ - fd) <= 1e-4 * abs(fd)


def test_u_plan_jacobian_matches_fd(setup):
    _, u, y, ctrl = setup
    F = ctrl.to_function("daqp")
    lam = ca.MX.sym("lam")
    ui, yi, r = u[100:102], y[100:102], np.array([1.0, 0.5])
    up = F(ui, yi, r, lam)[0]
    G = ca.Function("G", [lam], [up, ca.jacobian(ca.vec(up), lam)])
    lam0 = 1e-2
    jac = G(lam0)[1].full().ravel()
    h = 1e-6
    # vec() is column-major: compare against the column-major flatten of the FD
    fd = (G(lam0 + h)[0].full() - G(lam0 - h)[0].full()).ravel(order="F") / (2 * h)
    np.testing.assert_allclose(jac, fd, rtol=1e-4, atol=1e-4 * np.abs(fd).max())


@pytest.mark.parametrize("solver", ["proxqp", "piqp", "ipqp"])
def test_refuses_non_differentiable_solvers(setup, solver):
    ctrl = setup[3]
    with pytest.raises(ValueError, match="not be differentiable.*nonzero multipliers"):
        ctrl.to_function(solver)


def test_non_differentiable_build_blocks_derivatives(setup):
    _, u, y, ctrl = setup
    F = ctrl.to_function("proxqp", differentiable=False)
    ui, yi, r = u[100:102], y[100:102], np.array([1.0, 0.5])
    sol = ctrl.solve(ui, yi, r)
    np.testing.assert_allclose(F(ui, yi, r, 1e-2)[0].full(), sol.u, atol=1e-4)
    lam = ca.MX.sym("lam")
    with pytest.raises(RuntimeError):
        ca.Function("d", [lam], [ca.jacobian(F(ui, yi, r, lam)[0], lam)])(1e-2)


def test_refuses_daqp_on_l1_dual(setup):
    _, u, y, _ = setup
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l1")
    with pytest.raises(ValueError, match="qpoases"):
        ctrl.to_function("daqp")
    with pytest.raises(ValueError, match="qrqp"):
        ctrl.to_function("qrqp")
    # OSQP's derivatives on the dual were wrong (a review: 9.6x the finite differences)
    with pytest.raises(ValueError, match="not differentiable for reg_g='l1'.*qpoases"):
        ctrl.to_function("osqp")
    assert ctrl.to_function("osqp", differentiable=False).n_out() == 2


def test_bad_reference(setup):
    with pytest.raises(ValueError, match="reference"):
        setup[3].to_function(reference="ramp")


def test_a_failed_solve_raises_instead_of_returning_a_plan(setup):
    # noise-free data: the predictor is the plant's; holding y at 1 needs far more input
    # than |u| <= 1e-4 (B = 0.01), so the QP is infeasible
    plant = setup[0]
    u, y = collect_data(plant, T=300, variance=1e-3, seed=5)
    ctrl = DeePC(
        u, y, T_ini=2, horizon=12, reg_g="l2", reg_y="l2", u_min=-1e-4, u_max=1e-4,
        y_min=1.0, y_max=1.0, solver="daqp",
    )  # fmt: skip
    ui, yi, r = u[100:102], y[100:102], np.array([1.0, 1.0])
    assert not ctrl.solve(ui, yi, r).solved  # the library agrees
    F = ctrl.to_function("daqp")
    with pytest.raises(RuntimeError):
        F(ui, yi, r, ctrl.lambda_g)


@pytest.mark.parametrize("name, hint", [("qpOASES", "did you mean 'qpoases'?"), ("nosuch", "")])
def test_unknown_plugin_is_refused_before_casadi_loads_it(setup, name, hint, capfd):
    """``to_function("qpOASES")`` used to print CasADi's loader trace (every .so path tried)
    and raise "Plugin 'qpOASES' is not found."; it is now one ValueError naming the
    installed plugins, and CasADi prints nothing."""
    with pytest.raises(ValueError) as info:
        setup[3].to_function(name)
    msg = str(info.value)
    assert len(msg.splitlines()) == 1
    assert f"to_function(solver={name!r}): CasADi" in msg and "no conic plugin" in msg
    assert hint in msg
    listed = msg.split("Installed and tested here: ")[1].split(". Plugin names")[0]
    names = [n for part in listed.split(", ") for n in part.split(" (")[:1]]
    # every listed plugin is one CasADi has, and the differentiable ones come first
    assert names and all(ca.has_conic(n) for n in names)
    assert names[0] == "daqp" and "(differentiable)" in listed
    out = capfd.readouterr()
    assert "libcasadi_conic" not in out.out + out.err and "WARNING" not in out.err


# mutation pass 3 (backends, simulate, to_function, export, fileio): each test kills a
# mutant that the suite let through
def test_solver_options_merge_one_level_deep():
    """Kills c06 (solver_options replacing a plugin's option dict instead of merging into
    it): one extra daqp setting keeps the proximal settings an ℓ1 slack needs."""
    plant = paper_lti()
    u, y = collect_data(plant, T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=4)
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", reg_y="l1", u_min=-0.5, u_max=0.5)
    ui, yi, r = u[100:102], y[100:102], np.array([1.0, 0.5])
    sol = ctrl.solve(ui, yi, r)
    assert sol.solved
    F = ctrl.to_function("daqp", solver_options={"daqp": {"iter_limit": 5000}})
    np.testing.assert_allclose(F(ui, yi, r, ctrl.lambda_g)[0].full(), sol.u, atol=1e-6)


def test_qrqp_refused_with_an_l1_slack():
    """Kills c11 (the qrqp refusal checking reg_g only): reg_y="l1" is refused too."""
    plant = paper_lti()
    u, y = collect_data(plant, T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=4)
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", reg_y="l1")
    with pytest.raises(ValueError, match="qrqp.*l1 term"):
        ctrl.to_function("qrqp")
