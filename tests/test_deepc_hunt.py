"""DeePC-Hunt: episode gradient against central finite differences, and training lowers cost."""

import numpy as np
import pytest

from deepc_casadi import DeePC, simulate
from plants import GaussianNoise, collect_data, paper_lti
from tuners.deepc_hunt import DeePCHuntTuner


@pytest.fixture(scope="module")
def plant_data():
    plant = paper_lti()
    u, y = collect_data(plant, T=400, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    return plant, u, y


@pytest.mark.parametrize("reg_g,reg_y", [("l1", "l1"), ("l2", "l2")])
def test_gradient_matches_central_differences(plant_data, reg_g, reg_y):
    plant, u, y = plant_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg_g, reg_y=reg_y, lambda_g=0.03)
    hunt = DeePCHuntTuner(plant, tune=("lambda_g", "lambda_y"), steps=20)
    lam = {"lambda_g": 0.03, "lambda_y": 1e4}
    x0 = np.array([0.05, 0.0])
    _, grad = hunt.episode(ctrl, lam, x0)
    for j, name in enumerate(hunt.tune):
        e = 1e-6  # in log λ
        hi, lo = dict(lam), dict(lam)
        hi[name] *= np.exp(e)
        lo[name] *= np.exp(-e)
        fd = (
            hunt.episode(ctrl, hi, x0, gradient=False)[0]
            - hunt.episode(ctrl, lo, x0, gradient=False)[0]
        ) / (2 * e)
        scale = max(abs(fd), abs(grad[0]) * 1e-6, 1e-12)
        assert abs(grad[j] - fd) <= 1e-4 * scale, (name, grad[j], fd)


def test_few_epochs_lower_the_cost(plant_data):
    plant, u, y = plant_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l1", lambda_g=0.03)
    hunt = DeePCHuntTuner(plant, epochs=4, steps=20, x0=[0.05, 0.0], lr=0.3)
    lam = hunt.fit(ctrl)
    costs = [h.cost for h in hunt.history]
    assert min(costs[1:]) < costs[0] * 0.999
    assert all(h.failed_steps == 0 for h in hunt.history)
    assert 1e-5 <= lam <= 1e5 and hunt.fit_time > 0
    # as a Tuner it proposes the tuned value
    res = simulate(plant, ctrl, hunt, steps=8, x0=[0.05, 0.0])
    np.testing.assert_array_equal(res.lambda_g[2:], lam)
    # and records its proposals, as every built-in tuner does; reset forgets the run only
    np.testing.assert_array_equal(hunt.lambda_history, res.lambda_g[res.control_start :])
    assert hunt.lambda_history.shape == (8 - res.control_start,)
    hunt.reset()
    assert hunt.lambda_history.size == 0 and hunt.lambda_g == lam


def test_episode_noise_is_a_fixed_realisation(plant_data):
    plant, u, y = plant_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", lambda_g=0.1)
    hunt = DeePCHuntTuner(plant, steps=15)
    lam = {"lambda_g": 0.1, "lambda_y": 1e4}
    v = np.random.default_rng(0).normal(0, 1e-3, (17, 2))
    J1, g1 = hunt.episode(ctrl, lam, np.array([0.02, 0.0]), noise=v)
    J2, g2 = hunt.episode(ctrl, lam, np.array([0.02, 0.0]), noise=v)
    J0, _ = hunt.episode(ctrl, lam, np.array([0.02, 0.0]))
    assert J1 == J2 and np.array_equal(g1, g2) and J1 != J0
    e = 1e-6
    hi, lo = dict(lam), dict(lam)
    hi["lambda_g"] *= np.exp(e)
    lo["lambda_g"] *= np.exp(-e)
    fd = (
        hunt.episode(ctrl, hi, np.array([0.02, 0.0]), noise=v, gradient=False)[0]
        - hunt.episode(ctrl, lo, np.array([0.02, 0.0]), noise=v, gradient=False)[0]
    ) / (2 * e)
    assert abs(g1[0] - fd) <= 1e-4 * abs(fd)
    with pytest.raises(ValueError, match="noise must have shape"):
        hunt.episode(ctrl, lam, np.zeros(2), noise=np.zeros((3, 2)))


def test_bad_options_and_unfitted(plant_data):
    plant, _, _ = plant_data
    with pytest.raises(ValueError, match="tune must name"):
        DeePCHuntTuner(plant, tune=("lambda_q",))
    with pytest.raises(ValueError, match="optimizer"):
        DeePCHuntTuner(plant, optimizer="sgd")
    with pytest.raises(RuntimeError, match="before fit"):
        DeePCHuntTuner(plant).propose(0, None)
