"""The ℓ1 limit of a small window (deepc_casadi/tiny.py): homogeneous, optimal for its LP
(checked by cvxpy on the unscaled LP), and the active set it gives certifies the windows
the solvers' absolute tolerances cannot see."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.step import TINY
from deepc_casadi.tiny import l1_limit, window_scale
from plants import zoo


def _params(ctrl, window):
    u_ini, y_ini, y_ref = window
    sl = ctrl.spec.param_slices()
    p = np.zeros(ctrl.spec.n_params)
    p[sl["u_ini"]], p[sl["y_ini"]], p[sl["y_ref"]] = (
        u_ini.reshape(-1),
        y_ini.reshape(-1),
        y_ref.reshape(-1),
    )
    p[sl["lambda_g"]], p[sl["lambda_y"]] = ctrl.lambda_g, ctrl.lambda_y
    return p, sl


def test_the_limit_is_homogeneous_and_optimal():
    case = zoo.build("tiny-windows")
    ctrl = DeePC(**case.deepc_kwargs("l1"))
    s = ctrl.spec
    window = case.windows[2]
    p, sl = _params(ctrl, window)
    g, side, _ = l1_limit(s, p, sl)
    g2, side2, _ = l1_limit(s, 1e3 * p * np.r_[np.ones(p.size - 2), 1e-3, 1e-3], sl)
    np.testing.assert_allclose(g2, 1e3 * g, rtol=1e-6, atol=1e-9 * np.abs(g2).max())
    np.testing.assert_array_equal(side, side2)
    # Clarabel's value of the same LP (y_ref = 0 here), at unit scale: at the window's own
    # (1e-5) the interior-point solvers stop 9 % above it, their tolerances being absolute
    al = np.abs(p[sl["y_ini"]]).max()
    gv, sv = cp.Variable(s.Nc), cp.Variable(s.Yp.shape[0])
    cons = [s.Up @ gv == p[sl["u_ini"]] / al, s.Yp @ gv - sv == p[sl["y_ini"]] / al]
    obj = ctrl.lambda_g * cp.norm1(gv) + ctrl.lambda_y * cp.norm1(sv)
    ref = al * cp.Problem(cp.Minimize(obj), cons).solve(solver="CLARABEL")
    sigma = s.Yp @ g - p[sl["y_ini"]]
    ours = ctrl.lambda_g * np.abs(g).sum() + ctrl.lambda_y * np.abs(sigma).sum()
    assert ours == pytest.approx(ref, rel=1e-6)
    assert np.all(
        side[np.abs(g) > 1e-9 * np.abs(g).max()] == np.sign(g[np.abs(g) > 1e-9 * np.abs(g).max()])
    )


def test_a_zero_past_window_has_the_zero_limit_unless_the_reference_pulls():
    """A zero past window with no reference: the limit is g = 0 with nothing tight, and the
    controller answers it from there with cost 0 (the closed form: g = 0 costs nothing and no
    cost is negative); a reference that makes an LP cost negative: no limit (the LP with a
    zero right-hand side may be unbounded). Scales are relative to the channels'."""
    case = zoo.build("at-rest", offsets=(0.0,))
    ctrl = DeePC(**case.deepc_kwargs("l1"))
    p, sl = _params(ctrl, case.windows[0])
    g, side, sigma_side = l1_limit(ctrl.spec, p, sl)
    assert not g.any() and not side.any() and not sigma_side.any()
    sol = ctrl.solve(*case.windows[0])
    assert sol.status == "solved" and sol.info["solver"] == TINY
    assert sol.cost == pytest.approx(0.0, abs=1e-12) and np.abs(sol.u).max() <= 1e-12
    p[sl["y_ref"]] = 1e3
    assert np.any(_limit_lp(ctrl, p, sl)[0] < 0.0)  # the reference makes a cost negative
    assert l1_limit(ctrl.spec, p, sl) is None
    sc = (np.ones(ctrl.spec.m), np.full(ctrl.spec.p, 1e-9))
    p[sl["y_ini"]] = 1e-12
    assert window_scale(p, sl, *sc) == pytest.approx(1e-3)


@pytest.mark.parametrize("k", [0, 1])
def test_tiny_windows_are_answered_from_the_limit(k):
    case = zoo.build("tiny-windows")
    sol = DeePC(**case.deepc_kwargs("l1")).solve(*case.windows[k])
    assert sol.status == "solved" and sol.info["solver"] == TINY
    assert sol.info["times"]["l1_limit"] > 0.0


def _limit_lp(ctrl, p, sl):
    """The limit LP written out (``g = g⁺ - g⁻``, ``σ = σ⁺ - σ⁻``, unit scale): costs,
    equality matrix and right-hand side, and the window's scale."""
    s = ctrl.spec
    kq, kr = np.kron(np.eye(s.N), s.Q), np.kron(np.eye(s.N), s.R)
    d = -2.0 * (s.Yf.T @ (kq @ p[sl["y_ref"]]) + s.Uf.T @ (kr @ p[sl["u_ref"]]))
    ks = s.Yp.shape[0]
    c = np.r_[ctrl.lambda_g + d, ctrl.lambda_g - d, np.full(2 * ks, ctrl.lambda_y)]
    Z, I = np.zeros((s.Up.shape[0], 2 * ks)), np.eye(ks)
    A = np.block([[s.Up, -s.Up, Z], [s.Yp, -s.Yp, -I, I]])
    rhs = np.r_[p[sl["u_ini"]], p[sl["y_ini"]]]
    al = np.abs(rhs).max() or 1.0  # a zero window stays zero
    return c, A, rhs / al, al, d


def test_the_kept_model_answers_as_a_new_one_and_is_dropped_by_reset():
    """The limit from the model kept between calls (costs and window changed, the last basis
    kept) has the value of scipy's linprog on the same LP, call after call; the same window
    twice takes no simplex iteration; reset drops the model; other data build a new one."""
    from scipy.optimize import linprog

    from deepc_casadi.tiny import L1Limit

    case = zoo.build("tiny-windows")
    ctrl = DeePC(**case.deepc_kwargs("l1"))
    s = ctrl.spec
    limit = L1Limit()
    rng = np.random.default_rng(0)
    for k, window in enumerate(case.windows):
        p, sl = _params(ctrl, window)
        # a reference whose pull changes the LP's costs by up to half of λ_g (bounded)
        p[sl["y_ref"]] = rng.normal(size=p[sl["y_ref"]].size)
        pull = np.abs(_limit_lp(ctrl, p, sl)[4]).max()
        p[sl["y_ref"]] *= 0.5 * k / (len(case.windows) - 1) * ctrl.lambda_g / pull
        g, _, _ = limit(s, p, sl)
        c, A, rhs, al, d = _limit_lp(ctrl, p, sl)
        ref = linprog(c, A_eq=A, b_eq=rhs, method="highs")
        assert ref.status == 0
        sigma = s.Yp @ g - p[sl["y_ini"]]
        value = ctrl.lambda_g * np.abs(g).sum() + d @ g + ctrl.lambda_y * np.abs(sigma).sum()
        assert value == pytest.approx(al * ref.fun, rel=1e-9)
    kept = limit._highs
    limit(s, p, sl)
    assert limit._highs is kept and kept.getInfo().simplex_iteration_count == 0
    limit.reset()
    assert limit._highs is None
    limit(s, p, sl)
    other = DeePC(**zoo.build("tiny-windows", seed=5).deepc_kwargs("l1")).spec
    limit(other, p, sl)
    assert limit._highs is not kept and np.array_equal(limit._data[0], other.Up)
