"""The working sets' equilibration (deepc_casadi/backends/scaling.py) against unscaled solves."""

import cvxpy as cp
import numpy as np
import pytest
import scipy.sparse as sp

from deepc_casadi.backends.proxqp import ProxQPBackend
from deepc_casadi.backends.scaling import Equilibration
from deepc_casadi.backends.screening import ScreenedBackend


def _badly_scaled_qp(
    seed: int, n: int = 10, n_eq: int = 2, n_in: int = 30, nonneg: int = 0, width: float = 0.1
):
    """A feasible convex QP whose columns and rows span four decades of scale; with
    ``nonneg``, rows ``x_j >= 0`` of the first ``nonneg`` variables follow the others."""
    rng = np.random.default_rng(seed)
    S = np.diag(10.0 ** rng.uniform(-2, 2, n))
    F = rng.normal(size=(n, n))
    P = S @ (F @ F.T + 0.1 * np.eye(n)) @ S
    P = 0.5 * (P + P.T)
    q = S @ rng.normal(size=n) * 10.0
    A = rng.normal(size=(n_eq, n)) @ S
    C = np.diag(10.0 ** rng.uniform(-3, 3, n_in)) @ rng.normal(size=(n_in, n)) @ S
    x0 = np.linalg.solve(S, rng.normal(size=n))  # a feasible point
    x0[:nonneg] = np.abs(x0[:nonneg])
    b = A @ x0
    slack = np.abs(C @ x0) * width + 1e-3
    lo, hi = C @ x0 - slack, C @ x0 + slack
    lo[::3] = -np.inf  # one-sided rows too
    C = np.vstack([C, np.eye(n)[:nonneg]])
    lo = np.concatenate([lo, np.zeros(nonneg)])
    hi = np.concatenate([hi, np.full(nonneg, np.inf)])
    return P, q, A, b, C, lo, hi


def _clarabel(P, q, A, b, C, lo, hi):
    x = cp.Variable(P.shape[0])
    cons = [A @ x == b]
    fin_hi, fin_lo = np.isfinite(hi), np.isfinite(lo)
    cons += [C[fin_hi] @ x <= hi[fin_hi], C[fin_lo] @ x >= lo[fin_lo]]
    cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, cp.psd_wrap(P)) + q @ x), cons).solve(
        solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10
    )
    return x.value


def test_equilibration_evens_the_kkt_matrix():
    """After the Ruiz passes every row of the scaled KKT matrix has an inf-norm near 1,
    where the unscaled one spans many octaves."""
    P, _, A, _, C, _, _ = _badly_scaled_qp(0)
    eq = Equilibration.of(P, A, C)
    n, k = P.shape[0], A.shape[0] + C.shape[0]
    E = np.vstack([A, C])
    K = np.block([[P, E.T], [E, np.zeros((k, k))]])
    d = np.concatenate([eq.D, eq.e, eq.E])
    Ks = d[:, None] * K * d[None, :]
    norms = np.abs(Ks).max(axis=1)
    assert np.abs(K).max(axis=1).max() / np.abs(K).max(axis=1).min() > 1e4
    assert norms.max() < 1.01 and norms.min() > 0.5, (norms.min(), norms.max())
    assert eq.p_max == pytest.approx(np.abs(Ks[:n, :n]).max())


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_scaled_working_set_answers_the_unscaled_one(seed):
    """A working set (some variables, some rows) of the whole QP's equilibration, solved
    scaled and mapped back: the optimum of the unscaled set (Clarabel), multipliers that
    make the unscaled KKT system stationary with the right signs; warm-started at that
    answer mapped into the scaled variables, proxqp stops at once."""
    P, q, A, b, C, lo, hi = _badly_scaled_qp(seed)
    eq = Equilibration.of(P, A, C)
    rng = np.random.default_rng(seed)
    cols = np.sort(rng.choice(P.shape[0], 8, replace=False))
    rows = np.sort(rng.choice(C.shape[0], 20, replace=False))
    # the set keeps the other variables at their feasible-point values in b and the bounds:
    # any fixed values give a QP of the set; 0 keeps it simple
    Pw, qw, Aw, Cw = P[np.ix_(cols, cols)], q[cols], A[:, cols], C[np.ix_(rows, cols)]
    # the set's own right-hand sides around a feasible point of its variables (the
    # equilibration depends on the matrices only)
    x0 = np.linalg.lstsq(
        Cw, 0.5 * (np.where(np.isfinite(lo[rows]), lo[rows], hi[rows]) + hi[rows]), rcond=None
    )[0]
    b = Aw @ x0
    half = 0.1 * np.abs(Cw @ x0) + 1e-3
    lw, hw = Cw @ x0 - half, Cw @ x0 + half
    lw[::3] = -np.inf
    x_ref = _clarabel(Pw, qw, Aw, b, Cw, lw, hw)
    sc = eq.for_set(cols, rows, qw)
    *sqp, _ = sc.scale(Pw, qw, Aw, b, Cw, lw, hw, None)
    be = ProxQPBackend({"preconditioner": False})
    res = sc.unscale(be.setup_and_solve(*sqp))
    assert res.ok, res.status
    scale_x = 1.0 + np.abs(x_ref).max()
    np.testing.assert_allclose(res.x, x_ref, atol=1e-5 * scale_x)
    grad = Pw @ res.x + qw
    resid = grad + Aw.T @ res.y + Cw.T @ res.w
    assert np.abs(resid).max() <= 1e-6 * (1.0 + np.abs(grad).max())
    assert np.all(res.w[~np.isfinite(hw)] <= 1e-9 * (1 + np.abs(res.w).max()))
    *sqp, warm = sc.scale(Pw, qw, Aw, b, Cw, lw, hw, (res.x, res.y, res.w))
    again = be.setup_and_solve(*sqp, warm)
    assert again.ok and again.iterations <= 2, again.iterations


