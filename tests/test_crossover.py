"""The working sets' crossover (deepc_casadi/backends/crossover.py): a loose proxqp solve
settled by active-set steps, against independent optima (Clarabel, tests/reference.py)."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.backends.crossover import Crossover, settle
from deepc_casadi.backends.proxqp import ProxQPBackend
from plants import zoo

from reference import COST_AGREEMENT_RTOL, reference_deepc


def _lp_like_qp(seed: int, n: int = 12, n_in: int = 40):
    """``min ½ε|x|² + cᵀx`` over a box of random rows (an LP-like QP: a vertex optimum
    with many active rows), feasible at 0."""
    rng = np.random.default_rng(seed)
    P = 1e-3 * np.eye(n)
    q = rng.normal(size=n)
    C = rng.normal(size=(n_in, n))
    lo, hi = -rng.uniform(0.5, 2.0, n_in), rng.uniform(0.5, 2.0, n_in)
    A, b = np.zeros((0, n)), np.zeros(0)
    return P, q, A, b, C, lo, hi


def _clarabel(P, q, C, lo, hi):
    x = cp.Variable(P.shape[0])
    cons = [C @ x <= hi, C @ x >= lo]
    cp.Problem(cp.Minimize(0.5 * cp.quad_form(x, P) + q @ x), cons).solve(
        solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11
    )
    return x.value


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_settled_loose_answer_is_the_optimum(seed):
    """A loose proxqp answer (eps 1e-3) settled by the corrections: the optimum (Clarabel),
    right-signed multipliers that make the KKT system stationary."""
    qp = _lp_like_qp(seed)
    P, q, A, b, C, lo, hi = qp
    be = ProxQPBackend({"eps_abs": 1e-3})
    loose = be.setup_and_solve(*qp)
    out = settle(qp, loose.x, loose.w, steps=20)
    assert out is not None
    x, y, w = out
    x_ref = _clarabel(P, q, C, lo, hi)
    np.testing.assert_allclose(x, x_ref, atol=1e-6 * (1 + np.abs(x_ref).max()))
    np.testing.assert_allclose(P @ x + q + C.T @ w, 0.0, atol=1e-9)
    Cx = C @ x
    assert np.all(w[w > 0] > 0) and np.all(np.abs(Cx[w > 1e-12] - hi[w > 1e-12]) < 1e-9)
    assert np.all(np.abs(Cx[w < -1e-12] - lo[w < -1e-12]) < 1e-9)


def test_settle_gives_up_when_its_steps_run_out():
    """From the empty active set (x = 0, w = 0) with no correction allowed, the KKT point
    of no active row violates rows: None, not a wrong answer."""
    qp = _lp_like_qp(0)
    n, n_in = qp[0].shape[0], qp[4].shape[0]
    assert settle(qp, np.zeros(n), np.zeros(n_in), steps=0) is None


def test_misses_make_the_crossover_rare_and_a_success_resets_them(monkeypatch):
    """After ``max_misses`` unsettled sets it is wanted every ``retry_every``-th set only;
    the backend's own tolerance is restored after each loose solve."""
    import deepc_casadi.backends.crossover as xo

    qp = _lp_like_qp(1)
    be = ProxQPBackend({})
    xc = Crossover(max_misses=2, retry_every=4)
    monkeypatch.setattr(xo, "settle", lambda *a, **k: None)
    wanted = []
    for _ in range(8):
        w = xc.wanted()
        wanted.append(w)
        if w:
            assert xc.solve(be, qp, None) is None
            assert be.options["eps_abs"] == 1e-9 and be._qp.settings.eps_abs == 1e-9
    # sets 1, 2 tried (missed), then only the 4th and 8th
    assert wanted == [True, True, False, True, False, False, False, True]
    monkeypatch.setattr(xo, "settle", settle)
    res = xc.solve(be, qp, None)
    assert res is not None and res.ok and xc.misses == 0


def _controller(case, reg, **xo):
    ctrl = DeePC(**case.deepc_kwargs(reg))
    inner = ctrl._backends[0][0]
    inner = getattr(inner, "inner", inner)
    inner.crossover = Crossover(**xo)
    return ctrl, inner


@pytest.mark.parametrize("name", ["unstable-2x2", "pulley", "oscillating-masses"])
def test_zoo_windows_with_the_crossover_are_certified_and_optimal(name):
    """The ℓ1 controller with the crossover (loose eps 1e-2: misses and fallbacks happen on
    unstable-2x2) on replayed windows: every step certified, its cost that of the cvxpy
    reference; on pulley and the oscillating masses steps answered by the crossover."""
    kw = {"T": 50} if name == "pulley" else {}
    case = zoo.build(name, **kw)
    ctrl, inner = _controller(case, "l1", eps_abs=1e-2, max_misses=100)
    settled = []
    for window in zoo.replay_windows(case, 3, seed=5):
        sol = ctrl.solve(*window)
        assert sol.status == "solved", sol.status
        settled.append(sol.info.get("solver_status") == "crossover")
        Q = np.diag(case.Q) if np.ndim(case.Q) == 1 else case.Q
        ref = reference_deepc(
            case.u, case.y, case.T_ini, case.horizon, *window, Q=Q, R=case.R,
            lambda_g=case.lambda_g["l1"], lambda_y=case.lambda_y, reg_g="l1",
            reg_y=case.reg_y, u_min=case.u_min, u_max=case.u_max, y_min=case.y_min,
            y_max=case.y_max,
        )  # fmt: skip
        assert sol.cost == pytest.approx(ref["cost"], rel=COST_AGREEMENT_RTOL, abs=1e-9)
    assert inner.crossover.seen > 0
    if name != "unstable-2x2":  # (there every set misses at eps 1e-2 and falls back)
        assert any(settled), "no step answered by the crossover"


def test_unsettled_sets_fall_back_and_stay_certified():
    """With no correction allowed and a very loose solve (eps 1), the crossover misses on
    unstable-2x2's sets: each falls back to the full-tolerance solve, every step is still
    certified."""
    case = zoo.build("unstable-2x2")
    ctrl, inner = _controller(case, "l1", eps_abs=1.0, steps=0, max_misses=100)
    for window in zoo.replay_windows(case, 3, seed=5):
        assert ctrl.solve(*window).status == "solved"
    assert inner.crossover.misses > 0


def test_an_infeasible_window_is_still_reported_infeasible():
    """infeasible-3x3 (ℓ1) with the crossover on: ``infeasible: …``, not solved."""
    case = zoo.build("infeasible-3x3")
    window = zoo.replay_windows(case, 1, seed=5)[0]
    ctrl, _ = _controller(case, "l1", eps_abs=1e-2, max_misses=100)
    sol = ctrl.solve(*window)
    assert sol.status.startswith("infeasible: "), sol.status


@pytest.mark.parametrize("name", ["at-rest", "tiny-windows"])
def test_near_zero_windows_with_the_crossover_pass_the_kkt_certificate(name):
    """The degenerate windows (a plant at rest, with offsets 0 to 1e-9; past windows of
    1e-9 to 1e-4) with the crossover on: certified, and the independent KKT certificate of
    tests/reference.py holds where it applies (not at offset 0, J = 0 exactly)."""
    from test_zoo import _certificate

    case = zoo.build(name)
    ctrl, _ = _controller(case, "l1", eps_abs=1e-2, max_misses=100)
    for k, window in enumerate(case.windows):
        sol = ctrl.solve(*window)
        assert sol.status == "solved", (k, sol.status)
        if name == "tiny-windows" or k:
            assert _certificate(case, "l1", window, sol)["ok"], k
