"""Answers at J ≈ 0 (a plant at rest on its reference) and on tiny past windows.

The zoo's coupled masses (two masses, forward Euler): at rest on its reference the optimum is
g = 0 with J* = 0, so a gap relative to |J| alone cannot be met by any floating-point answer.
The gap is relative to ``max(|J|, check_tol·J_data)`` (docs/problem.md, "A gap at J ≈ 0");
wrong answers whose excess is above that must still be refused.
"""

import numpy as np
import pytest
from faults import WrappedBackend

from deepc_casadi import DeePC
from deepc_casadi.backends import BackendResult

from reference import reference_deepc

TI, N = 4, 20
KW = dict(Q=np.diag([20.0, 1.0, 20.0, 1.0]), R=0.1, lambda_g=10.0, lambda_y=1e4, u_min=-5, u_max=5)


def coupled_masses(T=600, seed=0):
    """Two masses (state [x1, v1, x2, v2], y = x), forward Euler Ts = 0.05, white-noise u."""
    m1 = m2 = 1.0
    k1 = k2 = 2.0
    k12, c1, c2, c12, Ts = 1.0, 0.3, 0.3, 0.1, 0.05
    Ac = np.array(
        [
            [0, 1, 0, 0],
            [-(k1 + k12) / m1, -(c1 + c12) / m1, k12 / m1, c12 / m1],
            [0, 0, 0, 1],
            [k12 / m2, c12 / m2, -(k2 + k12) / m2, -(c2 + c12) / m2],
        ]
    )
    Bc = np.array([[0, 0], [1 / m1, 0], [0, 0], [0, 1 / m2]])
    A, B = np.eye(4) + Ts * Ac, Ts * Bc
    u = np.random.default_rng(seed).standard_normal((T, 2))
    x, y = np.zeros(4), np.zeros((T, 4))
    for t in range(T):
        y[t] = x
        x = A @ x + B @ u[t]
    return u, y


U, Y = coupled_masses()


class _Crafted(WrappedBackend):
    """Returns a fixed answer, claiming success."""

    name = "crafted"

    def __init__(self, inner, answer):
        super().__init__(inner)
        self.answer = answer

    def reset(self):
        pass

    def solve(self, *a):
        x, y, w = self.answer
        return BackendResult(x.copy(), y.copy(), w.copy(), True, "solved", 1)


def _data_cost_scale(ctrl):
    u_sc, y_sc = np.abs(U).max(axis=0), np.abs(Y).max(axis=0)
    return N * (np.diag(ctrl.spec.Q) @ y_sc**2 + np.diag(ctrl.spec.R) @ u_sc**2)


@pytest.mark.parametrize(
    "reg_g, offset",
    [("l2", 0.0), ("projection", 0.0), ("l1", 0.0), ("l2", 1e-12), ("l2", 1e-9)]
    + [("projection", 1e-12), ("projection", 1e-9)],
)
def test_plant_at_rest_on_its_reference_is_solved(reg_g, offset):
    """u_ini = y_ini = y_ref = 0 (and the window 1e-12, 1e-9 off it): certified (DAQP and
    proxqp stop at J ~ 1e-11 where J* = 0; the gap relative to |J| was 0.04-0.14 and the
    steps were refused). At rest the plan and cost are the cvxpy reference's (u = 0,
    J = 0); off it, the plan is within the checks' tolerance of that one (Clarabel's value
    disagrees with its own point at J ~ 1e-9)."""
    ctrl = DeePC(U, Y, T_ini=TI, horizon=N, reg_g=reg_g, reg_y="l1", **KW)
    u_ini, y_ini = np.full((TI, 2), offset), np.full((TI, 4), offset)
    sol = ctrl.solve(u_ini, y_ini, np.zeros(4))
    assert sol.solved, sol.status
    ref = reference_deepc(U, Y, TI, N, 0 * u_ini, 0 * y_ini, np.zeros(4), reg_g=reg_g, **KW)
    assert np.abs(sol.u - ref["u"]).max() <= 1e-6 * np.abs(U).max()
    if offset == 0.0:
        assert abs(sol.cost - ref["cost"]) <= 1e-12 * _data_cost_scale(ctrl)


@pytest.mark.parametrize("excess", [1e3, 10.0])
def test_wrong_answer_at_rest_is_refused(excess):
    """At rest (J* = 0), the exact optimum of the QP with its linear term moved in one β
    entry: feasible, stationary within check_tol, and ``excess`` times check_tol²·J_data
    above the optimum. It must be refused by the gap (the floor is check_tol·J_data, so an
    excess of more than check_tol² J_data is never certified)."""
    ctrl = DeePC(
        U,
        Y,
        T_ini=TI,
        horizon=N,
        reg_g="l2",
        reg_y="l1",
        polish="never",
        fallback_solver=None,
        **KW,
    )
    ctrl.reuse_active_set = False
    win = (np.zeros((TI, 2)), np.zeros((TI, 4)), np.zeros(4))
    d = ctrl.qp_data(*win)
    P, A, C = d["P"].toarray(), d["A"].toarray(), d["C"].toarray()
    target = excess * 1e-12 * _data_cost_scale(ctrl)
    # the QP's J is ½zᵀPz (+ q = 0 on β); move β_0 alone: J = ½ P_00 β_0² on the
    # equality-feasible β of the null space of A
    n_beta = ctrl.form.z_slices["beta"].stop
    Z = np.linalg.svd(A[:, :n_beta])[2][np.linalg.matrix_rank(A[:, :n_beta]) :].T
    z = Z[:, 0]
    scale = np.sqrt(2.0 * target / (z @ P[:n_beta, :n_beta] @ z))
    x = np.zeros(P.shape[0])
    x[:n_beta] = scale * z
    # multipliers making it stationary: (P x)_β = -(Aᵀy)_β has no solution off range(Aᵀ),
    # so its residual is P x's component in the null space, i.e. what the gap must count
    y, *_ = np.linalg.lstsq(A[:, :n_beta].T, -(P @ x)[:n_beta], rcond=None)
    w = np.zeros(C.shape[0])
    ctrl.wrap_backends(lambda b, k: _Crafted(b, (x, y, w)) if k == 0 else b)
    sol = ctrl.solve(*win)
    assert abs(sol.cost - target) <= 1e-6 * target
    assert not sol.solved
    assert sol.status.startswith("inaccurate:"), sol.status


@pytest.mark.parametrize("solver", ["proxqp", "daqp"])
@pytest.mark.parametrize("scale", [1e-9, 1e-7, 1e-5])
def test_tiny_past_window_l1_l1_is_solved_at_the_optimum(solver, scale):
    """A past window of the plant's own trajectory scaled to 1e-9…1e-5 of the unit-scale
    data, ℓ1/ℓ1: the answer that puts all of y_ini into σ_y costs ~2800 times the optimum
    (DAQP's proximal iterations stopped there; refused, max-iter). Certified, at the cvxpy
    reference's cost to check_tol or to check_tol²·J_data."""
    ctrl = DeePC(U, Y, T_ini=TI, horizon=N, reg_g="l1", reg_y="l1", solver=solver, **KW)
    u_ini, y_ini = scale * U[300:304], scale * Y[300:304]
    sol = ctrl.solve(u_ini, y_ini, np.zeros(4))
    assert sol.solved, sol.status
    ref = reference_deepc(U, Y, TI, N, u_ini, y_ini, np.zeros(4), **KW)
    assert abs(sol.cost - ref["cost"]) <= 1e-6 * ref["cost"] + 1e-12 * _data_cost_scale(ctrl)