def test_screening_with_scaled_sets_gives_the_optimum():
    """The screening with ``scale=True`` on a QP of rows and columns over four decades with
    variables ``x_j >= 0`` to fix, for new linear costs: every answer is the optimum of the
    whole QP (Clarabel), as without scaling, and working sets answer some steps."""
    n_in = 60
    P, q, A, b, C, lo, hi = _badly_scaled_qp(4, n_in=n_in, nonneg=4, width=3.0)
    screen = np.arange(n_in)
    lo2, hi2 = lo.copy(), hi.copy()
    one = ~np.isfinite(lo2[:n_in])  # the screened rows are two-sided
    lo2[:n_in][one] = hi2[:n_in][one] - 1e3 * (1 + np.abs(hi2[:n_in][one]))

    def factory(scaled):
        # the full problem's backend (rows None) equilibrates itself, as in make_backend
        return lambda rows, bounded=False: ProxQPBackend(
            {"preconditioner": rows is None or not scaled}
        )

    backends = {
        s: ScreenedBackend(factory(s), screen, sizes=(24, 32, 40), scale=s) for s in (False, True)
    }
    Ps, As, Cs = sp.csc_matrix(P), sp.csc_matrix(A), sp.csc_matrix(C)
    rng = np.random.default_rng(5)
    for be in backends.values():
        be.setup(Ps, q, As, b, Cs, lo2, hi2)
    sets = []
    for k in range(5):
        qk = q * (1.0 + 0.3 * rng.normal(size=q.size))
        x_ref = _clarabel(P, qk, A, b, C, lo2, hi2)
        for s, be in backends.items():
            res = be.solve(Ps, False, qk, b, lo2, hi2)
            assert res.ok, (s, k, res.status)
            np.testing.assert_allclose(res.x, x_ref, atol=1e-5 * (1 + np.abs(x_ref).max()))
            grad = P @ res.x + qk
            resid = grad + A.T @ res.y + C.T @ res.w  # the multipliers of the whole QP
            assert np.abs(resid).max() <= 1e-6 * (1 + np.abs(grad).max()), (s, k)
            if k and s:
                sets.append("full" not in be.last_info)
    assert any(sets), "no step of the scaled screening was answered by a working set"
    assert backends[True]._eq is not None and backends[False]._eq is None


@pytest.mark.parametrize(
    "p_max, q_size, scaled",
    [(1e-3, 1e-4, True), (1.0, 0.5, False), (1.0, 5.0, False), (0.2, 0.3, False), (1.0, 1e3, True)],
)
def test_cost_scale_only_when_far_from_one(p_max, q_size, scaled):
    """A set's cost scale is ``1 / max(|DPD|, |Dq|)`` when that is at least COST_SCALE_FROM
    away from 1 and 1 otherwise (both sides of 1, the Hessian's and the cost's part)."""
    import dataclasses

    from deepc_casadi.backends import scaling

    P, _, A, _, C, _, _ = _badly_scaled_qp(5)
    eq = dataclasses.replace(Equilibration.of(P, A, C), p_max=p_max)
    cols, rows = np.arange(4), np.arange(6)
    qw = np.full(4, q_size) / eq.D[cols]  # |D q| = q_size on every variable
    c_full = 1.0 / max(p_max, q_size)
    sc = eq.for_set(cols, rows, qw)
    far = not (1.0 / scaling.COST_SCALE_FROM < c_full < scaling.COST_SCALE_FROM)
    assert far == scaled, c_full  # the cases are on the sides they are meant for
    assert sc.c == pytest.approx(c_full if scaled else 1.0, rel=1e-12)
