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


def test_a_zero_past_window_has_no_limit_and_scales_are_relative():
    case = zoo.build("at-rest", offsets=(0.0,))
    ctrl = DeePC(**case.deepc_kwargs("l1"))
    p, sl = _params(ctrl, case.windows[0])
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
