"""SarsaTuner: the update rule by hand, learning a known MDP, the file format, the closed loop."""

import os

import numpy as np
import pytest

from deepc_casadi import ClosedLoopHistory, DeePC, Tuner, simulate
from plants import GaussianNoise, collect_data, paper_lti
from tuners import SarsaTuner
from tuners.sarsa import PAPER_ACTIONS


def test_paper_defaults():
    t = SarsaTuner()
    assert (t.window, t.epsilon, t.alpha, t.gamma, t.a, t.b) == (40, 0.35, 0.53, 0.86, 1.0, 1.0)
    assert t.q.shape == (101, 101, 101) and not t.q.any()
    np.testing.assert_allclose(t.actions, 0.006 * np.arange(1, 102), rtol=0, atol=1e-15)
    assert t.actions[4] == 0.03 and t.actions.min() > 0
    assert isinstance(t, Tuner)


# (1) the update rule against a hand computation -----------------------------------------------


def test_update_matches_hand_computation():
    t = SarsaTuner(actions=[0.1, 0.2], bins=2, ranges=(1.0, 1.0))
    t.q[0, 0, 1] = 0.5
    t.q[1, 1, 0] = 2.0
    t.q[1, 1, 1] = 5.0  # a' = 0 is not greedy in s': SARSA uses Q(s', a'), not the max
    new = t.update((0, 0), 1, -0.3, (1, 1), 0)
    # 0.5 + 0.53 (-0.3 + 0.86 * 2 - 0.5) = 0.5 + 0.53 * 0.92
    expected = 0.9876
    assert new == pytest.approx(expected, abs=1e-12)
    assert t.q[0, 0, 1] == new
    # only Q(s, a) moved
    assert np.count_nonzero(t.q) == 3 and t.q[1, 1, 0] == 2.0 and t.q[1, 1, 1] == 5.0


def test_decide_updates_previous_pair_with_window_reward():
    # s = (0, 1) via features (0.2, 0.7); s' = (1, 0) via (0.9, 0.1); bins of width 0.5
    t = SarsaTuner(actions=[0.1, 0.2, 0.3], bins=2, ranges=(1.0, 1.0), explore=False, seed=0)
    t.q[0, 1] = [0.0, 1.0, 0.0]  # greedy in s: action 1
    t.q[1, 0] = [0.0, 0.0, 4.0]  # greedy in s': action 2
    assert t.decide(0.2, 0.7) == 0.2
    assert t.decide(0.9, 0.1) == 0.3
    r = -abs(1.0 * 0.9 - 1.0 * 0.1)  # reward of the second window
    assert t.q[0, 1, 1] == pytest.approx(1.0 + 0.53 * (r + 0.86 * 4.0 - 1.0), abs=1e-15)
    assert t.visits[0, 1, 1] == 1 and t.visits[1, 0, 2] == 1 and t.visits.sum() == 2
    np.testing.assert_array_equal(t.state_history, [[0, 1], [1, 0]])
    np.testing.assert_allclose(t.reward_history, [-0.5, r])
    # learn=False leaves the table alone
    t.learn = False
    before = t.q.copy()
    t.decide(0.2, 0.7)
    np.testing.assert_array_equal(t.q, before)


def test_binning_clips_to_the_end_bins():
    t = SarsaTuner(bins=(4, 5), ranges=(2.0, 1.0))
    assert t.state(0.0, 0.0) == (0, 0)
    assert t.state(0.49, 0.39) == (0, 1)  # edges 0, .5, 1, 1.5, 2 and 0, .2, .4, .6, .8, 1
    assert t.state(0.5, 0.2) == (1, 1)
    assert t.state(1e9, 7.0) == (3, 4)


def test_window_features_partial_and_mimo():
    rng = np.random.default_rng(0)
    y, u, r = rng.normal(size=(50, 2)), rng.normal(size=(50, 3)), rng.normal(size=(50, 2))
    h = ClosedLoopHistory(0.01, y, u, r, np.zeros(50), np.eye(2), np.eye(3), t=30)
    t = SarsaTuner(window=10)
    nu, m = t.window_features(h)
    assert nu == pytest.approx(np.sqrt(np.sum(u[20:30] ** 2)))
    assert m == pytest.approx(np.sqrt(np.sum((y[20:30] - r[20:30]) ** 2) / (10 * 2)))
    h.t = 4  # fewer samples than the window: those available
    nu, m = t.window_features(h)
    assert nu == pytest.approx(np.linalg.norm(u[:4]))
    assert m == pytest.approx(np.sqrt(np.mean((y[:4] - r[:4]) ** 2)))


