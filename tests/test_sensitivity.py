"""DeePC.sensitivity() against central finite differences of DeePC.solve."""

import numpy as np
import pytest

from deepc_casadi import DeePC
from plants import GaussianNoise, collect_data, paper_lti


@pytest.fixture(scope="module")
def data():
    u, y = collect_data(paper_lti(), T=400, variance=1e-3, noise=GaussianNoise(1e-6), seed=8)
    return u, y


CASES = [
    ("l1", "l1", None),
    ("l1", "l2", 0.02),
    ("l2", "l1", None),
    ("l2", "l2", 0.02),
    ("projection", "l1", None),
]


@pytest.mark.slow
@pytest.mark.parametrize("reg_g,reg_y,bound", CASES)
def test_plan_jacobian_matches_central_differences(data, reg_g, reg_y, bound):
    u, y = data
    kw = dict(u_min=-bound, u_max=bound) if bound else {}
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg_g, reg_y=reg_y, **kw)
    ui, yi, r = u[30:32], y[30:32], np.array([0.01, -0.005])
    assert ctrl.solve(ui, yi, r).solved
    S = ctrl.sensitivity()
    sl = S["slices"]

    def plan(**kw):
        args = {"u_ini": ui, "y_ini": yi, "y_ref": r, **kw}
        sol = ctrl.solve(**args)
        assert sol.solved
        return sol.u.ravel()

    lam = ctrl.lambda_g
    h = 1e-5 * lam
    fd = (plan(lambda_g=lam + h) - plan(lambda_g=lam - h)) / (2 * h)
    an = S["u"][:, sl["lambda_g"]].ravel()
    assert np.abs(fd - an).max() <= 1e-4 * np.abs(fd).max() + 1e-10

    for name, base in (("y_ini", yi), ("u_ini", ui)):
        for idx in [(0, 0), (1, 1)]:
            e = np.zeros_like(base)
            e[idx] = 1e-7
            col = sl[name].start + idx[0] * base.shape[1] + idx[1]
            fd = (plan(**{name: base + e}) - plan(**{name: base - e})) / 2e-7
            an = S["u"][:, col]
            assert np.abs(fd - an).max() <= 1e-4 * max(np.abs(fd).max(), 1e-3), (name, idx)


def test_sensitivity_needs_a_solved_step(data):
    u, y = data
    ctrl = DeePC(u, y, reg_g="l2")
    with pytest.raises(RuntimeError, match="needs a preceding solve"):
        ctrl.sensitivity()


def _lambda_g_fd(ctrl, ui, yi, r):
    lam = ctrl.lambda_g
    h = 1e-5 * lam
    up = ctrl.solve(ui, yi, r, lambda_g=lam + h)
    um = ctrl.solve(ui, yi, r, lambda_g=lam - h)
    assert up.solved and um.solved
    return (up.u.ravel() - um.u.ravel()) / (2 * h)


@pytest.mark.parametrize(
    "solver, polish", [("clarabel", "always"), ("clarabel", "never"), ("proxqp", "never")]
)
def test_unpolished_or_interior_point_answers_are_differentiated_exactly(data, solver, polish):
    """Clarabel's interior-point multipliers (nonzero on nearly every row) used to give a
    derivative off by O(1) on the ℓ1 dual: now its answer is polished on the rows whose
    multiplier exceeds their slack; an answer certified without a polish (polish="never")
    is polished by sensitivity() itself (Clarabel's needs it; proxqp's raw multipliers
    happen to give the right set already). Against central differences and daqp."""
    u, y = data
    ui, yi, r = u[30:32], y[30:32] + 0.02, np.array([0.0, 0.0])
    ctrl = DeePC(u, y, reg_g="l1", solver=solver, fallback_solver=None, polish=polish)
    ref = DeePC(u, y, reg_g="l1", solver="daqp", fallback_solver=None)
    sol = ctrl.solve(ui, yi, r)
    assert sol.solved and sol.info["polished"] == (polish == "always")
    # an unpolished first-order answer is only as exact as the checks demand (1e-6)
    rel = 1e-8 if polish == "always" else 1e-6
    assert sol.cost == pytest.approx(ref.solve(ui, yi, r).cost, rel=rel)
    S = ctrl.sensitivity()
    an = S["u"][:, S["slices"]["lambda_g"]].ravel()
    fd = _lambda_g_fd(ref, ui, yi, r)  # of the exact solution map (daqp, polished)
    assert np.abs(fd - an).max() <= 1e-4 * np.abs(fd).max() + 1e-10


def test_sensitivity_refuses_an_unverifiable_active_set(data):
    """When the last answer was certified without a polish and no active set of it
    verifies, sensitivity() raises instead of differentiating a guessed set."""
    u, y = data
    ctrl = DeePC(u, y, reg_g="l1", fallback_solver=None, polish="never")
    assert ctrl.solve(u[30:32], y[30:32], [0.0, 0.0]).solved
    real = ctrl._polisher

    class _Failing:
        last_reason = "planted failure"

        def __getattr__(self, name):
            return getattr(real, name)

        def __call__(self, *args, **kw):
            return None

    ctrl._polisher = _Failing()
    with pytest.raises(RuntimeError, match=r"exact active set .* planted failure"):
        ctrl.sensitivity()


