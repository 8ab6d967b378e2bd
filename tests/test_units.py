"""The same DeePC problem written in other units must give the same answer.

Reading a channel in units ``s`` times larger (data, references and bounds divided by
``s``, its weight multiplied by ``s²``) leaves the problem in ``g`` unchanged, so the cost
and the plans (read back in the original units) must not change. Each case is compared
with the unit-scale problem, where the independent cvxpy reference of tests/reference.py
is reliable, and with that reference."""

import numpy as np
import pytest

from deepc_casadi import DeePC
from tests.reference import random_data, random_system, reference_deepc, window_from_sim

T_INI, N = 2, 8


def _case(seed: int, m: int, p: int, T: int, noise: float):
    rng = np.random.default_rng(seed)
    A, B, C, D = random_system(3, m, p, rng)
    u, y = random_data(A, B, C, D, T, rng, noise_std=noise)
    u_ini, y_ini, _ = window_from_sim(A, B, C, D, T_INI, rng)
    return u, y, u_ini, y_ini


def _same_answer(scaled, base, su, sy, ref_cost):
    assert scaled.solved and base.solved, (scaled.status, base.status)
    assert base.cost == pytest.approx(ref_cost, rel=1e-6)
    assert scaled.cost == pytest.approx(base.cost, rel=1e-7)
    np.testing.assert_allclose(scaled.u / su, base.u, atol=1e-6 * max(np.abs(base.u).max(), 1))
    np.testing.assert_allclose(scaled.y / sy, base.y, atol=1e-6 * max(np.abs(base.y).max(), 1))


@pytest.mark.slow
@pytest.mark.parametrize("reg_g", ["l2", "projection"])
@pytest.mark.parametrize("solver", ["proxqp", "daqp"])
def test_reduced_form_keeps_the_directions_of_a_channel_in_small_units(reg_g, solver):
    """Outputs in units 1e3 times larger (channel 0) and 1e4 times smaller (channel 1). The
    exact reduction g = Vβ used to cut the row space where the singular values of the
    stacked data fell below 1e-10 of the largest, which dropped exact directions of the
    small channel: "solved" at a cost 2.9e-3 above the optimum (fuzz review, session 18).
    λ_y weighs the slack in each channel's own units, so this is not the unit-scale problem
    in g; it is compared with the reference on its own data, and the unit-scale problem
    must keep the same number of directions."""
    u, y, u_ini, y_ini = _case(0, m=1, p=2, T=60, noise=1e-3)
    sy = np.array([1e-3, 1e4])
    y, y_ini, r = y * sy, y_ini * sy, np.array([1.0, -1.0]) * sy
    Q = np.diag(1 / sy) @ (100.0 * np.eye(2)) @ np.diag(1 / sy)
    kw = dict(R=1.0, lambda_g=0.1, lambda_y=1e3, reg_g=reg_g, reg_y="l2")
    ctrl = DeePC(u, y, T_ini=T_INI, horizon=N, Q=Q, solver=solver, **kw)
    assert ctrl.form.n == DeePC(u, y / sy, T_ini=T_INI, horizon=N, **kw).form.n
    sol = ctrl.solve(u_ini, y_ini, r)
    ref = reference_deepc(u, y, T_INI, N, u_ini, y_ini, r, Q=Q, **kw)
    assert sol.solved, sol.status
    assert sol.cost == pytest.approx(ref["cost"], rel=1e-6)
    np.testing.assert_allclose(sol.u, ref["u"], atol=1e-5 * np.abs(ref["u"]).max())


@pytest.mark.parametrize("solver", ["proxqp", "daqp"])
def test_l1_dual_keeps_an_input_weight_of_very_different_scale(solver):
    """Inputs read in units 1e4 times smaller and 1e4 times larger, R = diag(1e-8, 1e8):
    the ℓ1 dual factors kron(I, R) and used to drop eigenvalues below 1e-14 of the largest,
    i.e. the weight on one input, and then failed its optimality-gap check on a problem
    that is the unit-scale one in g (fuzz review, session 18)."""
    u, y, u_ini, y_ini = _case(3, m=2, p=1, T=80, noise=1e-2)
    r = np.array([2.0])
    su = np.array([1e4, 1e-4])
    kw = dict(T_ini=T_INI, horizon=N, Q=100.0, lambda_g=0.1, lambda_y=1e3, solver=solver)
    base = DeePC(u, y, R=np.eye(2), **kw)
    scaled = DeePC(u * su, y, R=np.diag(1 / su**2), **kw)
    ref = reference_deepc(
        u, y, T_INI, N, u_ini, y_ini, r, Q=100.0, R=1.0, lambda_g=0.1, lambda_y=1e3
    )
    _same_answer(
        scaled.solve(u_ini * su, y_ini, r), base.solve(u_ini, y_ini, r), su, 1.0, ref["cost"]
    )


class _LooserBound:
    """Primary backend that solves the QP with the rows in ``rows`` given ``delta`` more
    room above: an exact optimum of a nearby problem, over the real bound by ``delta``."""

    def __init__(self, inner, rows, delta) -> None:
        self.inner, self.rows, self.delta = inner, rows, delta
        self.name, self.options = inner.name, getattr(inner, "options", {})

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def solve(self, P, P_changed, q, b, lo, hi):
        hi = hi.copy()
        hi[self.rows] += self.delta
        return self.inner.solve(P, P_changed, q, b, lo, hi)