def test_ties_are_broken_at_random_and_exploration_rate():
    t = SarsaTuner(actions=[1.0, 2.0, 3.0, 4.0], bins=1, ranges=(1, 1), explore=False, seed=3)
    picks = {t.decide(0.1, 0.1) for _ in range(200)}
    assert picks == {1.0, 2.0, 3.0, 4.0}  # zero table: every action ties
    t.learn = False
    t.q[0, 0] = [0.0, 0.0, 1.0, 0.0]
    assert {t.decide(0.1, 0.1) for _ in range(50)} == {3.0}
    t.explore, t.epsilon = True, 0.4
    n = 4000
    greedy = sum(t.decide(0.1, 0.1) == 3.0 for _ in range(n)) / n
    assert greedy == pytest.approx(0.6 + 0.4 / 4, abs=0.03)


# (2) learning a small MDP with a known optimal action ---------------------------------------


def _chain(tuner, best, decisions):
    # the next window's features depend only on the action: the best one gives a balanced
    # window (reward 0, state (0, 0)), any other an unbalanced one (reward -0.5, state (1, 0))
    feats = {True: (0.25, 0.25), False: (0.75, 0.25)}
    lam = tuner.decide(*feats[False])
    for _ in range(decisions):
        lam = tuner.decide(*feats[bool(lam == tuner.actions[best])])


def test_learns_the_best_action_of_a_two_state_chain():
    t = SarsaTuner(actions=[0.1, 0.2, 0.3], bins=2, ranges=(1.0, 1.0), seed=7)
    _chain(t, best=1, decisions=600)
    assert t.visits[:, :, :].sum() == 601
    for s in [(0, 0), (1, 0)]:
        assert int(np.argmax(t.q[s])) == 1, t.q[s]
    # the values approach the fixed point of the ε-greedy policy: Q(s, best) > Q(s, other)
    assert t.q[0, 0, 1] > max(t.q[0, 0, 0], t.q[0, 0, 2]) + 0.1


def test_pluggable_reward_changes_the_learned_action():
    # with reward = -rmse the balanced/unbalanced features no longer matter: make the "bad"
    # window have a lower RMSE, so the action that produces it (any but index 1) wins
    def reward(norm_u, rmse):
        return -rmse

    t = SarsaTuner(actions=[0.1, 0.2], bins=2, ranges=(1.0, 1.0), reward=reward, seed=2)
    feats = {True: (0.25, 0.75), False: (0.75, 0.25)}
    lam = t.decide(*feats[False])
    for _ in range(400):
        lam = t.decide(*feats[bool(lam == 0.2)])
    for s in [(0, 1), (1, 0)]:
        assert int(np.argmax(t.q[s])) == 0, t.q[s]


# (3) save / load -----------------------------------------------------------------------------


def _trained_tuner():
    t = SarsaTuner(window=12, epsilon=0.2, gamma=0.5, a=2.0, b=0.5, bins=(7, 9), seed=11)
    t.actions = np.array([0.01, 0.02, 0.05, 0.1])
    rng = np.random.default_rng(5)
    t.q = rng.normal(size=(7, 9, 4))
    t.visits = rng.integers(0, 50, size=(7, 9, 4))
    t.u_edges = np.sort(rng.uniform(0, 3, 8))
    t.m_edges = np.linspace(0.0, 1.0 / 3.0, 10)
    t.explore = False
    return t


def test_save_load_round_trip_is_exact(tmp_path):
    t = _trained_tuner()
    path = tmp_path / "q.npz"
    assert t.save(path) == str(path)
    assert os.listdir(tmp_path) == ["q.npz"]  # no temporary file left behind
    s = SarsaTuner.load(path)
    for name in ("q", "visits", "u_edges", "m_edges", "actions"):
        a, b = getattr(t, name), getattr(s, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert s.hyperparameters == t.hyperparameters
    assert s.bins == (7, 9)
    # overwrite in place: still atomic, still one file
    s.q[0, 0, 0] = 123.0
    s.save(path)
    assert os.listdir(tmp_path) == ["q.npz"]
    assert SarsaTuner.load(path).q[0, 0, 0] == 123.0


def test_custom_reward_is_named_and_must_be_passed_back(tmp_path):
    def my_reward(norm_u, rmse):
        return -(norm_u + rmse)

    t = SarsaTuner(bins=2, ranges=(1, 1), reward=my_reward)
    t.save(tmp_path / "r.npz")
    with pytest.warns(UserWarning, match="my_reward"):
        s = SarsaTuner.load(tmp_path / "r.npz")
    assert s.reward(0.5, 0.25) == -0.25
    s = SarsaTuner.load(tmp_path / "r.npz", reward=my_reward)
    assert s.reward(0.5, 0.25) == -0.75


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    t = _trained_tuner()
    path = tmp_path / "q.npz"
    t.save(path)
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", boom)
    t.q[:] = 0.0
    with pytest.raises(OSError, match="disk full"):
        t.save(path)
    assert os.listdir(tmp_path) == ["q.npz"] and path.read_bytes() == before


def test_truncated_file_is_refused(tmp_path):
    path = tmp_path / "q.npz"
    _trained_tuner().save(path)
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 30):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        with pytest.raises(ValueError, match="truncated or corrupt"):
            SarsaTuner.load(bad)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all" * 10)
    with pytest.raises(ValueError, match="truncated or corrupt"):
        SarsaTuner.load(garbage)
    # a valid .npy (one array, e.g. the Q-table saved with np.save) is not a table either
    npy = tmp_path / "q.npy"
    np.save(npy, _trained_tuner().q)
    with pytest.raises(ValueError, match=r"a single array \(shape \(7, 9, 4\)\)"):
        SarsaTuner.load(npy)