def _fd(ctrl, field, base, name, col_of_base, h):
    """Central difference of ``sol.<field>`` (flattened) w.r.t. one parameter entry."""

    def run(delta):
        args = dict(base)
        if name in ("lambda_g", "lambda_y"):
            args[name] = base[name] + delta
        else:
            a = np.array(base[name], dtype=float).copy()
            a.flat[col_of_base] += delta
            args[name] = a
        sol = ctrl.solve(**args)
        assert sol.solved, sol.status
        return np.asarray(getattr(sol, field), dtype=float).ravel()

    return (run(h) - run(-h)) / (2 * h)


@pytest.mark.slow
@pytest.mark.parametrize("reg_g,reg_y", [("l1", "l2"), ("l2", "l1")])
def test_sensitivity_y_and_g_and_reference_columns_match_central_differences(data, reg_g, reg_y):
    """Every output of sensitivity() and every parameter block: S["y"], S["g"] and S["u"] against
    central differences, also on the y_ref, u_ref and λ_y columns."""
    u, y = data
    ctrl = DeePC(u, y, T_ini=2, horizon=8, reg_g=reg_g, reg_y=reg_y, lambda_y=50.0)
    base = {
        "u_ini": u[30:32],
        "y_ini": y[30:32] + 0.01,  # a slack that is not zero: the λ_y column is not zero
        "y_ref": np.tile([0.01, -0.005], (8, 1)),
        "u_ref": np.zeros((8, 2)),
        "lambda_g": ctrl.lambda_g,
        "lambda_y": 50.0,
    }
    assert ctrl.solve(**base).solved
    S = ctrl.sensitivity()
    sl = S["slices"]
    checks = [("y_ref", 3, 1e-6), ("u_ref", 2, 1e-6), ("lambda_y", 0, 1e-5 * 50.0)]
    checks.append(("y_ini", 1, 1e-7))
    for name, j, h in checks:
        col = sl[name].start + j
        for key, field in (("u", "u"), ("y", "y"), ("g", "g")):
            fd = _fd(ctrl, field, base, name, j, h)
            an = S[key][:, col]
            # a zero column (an ℓ1 slack that stays 0) shows as finite-difference noise ~1e-12
            scale = np.abs(fd).max()
            err = np.abs(fd - an).max()
            assert err <= 1e-4 * scale + 1e-9, (name, key, err, scale)


def test_sensitivity_follows_lambda_y_and_ignores_a_later_qp_data_call(data):
    """The data Jacobian follows λ_y and the last solve's parameters. On the ℓ1 dual with an ℓ2
    slack the Hessian block 1/(2λ_y) makes the data Jacobian depend on λ_y: after a first
    sensitivity() at λ_y = 10, a solve at λ_y = 30 and a qp_data() call at λ_y = 90 (which writes
    the controller's parameter vector), the λ_y column must be the derivative at 30."""
    u, y = data
    ctrl = DeePC(u, y, T_ini=2, horizon=8, reg_g="l1", reg_y="l2")
    ui, yi, r = u[30:32], y[30:32] + 0.02, np.array([0.01, -0.005])
    assert ctrl.solve(ui, yi, r, lambda_y=10.0).solved
    ctrl.sensitivity()  # fills the Jacobian cache at λ_y = 10
    lam = 30.0
    assert ctrl.solve(ui, yi, r, lambda_y=lam).solved
    ctrl.qp_data(ui, yi, r, lambda_y=90.0)
    S = ctrl.sensitivity()
    an = S["u"][:, S["slices"]["lambda_y"]].ravel()
    h = 1e-5 * lam
    up = ctrl.solve(ui, yi, r, lambda_y=lam + h)
    dn = ctrl.solve(ui, yi, r, lambda_y=lam - h)
    assert up.solved and dn.solved
    fd = (up.u.ravel() - dn.u.ravel()) / (2 * h)
    assert np.abs(fd).max() > 1e-8  # the column is not trivially zero
    assert np.abs(fd - an).max() <= 1e-4 * np.abs(fd).max()


def test_sensitivity_with_a_single_varying_hessian_nonzero():
    """The dP/dp·z term also when only one Hessian nonzero varies: a SISO
    plant with T_ini = 1 on the ℓ1 dual with an ℓ2 slack has exactly one parameter-dependent
    Hessian entry (1/(2λ_y) of ν_yp)."""
    from faults import small_lti_data

    U, Y, _ = small_lti_data(T=200, seed=0, noise=0.05)
    U, Y = U[:, :1], Y[:, :1]
    ctrl = DeePC(U, Y, T_ini=1, horizon=6, reg_g="l1", reg_y="l2", lambda_y=20.0)
    assert ctrl.form.P_var.size == 1
    ui, yi, r = U[40:41], Y[40:41] + 0.3, np.array([0.5])
    assert ctrl.solve(ui, yi, r).solved
    S = ctrl.sensitivity()
    an = S["u"][:, S["slices"]["lambda_y"]].ravel()
    h = 1e-5 * 20.0
    up, dn = ctrl.solve(ui, yi, r, lambda_y=20.0 + h), ctrl.solve(ui, yi, r, lambda_y=20.0 - h)
    assert up.solved and dn.solved
    fd = (up.u.ravel() - dn.u.ravel()) / (2 * h)
    assert np.abs(fd).max() > 1e-8
    assert np.abs(fd - an).max() <= 1e-4 * np.abs(fd).max()
