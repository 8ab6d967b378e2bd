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