def _rewrite(src, dst, **changes):
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez(dst, **arrays)


def test_wrong_version_shape_or_format_is_refused(tmp_path):
    path = tmp_path / "q.npz"
    t = _trained_tuner()
    t.save(path)
    cases = {
        "version": (dict(version=np.array(2)), "format version 2; this library reads version 1"),
        "shape": (dict(q=np.zeros((7, 9, 5))), r"q has shape \(7, 9, 5\) but .* give \(7, 9, 4\)"),
        "visits": (dict(visits=np.zeros((7, 8, 4), dtype=np.int64)), "visits has shape"),
        "actions": (dict(actions=np.array([0.01, 0.02, 0.05])), "q has shape"),
        "edges": (dict(m_edges=np.zeros(10)), "m_edges must be finite and strictly increasing"),
        "format": (dict(format=np.array("something-else")), "not a SarsaTuner table"),
        "hyper": (dict(hyper=np.array('{"window": 3}')), "hyperparameters lack"),
        "hyper null": (dict(hyper=np.array("null")), "hyperparameters are a JSON null"),
        "hyper list": (dict(hyper=np.array("[1, 2]")), "hyperparameters are a JSON array"),
        "bad hyper": (
            dict(hyper=np.array(_json(t, alpha=0.0))),
            "invalid hyperparameters",
        ),
    }
    for name, (change, message) in cases.items():
        bad = tmp_path / f"{name}.npz"
        _rewrite(path, bad, **change)
        with pytest.raises(ValueError, match=message):
            SarsaTuner.load(bad)
    missing = tmp_path / "missing.npz"
    with np.load(path) as z:
        np.savez(missing, **{k: z[k] for k in z.files if k != "visits"})
    with pytest.raises(ValueError, match="missing visits"):
        SarsaTuner.load(missing)


def _json(t, **changes):
    import json

    return json.dumps(t.hyperparameters | changes)


def test_save_before_ranges_are_known_is_refused(tmp_path):
    with pytest.raises(ValueError, match="bin ranges are unknown"):
        SarsaTuner().save(tmp_path / "q.npz")
    assert os.listdir(tmp_path) == []


# (4) in the closed loop ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def loop():
    plant = paper_lti()
    u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l1", lambda_g=0.03)
    kw = dict(reference=[0.0, 0.0], noise=GaussianNoise(1e-6), x0=[0.002, 0.0])
    return plant, ctrl, kw


def test_untrained_tuner_without_ranges_says_what_to_do(loop):
    plant, ctrl, kw = loop
    with pytest.raises(RuntimeError, match="call train"):
        simulate(plant, ctrl, SarsaTuner(), steps=5, **kw)


@pytest.mark.slow
def test_closed_loop_proposes_grid_values_and_records_them(loop):
    plant, ctrl, kw = loop
    tuner = SarsaTuner(window=40, ranges=(1.0, 0.01), seed=0)
    res = simulate(plant, ctrl, tuner, steps=200, seed=3, **kw)
    lam = res.lambda_g[res.control_start :]
    assert np.all(np.isnan(res.lambda_g[: res.control_start]))
    assert np.isin(lam, PAPER_ACTIONS).all() and np.all(lam > 0)
    assert np.array_equal(tuner.lambda_history, lam)
    assert tuner.decision_steps.tolist() == list(range(res.control_start, 200))
    assert len(set(lam.tolist())) > 20  # exploring on an all-zero table
    assert tuner.visits.sum() == 198 and np.count_nonzero(tuner.q) > 0
    # the last decision saw the window of the 40 samples before it
    nu, m = tuner.feature_history[-1]
    assert nu == pytest.approx(np.linalg.norm(res.u[159:199]))
    assert m == pytest.approx(np.sqrt(np.mean((res.y[159:199] - res.r[159:199]) ** 2)))


def test_decide_every_holds_lambda(loop):
    plant, ctrl, kw = loop
    tuner = SarsaTuner(window=10, ranges=(1.0, 0.01), decide_every=5, seed=1)
    res = simulate(plant, ctrl, tuner, steps=32, seed=3, **kw)
    lam = res.lambda_g[2:]
    assert tuner.decision_steps.tolist() == list(range(2, 32, 5))
    for k in range(0, 30, 5):
        assert np.all(lam[k : k + 5] == lam[k])


