"""The working sets' μ_in chosen by time (deepc_casadi/backends/penalty.py, off by default).

The choice's rule on recorded times (no clock: the times are given), proxqp's μ_in setter
against the closed form, and the screened controller with the choice on and an injected
clock: its sets run with the picked μ_in, every step certified at DAQP's cost.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from deepc_casadi import DeePC, clock
from deepc_casadi.backends.penalty import PenaltyChoice
from deepc_casadi.backends.proxqp import ProxQPBackend
from plants import zoo

from reference import COST_AGREEMENT_RTOL


def test_the_choice_alternates_then_keeps_the_fastest_and_explores():
    pc = PenaltyChoice((None, 1e-4), trials=2, every=4, memory=4)
    picks = []
    for k in range(12):
        v = pc.pick()
        picks.append(v)
        pc.record(1.0 if v is None else 0.5)  # 1e-4 twice as fast
        if k < 4:
            assert v == (None, 1e-4)[k % 2]  # the trials alternate
    # after the trials: 1e-4, except every 4th step (n = 4, 8) tries the other one
    assert picks[4:] == [None, 1e-4, 1e-4, 1e-4, None, 1e-4, 1e-4, 1e-4]


def test_one_slow_step_does_not_flip_the_choice():
    """The median decides: one step 100x slower (a loaded machine) leaves the choice."""
    pc = PenaltyChoice((None, 1e-4), trials=3, every=100, memory=8)
    times = {None: [1.0, 1.0, 1.0], 1e-4: [0.5, 50.0, 0.5]}
    for _ in range(6):
        v = pc.pick()
        pc.record(times[v].pop(0))
    assert pc.pick() == 1e-4 and pc.best() == 1


@pytest.mark.parametrize("kw", [{"values": ()}, {"trials": 0}, {"every": 1}, {"memory": 0}])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        PenaltyChoice(**kw)


def test_set_mu_in_changes_the_setting_not_the_answer():
    """``min ½|x|² - 3·sum(x)``, ``x1 + x2 <= 2``: ``x = (1, 1)``, multiplier 2 (closed form),
    with μ_in = 1e-4 and with proxsuite's default."""
    P, q = sp.csc_matrix(np.eye(2)), -3.0 * np.ones(2)
    C = sp.csc_matrix(np.array([[1.0, 1.0]]))
    qp = (P, q, sp.csc_matrix((0, 2)), np.zeros(0), C, np.array([-np.inf]), np.array([2.0]))
    be = ProxQPBackend()
    for mu, setting in ((1e-4, 1e-4), (None, 0.1)):
        be.set_mu_in(mu)
        res = be.setup_and_solve(*qp)
        assert be.options["mu_in"] == mu and be._qp.settings.default_mu_in == setting
        assert res.ok and res.x == pytest.approx([1.0, 1.0], abs=1e-8)
        assert res.w == pytest.approx([2.0], abs=1e-7)


def test_the_screened_controller_runs_its_sets_with_the_picked_mu_in(monkeypatch):
    """unstable-2x2 with the choice on and a clock on which a step with μ_in = 1e-4 takes
    half the time of one without: after the trials its sets run with 1e-4 (but for the
    exploring steps), and every step is certified at DAQP's cost."""
    case = zoo.build("unstable-2x2")
    ctrl = DeePC(**case.deepc_kwargs("l1"), solver="proxqp")
    inner = ctrl._backends[0][0]
    inner = getattr(inner, "inner", inner)
    inner.penalty = pc = PenaltyChoice((None, 1e-4), trials=1, every=4)
    t = [0.0]

    def fake_now() -> float:
        # the step's time is the increment of its last reading: that of the value picked
        t[0] += 0.5 if pc.values[pc._last] == 1e-4 else 1.0
        return t[0]

    monkeypatch.setattr(clock, "now", fake_now)
    used = []
    solve_qp = inner._solve_qp

    def recorded(be, qp, warm):
        res = solve_qp(be, qp, warm)
        used.append((pc._n, be.options["mu_in"]))
        return res

    inner._solve_qp = recorded
    other = DeePC(**case.deepc_kwargs("l1"), solver="daqp")
    for window in zoo.replay_windows(case, 8):
        sol = ctrl.solve(*window)
        assert sol.status == "solved", sol.status
        ref = other.solve(*window)
        assert sol.cost == pytest.approx(ref.cost, rel=COST_AGREEMENT_RTOL, abs=1e-9)
    assert pc.best() == 1
    # after the 2 trial steps every set uses 1e-4 but on the exploring steps (pick n % 4 == 0;
    # ``_n`` is n + 1 once picked)
    late = [mu for n, mu in used if n >= 3 and (n - 1) % 4 != 0]
    assert late and all(mu == 1e-4 for mu in late)
