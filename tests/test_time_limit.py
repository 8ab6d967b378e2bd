"""The per-step time budget (``DeePC(time_limit=...)``): it stops further attempts, never a
certified answer. No timed assertions: the slow solver sleeps far longer than the budget."""

from __future__ import annotations

import functools
import sys
import time

import numpy as np
import pytest
from faults import FaultyBackend

from deepc_casadi import DeePC, clock
from deepc_casadi.backends import BackendResult


class _Slow:
    """Delegate to ``inner``, sleeping ``seconds`` in every solve; counts the calls."""

    def __init__(self, inner, seconds: float) -> None:
        self.inner, self.seconds, self.calls = inner, seconds, 0
        self.name = inner.name
        self.options = getattr(inner, "options", {})

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def solve(self, *args):
        self.calls += 1
        time.sleep(self.seconds)
        return self.inner.solve(*args)


def _slow_failing_primary(ctrl, seconds=0.02):
    """Primary: sleeps, then answers with an infeasibility certificate (never certifiable);
    fallback: counted."""
    made = {}

    def wrap(backend, k):
        if k == 0:
            made[0] = _Slow(FaultyBackend(backend, lambda i: "infeasible"), seconds)
            return made[0]
        made[1] = _Slow(backend, 0.0)
        return made[1]

    ctrl.wrap_backends(wrap)
    return made


@pytest.mark.parametrize("limit", [None, 0.002])
def test_time_limit_skips_the_fallback(paper_data, limit):
    """Once the budget is spent (here by a primary that sleeps 20 ms and fails), no fallback
    solver is started and the step says why; without a budget the fallback answers."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", time_limit=limit)
    ctrl.reuse_active_set = False
    made = _slow_failing_primary(ctrl)
    sol = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert made[0].calls == 1
    if limit is None:
        assert sol.solved and made[1].calls == 1
        assert "over_time_limit" not in sol.info
    else:
        assert not sol.solved and made[1].calls == 0
        assert sol.status.startswith("time limit of 0.002 s reached: ")
        assert sol.info["over_time_limit"]


class _Clock:
    """A clock that moves only when told to (and by 1 ns per reading): budgets then pass or
    not whatever the machine's load."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1e-9
        return self.t


class _SlowOnClock(_Slow):
    """As :class:`_Slow`, but its solve advances ``clock`` instead of sleeping."""

    def __init__(self, inner, seconds: float, clock: _Clock) -> None:
        super().__init__(inner, 0.0)
        self.advance, self.clock = seconds, clock

    def solve(self, *args):
        self.clock.t += self.advance
        return super().solve(*args)


def test_a_fallback_that_runs_out_of_the_budget_says_so(paper_data, monkeypatch):
    """The primary fails at once, the fallback spends the budget (30 ms of 10 ms on an
    injected clock) and fails too: the step's status names the time limit, as documented,
    instead of the fallback's own message alone."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", time_limit=0.01)
    ctrl.reuse_active_set = False
    fake = _Clock()
    monkeypatch.setattr(clock, "now", fake)
    made = {}

    def wrap(backend, k):
        faulty = FaultyBackend(backend, lambda i: "infeasible")
        made[k] = _SlowOnClock(faulty, 0.0 if k == 0 else 0.03, fake)
        return made[k]

    ctrl.wrap_backends(wrap)
    sol = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert made[0].calls == 1 and made[1].calls == 1
    assert not sol.solved
    assert sol.status.startswith("time limit of 0.01 s reached: "), sol.status


def test_a_late_certified_answer_is_kept(paper_data):
    """A primary that answers correctly but late is still a solved step, flagged late."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", time_limit=0.002)
    ctrl.reuse_active_set = False
    ref = DeePC(u, y, reg_g="l1", reg_y="l1", solver="daqp", fallback_solver=None)
    ctrl.wrap_backends(lambda b, k: _Slow(b, 0.02) if k == 0 else b)
    sol = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert sol.solved and sol.info["over_time_limit"]
    assert sol.cost == pytest.approx(ref.solve(u[10:12], y[10:12], [0.0, 0.0]).cost, rel=1e-8)


