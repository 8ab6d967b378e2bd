"""Working sets whose warm start is feasible run without proxsuite's primal infeasibility test.

On unstable-2x2's replayed ℓ1 windows proxsuite called 4 of 12 working sets primal
infeasible after 10-25 iterations although their warm start satisfied every row (a linear
program finds a feasible point too); each such step then solved the full dual (377-1130
iterations). The tests: the switch does what it says on a QP that is infeasible and on one
that is not (closed form), the feasibility test of a warm start, and on those windows no set
with a feasible start ends "infeasible", every step is certified (the reference's KKT
certificate) at DAQP's cost.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize as so
import scipy.sparse as sp
from test_zoo import _certificate

from deepc_casadi import DeePC
from deepc_casadi.backends.proxqp import ProxQPBackend
from deepc_casadi.backends.screening import ScreenedBackend
from plants import zoo

from reference import COST_AGREEMENT_RTOL


def _qp(C: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """``min ½|x|² - 3·sum(x)`` with rows ``lo <= Cx <= hi``."""
    n = C.shape[1]
    P = sp.csc_matrix(np.eye(n))
    return P, -3.0 * np.ones(n), sp.csc_matrix((0, n)), np.zeros(0), sp.csc_matrix(C), lo, hi


def test_the_switch_turns_the_primal_infeasibility_test_off_and_on():
    """``x >= 0`` and ``x1 + x2 <= -1``: infeasible. With the test on proxsuite says so; off,
    it runs to its iteration limit and claims nothing. A feasible QP (``x1 + x2 <= 2``,
    optimum ``x = (1, 1)`` with multiplier 2 by the closed form) solves the same either way."""
    inf = np.inf
    C = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    bad = _qp(C, np.array([0.0, 0.0, -inf]), np.array([inf, inf, -1.0]))
    be = ProxQPBackend({"max_iter": 30})
    be.detect_primal_infeasibility(True)
    res = be.setup_and_solve(*bad)
    assert res.no_optimum and not res.ok and "PRIMAL_INFEASIBLE" in res.status
    be.detect_primal_infeasibility(False)
    res = be.setup_and_solve(*bad)
    assert not res.no_optimum and not res.ok and res.iterations == 30
    good = _qp(C, np.array([0.0, 0.0, -inf]), np.array([inf, inf, 2.0]))
    for on in (True, False):
        be.detect_primal_infeasibility(on)
        res = be.setup_and_solve(*good)
        assert res.ok and res.x == pytest.approx([1.0, 1.0], abs=1e-8)
        # stationarity x - 3 + w3 = 0: w3 = 2, the bounds x >= 0 inactive
        assert res.w == pytest.approx([0.0, 0.0, 2.0], abs=1e-7)


def test_a_warm_start_is_feasible_only_when_it_satisfies_every_row_and_equality():
    rng = np.random.default_rng(3)
    C, A = rng.standard_normal((6, 4)), rng.standard_normal((1, 4))
    x = rng.standard_normal(4)
    lo, hi = C @ x - 1.0, C @ x + 1.0
    be = ScreenedBackend(lambda rows, bounded=False: ProxQPBackend(), np.arange(6))
    qp = (np.eye(4), np.zeros(4), A, A @ x, C, lo, hi)
    warm = (x, np.zeros(1), np.zeros(6))
    assert be._feasible_start(qp, warm)
    assert not be._feasible_start(qp, (x + 10.0, *warm[1:]))  # rows violated
    off_eq = (np.eye(4), np.zeros(4), A, A @ x + 1.0, C, lo, hi)
    assert not be._feasible_start(off_eq, warm)  # the equality violated
    # no warm start: the origin is the point tested
    assert be._feasible_start(qp, None) == bool(np.all(lo <= 0) and np.all(hi >= 0))


def test_unstable_2x2_sets_with_a_feasible_start_are_never_called_infeasible():
    """The replayed windows where proxsuite's test fired: every set whose warm start is
    feasible (a linear program agrees that the set is feasible) ends solved or short of its
    iteration limit, never "infeasible"; every step is certified (the reference's KKT
    certificate) at DAQP's cost."""
    case = zoo.build("unstable-2x2")
    ctrl = DeePC(**case.deepc_kwargs("l1"), solver="proxqp")
    inner = ctrl._backends[0][0]
    inner = getattr(inner, "inner", inner)
    assert isinstance(inner, ScreenedBackend)
    sets = []
    solve_qp = inner._solve_qp

    def recorded(be, qp, warm):
        res = solve_qp(be, qp, warm)
        sets.append((inner._feasible_start(qp, warm), qp, res))
        return res

    inner._solve_qp = recorded
    other = DeePC(**case.deepc_kwargs("l1"), solver="daqp")
    for window in zoo.replay_windows(case, 12):
        sol = ctrl.solve(*window)
        assert sol.status == "solved", sol.status
        # the reference's own KKT certificate (its data of the problem, its multiplier
        # search; cvxpy's solvers answer some of these windows only "inaccurate"), at 1e-7:
        # on the window of cost 2e6 its stationarity residual is 5e-9 of its gradient scale
        # for DAQP's answer too; and the same cost from DAQP, an active-set method
        assert _certificate(case, "l1", window, sol, tol=1e-7)["ok"]
        ref = other.solve(*window)
        assert ref.status == "solved"
        assert sol.cost == pytest.approx(ref.cost, rel=COST_AGREEMENT_RTOL, abs=1e-9)
    feasible = [(qp, res) for ok, qp, res in sets if ok]
    assert feasible
    for _, res in feasible:
        assert not res.no_optimum, res.status
    # the feasibility test agrees with an independent LP on each set (rows only: no equalities)
    for qp, _ in feasible[:6]:
        _, _, A, _, C, lo, hi = qp
        assert A.shape[0] == 0
        fin_u, fin_l = hi < 1e19, lo > -1e19
        lp = so.linprog(
            np.zeros(C.shape[1]),
            A_ub=np.vstack([C[fin_u], -C[fin_l]]),
            b_ub=np.concatenate([hi[fin_u], -lo[fin_l]]),
            bounds=(None, None),
            method="highs",
        )
        assert lp.status == 0
