"""The Gymnasium environment and the policy adapter (skipped without gymnasium)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from deepc_casadi import simulate  # noqa: E402
from deepc_casadi.experiments import get_scenario  # noqa: E402
from deepc_casadi.experiments.metrics import window_objective  # noqa: E402
from deepc_casadi.gym import GymPolicyTuner, LambdaTuningEnv  # noqa: E402

STEPS = 120


@pytest.fixture(scope="module")
def controller():
    return get_scenario("gaussian").make_controller(1)


@pytest.mark.parametrize(
    "kw", [dict(action="grid"), dict(action="continuous", reward="stage")], ids=["grid", "box"]
)
def test_check_env_passes(kw, controller):
    env = LambdaTuningEnv("gaussian", steps=60, controller=controller, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice on unbounded and asymmetric boxes
        check_env(env, skip_render_check=True)


def _rollout(env, action, seed):
    obs, _ = env.reset(seed=seed)
    rows, done = [], False
    while not done:
        obs, reward, term, trunc, info = env.step(action)
        rows.append((reward, info["lambda_g"], obs))
        done = term or trunc
    return rows


def test_an_episode_is_the_closed_loop_of_simulate(controller):
    """A constant action in the environment and a fixed λ_g in simulate (same noise seed,
    two implementations of the loop) give the same inputs and outputs; the reward is minus
    the window objective computed on them."""
    sc = get_scenario("gaussian").with_steps(STEPS)
    env = LambdaTuningEnv(sc, action="continuous", controller=controller)
    lam = 0.1
    rows = _rollout(env, np.array([np.log10(lam)]), seed=5)
    assert len(rows) == STEPS - controller.T_ini and all(r[1] == pytest.approx(lam) for r in rows)
    controller.reset()
    res = simulate(
        sc.make_plant(),
        controller,
        GymPolicyTuner(lambda obs: np.log10(lam), window=sc.window),
        steps=STEPS,
        noise=sc.make_noise(),
        x0=sc.initial_state(),
        seed=5,
    )
    np.testing.assert_allclose(env._u, res.u, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(env._y, res.y, rtol=1e-10, atol=1e-13)
    J = window_objective(res.y, res.u, res.r, sc.window)
    rewards = np.array([r[0] for r in rows])
    full = np.arange(controller.T_ini, STEPS) >= sc.window - 1
    np.testing.assert_allclose(-rewards[full], J[controller.T_ini :][full], rtol=1e-9)


def test_seeded_episodes_repeat_and_differ_by_seed(controller):
    env = LambdaTuningEnv("gaussian", steps=60, action="grid", controller=controller)
    a = _rollout(env, 10, seed=1)
    b = _rollout(env, 10, seed=1)
    c = _rollout(env, 10, seed=2)
    assert [r[0] for r in a] == [r[0] for r in b] != [r[0] for r in c]


def test_policy_tuner_reads_the_grid_and_predict():
    class Agent:
        def predict(self, obs, deterministic=True):
            return 3, None

    grid = [0.01, 0.02, 0.05, 0.5]
    t = GymPolicyTuner(Agent(), window=10, action="grid", grid=grid)
    t.reset()
    assert t.propose(0, None) == 0.5
    with pytest.raises(ValueError, match="needs the grid"):
        GymPolicyTuner(lambda o: 0, window=10, action="grid")
    with pytest.raises(ValueError, match="outside"):
        GymPolicyTuner(lambda o: 9, window=10, action="grid", grid=grid).propose(0, None)


def test_bad_settings_are_named(controller):
    with pytest.raises(ValueError, match="reward must be one of"):
        LambdaTuningEnv("gaussian", reward="cost", controller=controller)
    with pytest.raises(ValueError, match="action must be"):
        LambdaTuningEnv("gaussian", action="discrete", controller=controller)
    with pytest.raises(ValueError, match="lambda_range"):
        LambdaTuningEnv("gaussian", lambda_range=(1.0, 0.1), controller=controller)