def test_time_limit_stops_the_screening_between_rounds(paper_data):
    """The ℓ1 row screening starts no second working set (and no full problem) after the
    deadline; with the budget removed again the same window is solved, as daqp solves it."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", fallback_solver=None)
    ctrl.reuse_active_set = False
    be = ctrl._backends[0][0].inner
    far = (u[400:402], y[400:402], [0.05, -0.05])
    assert ctrl.solve(u[10:12], y[10:12], [0.0, 0.0]).solved
    ctrl.time_limit = 1e-9
    sol = ctrl.solve(*far)
    assert be.last_info == {"rounds": 1, "time limit": True}
    assert sol.status.startswith("time limit of 1e-09 s reached: solver: time limit reached")
    ctrl.time_limit = None
    assert ctrl.solve(u[10:12], y[10:12], [0.0, 0.0]).solved
    sol = ctrl.solve(*far)
    ref = DeePC(u, y, reg_g="l1", reg_y="l1", solver="daqp", fallback_solver=None)
    assert sol.solved and sol.cost == pytest.approx(ref.solve(*far).cost, rel=1e-8)
    assert be.last_info["rounds"] >= 2 or be.last_info.get("full")


def test_osqp_gets_the_time_left(paper_data):
    """OSQP (hundreds of ms per ℓ1 step) stops at the time left of a 1 ms budget."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", solver="osqp", fallback_solver=None)
    ctrl.reuse_active_set = False
    ctrl.time_limit = 1e-3
    sol = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert not sol.solved
    assert "time limit" in sol.info["solver_status"], sol.info["solver_status"]
    # removed again: OSQP's own limit (none) is back
    ctrl.time_limit = None
    sol = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert "time limit" not in sol.info["solver_status"], sol.info["solver_status"]
    assert ctrl._backends[0][0].inner._solver.settings.time_limit == pytest.approx(1e10)


import deepc_casadi.backends.daqp as daqp_backend  # noqa: E402


@pytest.mark.skipif(not daqp_backend._TIME_LIMIT, reason="this DAQP has no time_limit setting")
def test_daqp_gets_the_time_left(paper_data, monkeypatch):
    """DAQP is given the time left of the step as its own time_limit (none without a budget,
    the smaller of the two with a time_limit of its own, a positive one when the deadline has
    passed), stops a long solve at it and keeps its warm start."""
    import scipy.sparse as sp

    _, u, y = paper_data
    seen = []
    solve = daqp_backend._daqp.solve

    @functools.wraps(solve)  # keeps the signature that the option check reads
    def recording(*args, **kw):
        seen.append(kw.get("time_limit"))
        return solve(*args, **kw)

    monkeypatch.setattr(daqp_backend._daqp, "solve", recording)
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", solver="daqp", fallback_solver=None)
    ctrl.reuse_active_set = False
    ctrl.time_limit = 0.5
    assert ctrl.solve(u[10:12], y[10:12], [0.0, 0.0]).solved
    assert seen and all(0.0 < t <= 0.5 for t in seen), seen
    seen.clear()
    ctrl.time_limit = None
    assert ctrl.solve(u[20:22], y[20:22], [0.0, 0.0]).solved
    assert seen == [None]
    # the deadline has passed when DAQP is called: the smallest limit, never 0 ("no limit")
    seen.clear()
    ctrl.time_limit = 1e-12
    ctrl.solve(u[30:32], y[30:32], [0.0, 0.0])
    assert seen and all(0.0 < t <= 1e-9 for t in seen), seen
    # DAQP's own time_limit: the smaller of it and the time left
    own = DeePC(
        u, y, reg_g="l1", solver="daqp", fallback_solver=None, solver_options={"time_limit": 0.25}
    )
    own.reuse_active_set = False
    seen.clear()
    own.time_limit = 10.0
    own.solve(u[10:12], y[10:12], [0.0, 0.0])
    own.time_limit = 0.1
    own.solve(u[20:22], y[20:22], [0.0, 0.0])
    own.time_limit = None
    own.solve(u[30:32], y[30:32], [0.0, 0.0])
    assert seen[0] == 0.25 and 0.0 < seen[1] <= 0.1 and seen[2] == 0.25, seen
    monkeypatch.undo()
    # a QP that takes DAQP ~500 iterations (tens of ms) stops at a 1 ms deadline
    rng = np.random.default_rng(0)
    n, m = 200, 2000
    G = rng.normal(size=(n, n))
    P = sp.csc_matrix(G @ G.T + np.eye(n))
    q, C = 100.0 * rng.normal(size=n), rng.normal(size=(m, n))
    be = daqp_backend.DAQPBackend()
    be.setup(P, q, np.zeros((0, n)), np.zeros(0), C, -np.ones(m), np.ones(m))
    be.warm_start(np.zeros(n), np.zeros(0), np.zeros(m))
    warm = be._lam
    be.set_deadline(time.perf_counter() + 1e-3)
    res = be.solve(P, False, q, np.zeros(0), -np.ones(m), np.ones(m))
    assert not res.ok and res.status == "time limit reached", res.status
    # stopped by the deadline: the warm start stays (the controller keeps a late step's)
    assert be._lam is warm
    be.set_deadline(None)
    be.reset()
    res = be.solve(P, False, q, np.zeros(0), -np.ones(m), np.ones(m))
    assert res.ok, res.status


