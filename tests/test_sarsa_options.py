"""SarsaTuner's options for the choices the paper leaves open, each on a small MDP: the
default is the paper's rule, and each option changes the behaviour it claims."""

import numpy as np
import pytest

from deepc_casadi import ClosedLoopHistory
from tuners import SarsaTuner

BAD = (0.75, 0.25)  # state (1, 0), reward -0.5 with a = b = 1
GOOD = (0.25, 0.25)  # state (0, 0), reward 0 with a = b = 1


def _small(**kw):
    return SarsaTuner(actions=[0.1, 0.2, 0.3], bins=2, ranges=(1.0, 1.0), **kw)


def test_defaults_are_the_paper_rule():
    t = SarsaTuner()
    assert (t.q_init, t.min_visits, t.decide_every) == (0.0, 0, 1)
    assert not t.q.any()


def test_q_init_optimistic_zero_tries_every_action_pessimistic_sticks():
    # every window is BAD whatever the action (reward -0.5), greedy choices only
    tried = {}
    for q0 in (0.0, -10.0):
        t = _small(explore=False, seed=3, q_init=q0)
        assert np.all(t.q == q0)
        acts = [t.decide(*BAD) for _ in range(30)]
        tried[q0] = set(acts)
    # Q = 0 on untried pairs beats any tried (negative) one: all three get tried
    assert tried[0.0] == {0.1, 0.2, 0.3}
    # Q0 = -10 is below the return (-0.5 / (1 - 0.86) = -3.6): tried pairs rise above the
    # untried ones, so at most the two actions of the first, tied decisions are ever taken
    assert len(tried[-10.0]) <= 2


def test_min_visits_ignores_barely_tried_pairs():
    t = _small(seed=0, min_visits=3)
    s = (1, 0)
    t.q[s] = [5.0, 1.0, 0.0]  # action 0 looks best ...
    t.visits[s] = [1, 4, 0]  # ... after a single visit
    assert t.greedy_action(s) == 1
    t.min_visits = 0
    assert t.greedy_action(s) == 0
    # a state without a trusted action chooses uniformly at random, not its optimistic argmax
    t.min_visits = 3
    t.q[0, 0] = [9.0, 0.0, 0.0]
    picks = {t.greedy_action((0, 0)) for _ in range(60)}
    assert picks == {0, 1, 2}
    with pytest.raises(ValueError, match="min_visits"):
        _small(min_visits=-1)


def test_decide_every_window_gives_non_overlapping_windows():
    rng = np.random.default_rng(0)
    n, w = 40, 5
    y, u = rng.normal(size=(n, 2)), rng.normal(size=(n, 1))
    h = ClosedLoopHistory(0.01, y, u, np.zeros((n, 2)), np.zeros(n), np.eye(2), np.eye(1))
    t = SarsaTuner(window=w, decide_every="window", ranges=(10.0, 10.0), bins=3, seed=1)
    assert t.decide_every == w
    for k in range(w, n):
        h.t = k
        t.propose(k, h)
    steps = t.decision_steps
    assert steps.tolist() == list(range(w, n, w))
    # each decision's window is the w samples since the previous decision
    for (nu, m), k in zip(t.feature_history, steps, strict=True):
        assert nu == pytest.approx(np.sqrt(np.sum(u[k - w : k] ** 2)))
        assert m == pytest.approx(np.sqrt(np.mean(y[k - w : k] ** 2)))
    with pytest.raises(ValueError, match="'window'"):
        SarsaTuner(decide_every="windows")


def _chain(tuner, best, decisions):
    # the action `best` gives a GOOD window next, any other a BAD one
    lam = tuner.decide(*BAD)
    for _ in range(decisions):
        lam = tuner.decide(*(GOOD if lam == tuner.actions[best] else BAD))


def test_reward_weights_change_the_learned_action():
    # a = b = 1: GOOD scores 0 and BAD -0.5, so action 1 (which leads to GOOD) is learned;
    # b = 3: GOOD scores -|0.25 - 0.75| = -0.5 and BAD -|0.75 - 0.75| = 0: it is unlearned
    paper = _small(seed=7)
    _chain(paper, best=1, decisions=600)
    assert all(int(np.argmax(paper.q[s])) == 1 for s in [(0, 0), (1, 0)])
    heavy_m = _small(seed=7, b=3.0)
    _chain(heavy_m, best=1, decisions=600)
    assert all(int(np.argmax(heavy_m.q[s])) != 1 for s in [(0, 0), (1, 0)])


def test_options_survive_save_and_load(tmp_path):
    t = _small(seed=2, q_init=-1.0, min_visits=2, decide_every="window", window=8)
    _chain(t, best=1, decisions=20)
    back = SarsaTuner.load(t.save(tmp_path / "q.npz"))
    assert (back.q_init, back.min_visits, back.decide_every) == (-1.0, 2, 8)
    np.testing.assert_array_equal(back.q, t.q)


def test_coarser_bins_share_one_state_and_its_learning():
    # 10 bins per feature: two windows of one tenth of the range are one state, so what is
    # learned in one is the choice in the other; with 101 bins they are two states
    fine = SarsaTuner(actions=[0.1, 0.2, 0.3], bins=101, ranges=(1.0, 1.0), explore=False)
    coarse = SarsaTuner(actions=[0.1, 0.2, 0.3], bins=10, ranges=(1.0, 1.0), explore=False)
    a, b = (0.02, 0.02), (0.08, 0.09)
    assert fine.state(*a) != fine.state(*b) and coarse.state(*a) == coarse.state(*b) == (0, 0)
    assert coarse.bins == (10, 10) and coarse.q.shape == (10, 10, 3)
    for t in (fine, coarse):
        t.q[t.state(*a)] = [-1.0, 0.0, -1.0]  # learned at a: action 1
    assert coarse.greedy_action(coarse.state(*b)) == 1
    fine.q[fine.state(*b)] = [0.0, -1.0, -1.0]  # b's own (untouched) row decides
    assert fine.greedy_action(fine.state(*b)) == 0
    with pytest.raises(ValueError, match="bins"):
        SarsaTuner(bins=(10, 10, 10))