def test_each_output_bound_is_checked_in_its_own_units():
    """Inputs of size ~1e3 and an output of size ~1e-3: the plan-bound check used a
    tolerance of check_tol·max|data| (~3e-3 here) for every channel, so a plan over the small
    output's bound by 100·check_tol of that output's scale (1.4e-6) was "solved". The backend
    here returns the exact optimum with that bound loosened by this amount."""
    u, y, u_ini, y_ini = _case(5, m=1, p=2, T=80, noise=1e-3)
    su, sy = 1e3, np.array([1.0, 1e-3])
    u, u_ini, y, y_ini = u * su, u_ini * su, y * sy, y_ini * sy
    y_max = 0.2 * np.abs(y[:, 1]).max()
    kw = dict(
        T_ini=T_INI, horizon=N, Q=np.diag(1 / sy**2), R=1.0 / su**2, lambda_g=0.1,
        lambda_y=1e3, reg_g="l2", reg_y="l2", y_max=[np.inf, y_max], polish="never",
        fallback_solver=None,
    )  # fmt: skip
    r = np.array([0.0, 3 * y_max])  # above the bound: the bound is active
    exact = DeePC(u, y, **kw).solve(u_ini, y_ini, r)
    assert exact.solved and exact.y[:, 1].max() == pytest.approx(y_max, abs=1e-12)
    # a fresh controller: warm-started at the exact optimum, proxqp would keep it
    ctrl = DeePC(u, y, **kw)
    hi = ctrl.qp_data(u_ini, y_ini, r)["u"]
    rows = np.flatnonzero(hi == y_max)
    assert rows.size == N  # the small output's bound rows
    delta = 100 * ctrl.check_tol * np.abs(y[:, 1]).max()
    assert delta < 1e-3 * ctrl.check_tol * np.abs(u).max()  # far below the old tolerance
    ctrl.wrap_backends(lambda backend, k: _LooserBound(backend, rows, delta))
    sol = ctrl.solve(u_ini, y_ini, r)
    assert sol.y[:, 1].max() - y_max == pytest.approx(delta, rel=1e-3)  # really over it
    assert not sol.solved
    assert sol.status.startswith("inaccurate: bound violated"), sol.status


@pytest.mark.slow
def test_windows_far_outside_the_data_are_checked_to_their_own_size(paper_data):
    """Past windows 1e6 times the data range (a loop that drifted far away): the residual of
    ``Yp g = y_ini + σ`` is round-off of the window's size, so the per-channel tolerance of
    the data scale alone refused correct projection answers (18 of 20 solved at 1e5 in a
    review); each row is met to the larger of its channel's scale and its window entry.
    The answers are checked against the cvxpy reference."""
    _, u, y = paper_data
    kw = dict(Q=100.0, R=10.0, reg_g="projection", reg_y="l2", lambda_g=1e6, lambda_y=1e4)
    ctrl = DeePC(u, y, T_ini=2, horizon=12, codegen=False, **kw)
    for t in range(10, 590, 29):  # 20 windows
        ui, yi = u[t - 2 : t] * 1e6, y[t - 2 : t] * 1e6
        sol = ctrl.solve(ui, yi, np.zeros(2))
        assert sol.solved, (t, sol.status)
        if t < 80:  # the reference is slow: two windows
            ref = reference_deepc(u, y, 2, 12, ui, yi, np.zeros(2), **kw)
            assert sol.cost == pytest.approx(ref["cost"], rel=1e-6)


def test_a_weight_indefinite_in_other_units_is_refused():
    """R = diag(1e8, -1e-3): the smallest eigenvalue is tiny beside the largest, which a test
    relative to the largest eigenvalue let through; a negative weight is indefinite in any
    units and must be refused at construction (it ended "inaccurate" step after step)."""
    rng = np.random.default_rng(0)
    u, y = rng.normal(size=(80, 2)), rng.normal(size=(80, 1))
    with pytest.raises(ValueError, match="R must be positive semidefinite"):
        DeePC(u, y, T_ini=2, horizon=5, R=np.diag([1e8, -1e-3]), codegen=False)
    with pytest.raises(ValueError, match="Q must be positive semidefinite"):
        DeePC(u, u, T_ini=2, horizon=5, Q=[[1e8, 1.0], [1.0, 1e-9]], codegen=False)  # det < 0
    DeePC(u, y, T_ini=2, horizon=5, R=np.diag([1e8, 1e-8]), codegen=False)  # PSD: accepted


def test_row_space_of_rows_with_huge_or_tiny_entries():
    """Rows of size 1e160 or 1e-200 (their norm overflows or underflows when squared): the
    row space is the same as at unit scale (one row is the sum of the two others)."""
    from deepc_casadi.problem import row_space_basis

    X = np.random.default_rng(1).normal(size=(3, 6))
    X[2] = X[0] + X[1]
    V1 = row_space_basis(X, 1e-10)
    for s in (1e160, 1e-200):
        Vs = row_space_basis(X * np.array([[s], [1.0], [s]]), 1e-10)
        assert Vs.shape == (6, 2)
        np.testing.assert_allclose(Vs @ Vs.T, V1 @ V1.T, atol=1e-10)