@pytest.mark.slow
def test_trained_greedy_policy_is_deterministic(loop, tmp_path):
    plant, ctrl, kw = loop
    tuner = SarsaTuner(window=40, seed=4)
    log = tuner.train(plant, ctrl, episodes=2, steps=120, seed=9, progress=False, **kw)
    assert log["ranges_learned"] and log["runs"] == 2 and log["decisions"] == 2 * 118
    assert tuner.visits.sum() == 2 * 118
    assert all(r > 0 for r in tuner.ranges)
    tuner.explore = tuner.learn = False
    q = tuner.q.copy()
    runs = []
    for _ in range(2):
        res = simulate(plant, ctrl, tuner, steps=200, seed=3, **kw)
        runs.append(res.lambda_g.copy())
        # every choice is a maximiser of its state's row
        for s, a in zip(tuner.state_history, tuner.action_history, strict=True):
            row = q[tuple(s)]
            assert row[a] == row.max()
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(tuner.q, q)  # learn=False
    # the same from the saved table
    tuner.save(tmp_path / "q.npz")
    again = SarsaTuner.load(tmp_path / "q.npz")
    res = simulate(plant, ctrl, again, steps=200, seed=3, **kw)
    np.testing.assert_array_equal(res.lambda_g, runs[0])


def test_grid_training_holds_each_action(loop):
    plant, ctrl, kw = loop
    acts = [0.006, 0.03, 0.3]
    tuner = SarsaTuner(window=10, actions=acts, bins=5, seed=0)
    log = tuner.train(plant, ctrl, mode="grid", samples_per_action=25, seed=2, progress=False, **kw)
    assert log["runs"] == 3 and log["ranges_learned"]
    # every run: 23 controlled decisions with its own action, 22 updates
    np.testing.assert_array_equal(tuner.visits.sum(axis=(0, 1)), [23, 23, 23])
    assert tuner.training_log is log
    f = log["range_features"]
    assert f.shape == (69, 2)
    assert tuner.ranges == (np.percentile(f[:, 0], 99), np.percentile(f[:, 1], 99))
    with pytest.raises(ValueError, match="samples_per_action is for mode='grid'"):
        tuner.train(plant, ctrl, samples_per_action=3, progress=False)


def test_grid_runs_do_not_depend_on_the_learning_choices_and_learn_by_hand(loop):
    """collect_grid's runs are the same for any reward, bins, Q0 or learning rate; learn_grid
    is the SARSA update over them (checked by a loop written here) and train(mode="grid")
    is the two."""
    plant, ctrl, kw = loop
    acts = [0.006, 0.03, 0.3]
    args = dict(samples_per_action=25, seed=2, **kw)
    plain = SarsaTuner(window=10, actions=acts, bins=5, seed=0)
    other = SarsaTuner(window=10, actions=acts, bins=3, seed=9, a=0.5, b=40.0, q_init=-1.0)
    runs = plain.collect_grid(plant, ctrl, **args)
    again = other.collect_grid(plant, ctrl, **args)
    assert [r.shape for r in runs] == [(23, 3)] * 3
    for r1, r2 in zip(runs, again, strict=True):
        np.testing.assert_array_equal(r1, r2)
    assert not plain.visits.any()  # collecting leaves the table alone

    trained = SarsaTuner(window=10, actions=acts, bins=3, seed=9, a=0.5, b=40.0, q_init=-1.0)
    trained.train(plant, ctrl, mode="grid", progress=False, **args)
    log = other.learn_grid(runs)
    np.testing.assert_array_equal(other.q, trained.q)
    np.testing.assert_array_equal(other.visits, trained.visits)
    assert log["decisions"] == 69 and other.ranges == trained.ranges

    # by hand: 99th-percentile ranges of the first sweep, 3 bins, reward -|0.5 ‖u‖ - 40 M|
    feats = np.concatenate(runs)[:, :2]
    hi = np.percentile(feats, 99, axis=0)
    assert other.ranges == pytest.approx(tuple(hi))
    q = np.full((3, 3, 3), -1.0)

    def state(nu, m):
        return tuple(min(int(v / h * 3), 2) for v, h in ((nu, hi[0]), (m, hi[1])))

    for run in runs:
        prev = None
        for nu, m, a in run:
            s, a = state(nu, m), int(a)
            if prev is not None:
                r = -abs(0.5 * nu - 40.0 * m)
                q[prev] += 0.53 * (r + 0.86 * q[(*s, a)] - q[prev])
            prev = (*s, a)
    np.testing.assert_allclose(other.q, q, rtol=1e-12, atol=1e-15)