class _Stopped:
    """Delegate to ``inner`` without a deadline; return its answer as a solver stopped by
    one would (ok=False), with the row multipliers replaced by ``mark(w)``."""

    def __init__(self, inner, mark) -> None:
        self.inner, self.mark = inner, mark
        self.name = inner.name
        self.options = getattr(inner, "options", {})

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def set_deadline(self, deadline) -> None:
        """The inner solver runs to its end: its answer is the optimum."""

    def solve(self, *args):
        r = self.inner.solve(*args)
        return BackendResult(r.x, r.y, self.mark(r.w), False, "time limit reached", 1)


class _CountingPolisher:
    def __init__(self, inner) -> None:
        self.inner, self.calls = inner, 0

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __call__(self, *args, **kw):
        self.calls += 1
        return self.inner(*args, **kw)


def _every_row_active(w):
    return np.ones_like(w)


@pytest.mark.parametrize(
    "limit, mark, polished",
    [
        (None, _every_row_active, True),
        (1e-9, _every_row_active, False),
        # a budget not yet spent: the solver stopped on its own limit (OSQP on a first step)
        (10.0, _every_row_active, False),
        # a regular active set: polished before the budget is spent, not after it
        (10.0, None, True),
        (1e-9, None, False),
    ],
)
def test_a_failed_answer_with_a_budget_is_polished_only_on_a_regular_active_set(
    paper_data, limit, mark, polished
):
    """With a time budget, a failed answer whose active set has more rows than variables (a
    singular KKT system of up to n + n_in rows, 15-26 ms on the ℓ1 dual) is not polished,
    spent or not; one with a regular active set is polished, and certified, only while the
    budget lasts (once it is spent the step ends: a review measured up to 64 ms of polish
    after a 2 ms budget on a larger problem); without a budget both are."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", solver="daqp", fallback_solver=None)
    ctrl.reuse_active_set = False
    ctrl.time_limit = limit
    ctrl.wrap_backends(lambda b, k: _Stopped(b, mark or (lambda w: w)))
    counting = ctrl._polisher = _CountingPolisher(ctrl._polisher)
    sol = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert counting.calls == int(polished)
    if polished and mark is None:
        # the optimum's own active set: the polish verifies it
        assert sol.solved
    else:
        assert not sol.solved
        if limit == 1e-9:
            assert sol.status.startswith("time limit of 1e-09 s reached: "), sol.status


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), "1", True])
def test_time_limit_is_validated(paper_data, bad):
    _, u, y = paper_data
    with pytest.raises((TypeError, ValueError), match="time_limit"):
        DeePC(u, y, time_limit=bad)
    ctrl = DeePC(u, y, reg_g="l2")
    with pytest.raises((TypeError, ValueError), match="time_limit"):
        ctrl.time_limit = bad
    assert ctrl.time_limit is None
    np.testing.assert_equal(ctrl.solve(u[10:12], y[10:12], [0.0, 0.0]).solved, True)


def test_time_limit_also_stops_the_full_problem(paper_data):
    """After its last allowed round (here ``max_rounds = 1``) the screening does not go on to
    the full problem once the deadline has passed; the next step, without a budget, starts
    from the previous solution (a screened round, not a full solve)."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", fallback_solver=None)
    ctrl.reuse_active_set = False
    be = ctrl._backends[0][0].inner
    assert ctrl.solve(u[10:12], y[10:12], [0.0, 0.0]).solved
    be.max_rounds = 1
    ctrl.time_limit = 1e-9
    sol = ctrl.solve(u[400:402], y[400:402], [0.05, -0.05])
    assert be.last_info == {"rounds": 1, "time limit": True}, be.last_info
    assert not sol.solved
    ctrl.time_limit = None
    assert ctrl.solve(u[11:13], y[11:13], [0.0, 0.0]).solved
    assert be.last_info.get("full") != "no previous solution", be.last_info


class _Plain:
    """A wrapper that follows the documented minimum (solve, reset, name) and no more."""

    def __init__(self, inner) -> None:
        self.inner, self.name = inner, inner.name

    def solve(self, *args):
        return self.inner.solve(*args)

    def reset(self) -> None:
        self.inner.reset()


