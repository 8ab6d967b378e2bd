"""Active-set steps from the reused active set when its own KKT point fails.

On linear-3x3's closed loop (2 of 174 active rows move per step) the previous step's set
alone answered 3 of 40 steps, with up to four primal-dual active-set steps 36; on noisy
cases whose set moves by dozens of rows the steps are not taken (``REPAIR_MAX_MOVE``): they
seldom settle and each costs a factorization. The tests: the steps find a box QP's optimum
(closed form) from a guess one row off, the move cap refuses a guess far off, and in the
closed loop the answers with and without the steps are the same optimum.
"""

from __future__ import annotations

import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.polish import ActiveSetPolisher
from deepc_casadi.step import REUSED
from plants import zoo

N = 10


def _box():
    """``min ½|x - c|²`` with ``0 <= x <= 1``: the optimum is ``clip(c, 0, 1)``, its active
    rows those where ``c`` lies outside."""
    rng = np.random.default_rng(4)
    c = rng.uniform(-1.0, 2.0, N)
    P, q = np.eye(N), -c
    C = np.eye(N)
    lo, hi = np.zeros(N), np.ones(N)
    unit = (np.arange(N), np.arange(N), np.ones(N))
    pol = ActiveSetPolisher(np.zeros((0, N)), C, unit)
    return pol, P, q, lo, hi, c


def _guess(c, wrong: int):
    up, dn = c > 1.0, c < 0.0
    inside = np.flatnonzero(~(up | dn))
    assert inside.size >= wrong  # the premise: rows to make wrong
    up = up.copy()
    up[inside[:wrong]] = True  # rows wrongly taken active on their upper bound
    return up, dn


def test_one_step_finds_the_optimum_from_a_guess_one_row_off():
    pol, P, q, lo, hi, c = _box()
    guess = _guess(c, 1)
    assert pol.from_guess(P, q, np.zeros(0), lo, hi, 0, guess, steps=0) is None
    out = pol.from_guess(P, q, np.zeros(0), lo, hi, 0, guess, steps=3, max_move=0.1)
    assert out is not None, pol.last_reason
    np.testing.assert_allclose(out[0], np.clip(c, 0.0, 1.0), atol=1e-12)


def test_the_move_cap_refuses_a_guess_far_off():
    pol, P, q, lo, hi, c = _box()
    guess = _guess(c, 4)
    n_rows = int(np.count_nonzero(guess[0]) + np.count_nonzero(guess[1]))
    assert 4 > 0.1 * n_rows  # the premise: more rows to move than the cap allows
    assert pol.from_guess(P, q, np.zeros(0), lo, hi, 0, guess, steps=3, max_move=0.1) is None
    assert "active-set steps" not in pol.last_reason  # refused before any step
    out = pol.from_guess(P, q, np.zeros(0), lo, hi, 0, guess, steps=3)
    assert out is not None, pol.last_reason
    np.testing.assert_allclose(out[0], np.clip(c, 0.0, 1.0), atol=1e-12)


@pytest.mark.slow
def test_the_closed_loop_answers_are_the_same_with_and_without_the_steps():
    """linear-3x3's ℓ1 closed loop, driven by the controller with the steps: each window
    solved by both, the costs equal, and more steps answered by the reused set with them."""
    case = zoo.build("linear-3x3")
    ctrls = [DeePC(**case.deepc_kwargs("l1"), solver="proxqp") for _ in range(2)]
    ctrls[1].settings.reuse_repair_steps = 0
    A, B, C, _ = case.plant.matrices
    Ti, steps = case.T_ini, 20
    x = np.asarray(case.x0, dtype=float).copy()
    rng = np.random.default_rng(3)
    us, ys = np.zeros((steps + Ti, case.m)), np.zeros((steps + Ti, case.p))
    reused = [0, 0]
    for t in range(steps + Ti):
        ys[t] = C @ x
        if case.noise is not None:
            ys[t] += case.noise.sample(1, case.p, case.plant.dt, rng)[0]
        if t >= Ti:
            w = (us[t - Ti : t], ys[t - Ti : t], case.reference_at(t - Ti))
            sols = [c.solve(*w) for c in ctrls]
            assert all(s.ok for s in sols), [s.status for s in sols]
            assert sols[0].cost == pytest.approx(sols[1].cost, rel=1e-9, abs=1e-12)
            reused = [
                r + (s.info.get("solver") == REUSED) for r, s in zip(reused, sols, strict=True)
            ]
            us[t] = sols[0].u[0]
        x = A @ x + B @ us[t]
    assert reused[0] > reused[1] + 5, reused


def test_tiny_windows_pace_the_reuse_and_answer_as_without_it():
    """rocket-like's closed loop is answered by the ℓ1 limit of its tiny windows, before the
    row screening that would use the reuse's prediction: the reuse is paced (tried on fewer
    steps than there are), and every step has the cost of a controller without the reuse."""
    case = zoo.build("rocket-like")
    ctrl = DeePC(**case.deepc_kwargs("l1"))
    plain = DeePC(**case.deepc_kwargs("l1"))
    plain.reuse_active_set = False
    tried, steps = [0], 16

    def policy(k, window):
        sol, ref = ctrl.solve(*window), plain.solve(*window)
        assert sol.solved and ref.solved, (sol.status, ref.status)
        assert sol.cost == pytest.approx(ref.cost, rel=1e-9)
        tried[0] += sol.info["times"].get("kkt_reuse", 0.0) > 0.0
        return sol.u[0]

    zoo.closed_loop(case, steps, policy)
    st = ctrl.settings
    assert tried[0] <= st.reuse_max_misses + steps // st.reuse_retry_every + 1, tried[0]
