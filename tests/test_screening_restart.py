"""A step's first working set drops the previous row multipliers when the active set moves.

On the zoo's replayed ℓ1 windows (an active set that moves by half its rows from one step to
the next) proxqp took up to 4x the iterations when warm-started from the previous step's row
multipliers; on the paper system's closed loop (5 of 54 rows move) they save iterations. The
tests: which warm start the first set gets, step by step, against the rule (active rows of
the last two starting solutions compared), and that every answer is the optimum (Clarabel).
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from deepc_casadi.backends.proxqp import ProxQPBackend
from deepc_casadi.backends.screening import ScreenedBackend, _active

N, ROWS = 6, 40


class _Recording(ProxQPBackend):
    """proxqp, keeping the warm start of every working-set solve."""

    def __init__(self, log: list) -> None:
        super().__init__({})
        self.log = log

    def setup_and_solve(self, P, q, A, b, C, l, u, warm=None):
        self.log.append(None if warm is None else tuple(np.array(v) for v in warm))
        return super().setup_and_solve(P, q, A, b, C, l, u, warm)


def _problem():
    """``min ½|x|² + qᵀx`` with ``|G x| <= 1`` (40 screenable two-sided rows, 6 variables)."""
    rng = np.random.default_rng(5)
    G = rng.normal(size=(ROWS, N))
    P = sp.csc_matrix(np.eye(N))
    return P, sp.csc_matrix((0, N)), sp.csc_matrix(G), -np.ones(ROWS), np.ones(ROWS), G, rng


def _optimum(G, q):
    x = cp.Variable(N)
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(x) + q @ x), [cp.abs(G @ x) <= 1])
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    return x.value


def _run(restart: float, qs, hints=None):
    P, A, C, lo, hi, G, _ = _problem()
    sets: list = []
    be = ScreenedBackend(
        lambda rows, bounded=False: _Recording(sets if rows is not None else []),
        np.arange(ROWS),
        sizes=(16, 24, 32),
        restart=restart,
    )
    be.setup(P, np.zeros(N), A, np.zeros(0), C, lo, hi)
    firsts, actives = [], []
    for k, q in enumerate(qs):
        sets.clear()
        if hints is not None and k and hints[k] is not None:
            be.predict(*hints[k](be._prev))
        res = be.solve(P, False, q, np.zeros(0), lo, hi)
        assert res.ok, res.status
        np.testing.assert_allclose(res.x, _optimum(G, q), atol=1e-6)
        firsts.append(sets[0] if sets else None)
        actives.append(_active(res.w))
    return firsts, actives


def test_the_first_set_starts_without_multipliers_exactly_when_the_active_set_moved():
    """Steps 0-2 the same cost (no move), then two others: the rule compares the active rows
    of the solutions steps k-1 and k-2 ended with (more than 25 % moved: restart)."""
    _, _, _, _, _, _, rng = _problem()
    d1, d2, d3 = (rng.normal(size=N) for _ in range(3))
    qs = [-8 * d1, -8 * d1, -8 * d1, -8 * d2, -8 * d3, -8 * d3]
    firsts, act = _run(0.25, qs)
    pairs = zip(act[1:], act[:-1], strict=True)
    moved = [np.count_nonzero(a ^ b) / max(np.count_nonzero(a), 1) for a, b in pairs]
    # the premise: the cost's direction moves the active set, its repetition does not
    assert moved[0] == moved[1] == 0.0 and moved[2] > 0.25 and moved[3] > 0.25, moved
    for k in range(1, len(qs)):
        warm = firsts[k]
        assert warm is not None, k  # a working set was solved with a warm start
        restart = k >= 2 and moved[k - 2] > 0.25
        if restart:
            assert not np.any(warm[2]), k
        else:
            # the previous solution's multipliers on the set's rows: not all zero
            assert np.any(np.abs(warm[2]) > 1e-6), k
    assert sum(k >= 2 and moved[k - 2] > 0.25 for k in range(len(qs))) >= 2


def test_restart_inf_keeps_the_previous_multipliers_at_every_step():
    """(Its sixth step solves the full problem, which proxsuite 0.8.0 calls primal infeasible
    with its infeasibility test on, cold or warm without multipliers, although the origin is
    feasible: the screening switches the test off there, and the step is the optimum.)"""
    _, _, _, _, _, _, rng = _problem()
    qs = [-8 * rng.normal(size=N) for _ in range(6)]
    firsts, _ = _run(np.inf, qs)
    assert all(w is not None and np.any(np.abs(w[2]) > 1e-6) for w in firsts[1:])


def test_the_prediction_decides_when_there_is_one():
    """Same costs as above. A prediction that keeps the previous point (nothing violated, no
    multiplier flipped) keeps the multipliers where the last step moved; one that flips every
    active multiplier drops them where it did not."""
    _, _, _, _, _, _, rng = _problem()
    d1, d2, d3 = (rng.normal(size=N) for _ in range(3))
    qs = [-8 * d1, -8 * d1, -8 * d1, -8 * d2, -8 * d3, -8 * d3]

    def keep(prev):
        return prev

    def flip(prev):
        return prev[0], prev[1], -prev[2]

    firsts, _ = _run(0.25, qs, [None, keep, flip, keep, keep, flip])
    for k, flipped in ((1, False), (2, True), (3, False), (4, False), (5, True)):
        assert (not np.any(firsts[k][2])) == flipped, k