def test_wrapping_never_leaves_a_stale_deadline(paper_data):
    """A wrapper without ``set_deadline`` installed while a deadline is set: the wrapped
    backend's deadline is cleared (not kept for ever), and later budgets do not reach it."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", fallback_solver=None, time_limit=1e-9)
    ctrl.reuse_active_set = False
    be = ctrl._backends[0][0].inner
    ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert be._deadline is not None
    ctrl.wrap_backends(lambda b, k: _Plain(b))
    assert be._deadline is None
    ctrl.time_limit = None
    for k in (11, 12, 400):
        assert ctrl.solve(u[k : k + 2], y[k : k + 2], [0.0, 0.0]).solved
        assert "time limit" not in be.last_info


@pytest.mark.skipif(not daqp_backend._TIME_LIMIT, reason="this DAQP has no time_limit setting")
def test_daqp_does_not_retry_after_cycling_once_the_budget_is_spent(paper_data, monkeypatch):
    """No retry after cycling once the budget is spent: the first solve reports cycling
    after sleeping past the step's 20 ms budget; no second ``daqp.solve`` may start."""
    import functools
    import time

    _, u, y = paper_data
    solve = daqp_backend._daqp.solve
    calls = []

    @functools.wraps(solve)
    def cycling_late(*args, **kw):
        calls.append(kw.get("time_limit"))
        out = solve(*args, **kw)
        time.sleep(0.05)
        return (out[0], out[1], daqp_backend._CYCLING, out[3])

    monkeypatch.setattr(daqp_backend._daqp, "solve", cycling_late)
    ctrl = DeePC(u, y, reg_g="l1", solver="daqp", fallback_solver=None, polish="never")
    ctrl.reuse_active_set = False
    ctrl.time_limit = 0.02
    sol = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert not sol.solved
    assert len(calls) == 1, calls


def test_osqp_without_a_time_limit_again_solves_a_long_step(paper_data):
    """OSQP gets its own time_limit back after ``set_deadline(None)`` (on the backend itself, where
    no reset can hide a stale limit). A 1 ms deadline stops OSQP (hundreds of ms on this ℓ1
    dual); after ``set_deadline(None)`` a solve of another window must run to its end."""
    import time

    from deepc_casadi.backends.osqp import OSQPBackend

    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", solver="osqp", fallback_solver=None)
    d = ctrl.qp_data(u[10:12], y[10:12], [0.0, 0.0])
    be = OSQPBackend(dict(ctrl._backends[0][0].inner.options))
    be.setup(d["P"], d["q"], d["A"], d["b"], d["C"], d["l"], d["u"])
    be.set_deadline(time.perf_counter() + 1e-3)
    r1 = be.solve(d["P"], False, d["q"], d["b"], d["l"], d["u"])
    assert not r1.ok and "time limit" in r1.status, r1.status
    be.set_deadline(None)
    d2 = ctrl.qp_data(u[50:52], y[50:52], [0.0, 0.0])
    t0 = time.perf_counter()
    r2 = be.solve(d2["P"], False, d2["q"], d2["b"], d2["l"], d2["u"])
    assert "time limit" not in r2.status, (r2.status, time.perf_counter() - t0)


def test_osqp_own_time_limit_holds_under_a_longer_budget(paper_data):
    """Under a controller budget OSQP's own ``time_limit`` option still counts: OSQP's own 1 ms
    limit must stop it even with a 10 s step budget."""
    _, u, y = paper_data
    ctrl = DeePC(
        u,
        y,
        reg_g="l1",
        reg_y="l1",
        solver="osqp",
        fallback_solver=None,
        solver_options={"time_limit": 1e-3},
    )
    ctrl.reuse_active_set = False
    base = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert "time limit" in base.info["solver_status"], base.info["solver_status"]  # own limit works
    ctrl.reset()
    ctrl.time_limit = 10.0
    sol = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    assert "time limit" in sol.info["solver_status"], sol.info["solver_status"]


@pytest.mark.parametrize("late", [False, True], ids=["in-time", "late"])
def test_a_failed_step_is_reported_late_or_resets_its_solver_never_both(paper_data, late):
    """Whether the budget is spent is decided once per answer: a failed answer that came in
    time resets its solver and goes on to the fallback; one that came too late keeps the warm
    start and ends the step as "time limit reached". (The deadline could pass between two
    separate checks: a solver given exactly the time left, such as OSQP, stopped just before
    it, had its warm start dropped and the step was still reported late.)"""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", time_limit=10.0)
    ctrl.reuse_active_set = False
    made = _slow_failing_primary(ctrl, seconds=0.0)
    resets = []
    made[0].reset = lambda: resets.append(1)
    calls = []

    def clock() -> bool:  # the first check after the primary's answer decides
        if sys._getframe(1).f_code.co_name != "_attempt":
            return late  # the polish looks earlier (the clock only moves forward)
        calls.append(1)
        return late if len(calls) == 1 else True

    ctrl._late = clock
    sol = ctrl.solve(u[10:12], y[10:12], [0.0, 0.0])
    reported_late = sol.status.startswith("time limit of")
    assert reported_late == late and bool(resets) == (not late), (sol.status, resets)
    # the fallback only after an answer in time (it certifies this window)
    assert made[1].calls == (0 if late else 1) and sol.solved == (not late)
