"""DeePC-Hunt: episode gradient against central finite differences, and training lowers cost."""

import dataclasses
import warnings

import numpy as np
import pytest

from deepc_casadi import DeePC, simulate
from deepc_casadi.presets import RECOMMENDED_LTI
from plants import GaussianNoise, collect_data, paper_lti
from tuners.deepc_hunt import DeePCHuntTuner


@pytest.fixture(scope="module")
def plant_data():
    plant = paper_lti()
    u, y = collect_data(plant, T=400, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    return plant, u, y


@pytest.mark.slow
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


class _Weights:
    """A tuner that hands simulate fixed λ_g and λ_y (the optional lambda_y attribute)."""

    def __init__(self, lambda_g, lambda_y):
        self.lambda_g, self.lambda_y = lambda_g, lambda_y

    def reset(self):
        pass

    def propose(self, t, history):
        return self.lambda_g

    def observe(self, t, history):
        pass


def _limited(plant, limit):
    return dataclasses.replace(plant, u_min=np.full(2, -limit), u_max=np.full(2, limit))


@pytest.mark.parametrize("reg", ["l2", "l1"])
def test_episode_saturates_like_simulate(plant_data, reg):
    """With actuator limits active the episode is simulate's loop: the same cost, and its
    gradient is the central difference of simulate's own cost (not the episode's)."""
    plant, u, y = plant_data
    lim = _limited(plant, 0.1)
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg, reg_y=reg, lambda_g=0.03)  # no u bounds
    hunt = DeePCHuntTuner(lim, tune=("lambda_g", "lambda_y"), steps=20)
    lam = {"lambda_g": 0.03, "lambda_y": 1e4}
    x0 = np.array([0.05, 0.0])

    def sim_cost(lambda_g, lambda_y):
        res = simulate(lim, ctrl, _Weights(lambda_g, lambda_y), steps=2 + 20, x0=x0)
        return res.stage_cost[2:].sum(), res

    J, grad = hunt.episode(ctrl, lam, x0)
    J_sim, res = sim_cost(lam["lambda_g"], lam["lambda_y"])
    assert res.info["saturated_steps"] > 5 and not res.fallback.any()
    # some input samples are inside the limits, so the derivative is not all masked
    assert np.any(np.abs(res.u[2:]) < 0.1 - 1e-9)
    np.testing.assert_allclose(J, J_sim, rtol=1e-10)
    e = 1e-6  # in log λ
    for j, name in enumerate(hunt.tune):
        up, dn = dict(lam), dict(lam)
        up[name] *= np.exp(e)
        dn[name] *= np.exp(-e)
        fd = (sim_cost(**up)[0] - sim_cost(**dn)[0]) / (2 * e)
        assert abs(grad[j] - fd) <= 1e-4 * max(abs(fd), abs(grad[0]) * 1e-6, 1e-12), (name, fd)


def test_open_loop_window_follows_the_controller_bounds(plant_data):
    """Bounds that exclude 0 move simulate's open-loop input; the episode fills its first
    window the same way (cost equal to simulate's)."""
    plant, u, y = plant_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", lambda_g=0.1, u_min=[0.01, -1], u_max=1)
    hunt = DeePCHuntTuner(plant, steps=10)
    x0 = np.array([0.02, 0.0])
    J, _ = hunt.episode(ctrl, {"lambda_g": 0.1}, x0, gradient=False)
    res = simulate(plant, ctrl, steps=12, x0=x0)
    np.testing.assert_array_equal(res.u[:2], [[0.01, 0.0], [0.01, 0.0]])
    np.testing.assert_allclose(J, res.stage_cost[2:].sum(), rtol=1e-10)


def test_tuned_lambda_y_is_applied_by_simulate(plant_data):
    plant, u, y = plant_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", reg_y="l2", lambda_g=0.1, lambda_y=1e2)
    hunt = DeePCHuntTuner(
        plant, tune=("lambda_g", "lambda_y"), epochs=2, steps=10, x0=[0.02, 0.0], lr=0.5
    )
    hunt.fit(ctrl)
    assert hunt.lambda_y is not None and hunt.lambda_y != ctrl.lambda_y
    used = []
    kw = dict(steps=10, x0=[0.02, 0.0], reference=[0.01, 0.0])
    res = simulate(plant, ctrl, hunt, **kw, callback=lambda t, s: used.append(s.lambda_y))
    assert used == [hunt.lambda_y] * 8
    # the same loop as a controller built with the tuned weights
    same = DeePC(
        u, y, T_ini=2, horizon=12, reg_g="l2", reg_y="l2", lambda_g=hunt.lambda_g,
        lambda_y=hunt.lambda_y,
    )  # fmt: skip
    np.testing.assert_allclose(simulate(plant, same, **kw).u, res.u, rtol=0, atol=1e-12)
    # tuning λ_g alone leaves λ_y to the controller
    only_g = DeePCHuntTuner(plant, epochs=1, steps=5, x0=[0.02, 0.0])
    only_g.fit(ctrl)
    assert only_g.lambda_y is None
    used.clear()
    simulate(plant, ctrl, only_g, **kw, callback=lambda t, s: used.append(s.lambda_y))
    assert used == [ctrl.lambda_y] * 8


def test_argument_errors_name_the_argument(plant_data):
    plant, u, y = plant_data
    with pytest.raises(ValueError, match=r"x0 must hold nx = 2 finite numbers .* 3 value"):
        DeePCHuntTuner(plant, x0=[0.0, 0.0, 0.0])
    ctrl = DeePC(u, y, T_ini=2, horizon=8, reg_g="l2", reg_y="l2")
    drawn = DeePCHuntTuner(plant, epochs=1, steps=3, x0=lambda rng: np.zeros(3))
    with pytest.raises(ValueError, match=r"x0\(rng\) must hold nx = 2"):
        drawn.fit(ctrl)
    with pytest.raises(ValueError, match=r"x0 must hold nx = 2"):
        DeePCHuntTuner(plant).episode(ctrl, {}, np.zeros(5))
    with pytest.raises(
        ValueError, match=r"reference must be a scalar or a \(2,\) vector.*\(8, 2\)"
    ):
        DeePCHuntTuner(plant, reference=np.ones((8, 2)))
    with pytest.raises(TypeError, match="reference must be a scalar"):
        DeePCHuntTuner(plant, reference="0.1")
    # a scalar set-point is the (p,) vector of it
    x0 = np.array([0.02, 0.0])
    a = DeePCHuntTuner(plant, steps=5, reference=0.01).episode(ctrl, {}, x0, gradient=False)
    b = DeePCHuntTuner(plant, steps=5, reference=[0.01, 0.01]).episode(ctrl, {}, x0, gradient=False)
    assert a[0] == b[0]
    # numpy integers are integers; bools and floats are not
    hunt = DeePCHuntTuner(plant, epochs=np.int64(2), steps=np.int32(3))
    assert (hunt.epochs, hunt.steps) == (2, 3) and type(hunt.epochs) is int
    with pytest.raises(TypeError, match="epochs must be an integer >= 1, got bool"):
        DeePCHuntTuner(plant, epochs=True)
    with pytest.raises(TypeError, match="steps must be an integer >= 1, got float"):
        DeePCHuntTuner(plant, steps=2.5)
    with pytest.raises(ValueError, match="epochs must be an integer >= 1, got 0"):
        DeePCHuntTuner(plant, epochs=0)
    with pytest.raises(TypeError, match="lr must be a finite number > 0"):
        DeePCHuntTuner(plant, lr=True)
    with pytest.raises(TypeError, match="noise_variance must be a finite number >= 0"):
        DeePCHuntTuner(plant, noise_variance="1e-6")


def test_start_outside_bounds_warns_and_bounds_option(plant_data):
    plant, u, y = plant_data
    ctrl = DeePC(u, y, **RECOMMENDED_LTI)  # λ_g = 1e6
    kw = dict(epochs=1, steps=5, x0=[0.02, 0.0], noise_variance=1e-6, seed=0)
    hunt = DeePCHuntTuner(plant, **kw)
    with pytest.warns(UserWarning, match=r"lambda_g = 1e\+06 lies outside bounds = \(1e-05, 1"):
        lam = hunt.fit(ctrl)
    assert hunt.history[0].lambdas["lambda_g"] == 1e5 and 1e-5 <= lam <= 1e5
    # wider bounds: no warning, the first episode runs at the start, and the first Rprop
    # step is lr in log λ against the gradient's sign
    wide = DeePCHuntTuner(plant, bounds=(1e-5, 1e8), **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lam = wide.fit(ctrl)
    g0 = wide.history[0].gradient["lambda_g"]
    assert wide.history[0].lambdas["lambda_g"] == 1e6 and g0 != 0
    np.testing.assert_allclose(lam, 1e6 * np.exp(-0.1 * np.sign(g0)), rtol=1e-12)
    for bad in [(1e5, 1e-5), (0.0, 1.0), (1.0,), "ab", (1.0, float("inf"))]:
        with pytest.raises((TypeError, ValueError), match=r"bounds"):
            DeePCHuntTuner(plant, bounds=bad)


# ---------------------------------------------------------------- data windows, batches, starts
def test_data_windows_are_sampled_as_the_original_does(plant_data):
    plant, u, y = plant_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", lambda_g=0.03, codegen=False)
    hunt = DeePCHuntTuner(plant, epochs=1, steps=10, x0="data", data=(u, y), seed=5)
    hunt.fit(ctrl)
    # the surrogate's states along the data's inputs, from its x0 (zeros)
    xs, _ = plant.simulate_open_loop(u)
    np.testing.assert_allclose(hunt._states, xs, atol=1e-12)
    # the start index is uniform in [T_ini, T] from the seed stream (int64: no wrap at 256)
    rng = np.random.default_rng(5)
    tau = int(rng.integers(2, len(u) + 1))
    x0, (u_ini, y_ini) = hunt._start(ctrl, np.random.default_rng(5))
    np.testing.assert_array_equal(x0, xs[tau])
    np.testing.assert_array_equal(u_ini, u[tau - 2 : tau])
    np.testing.assert_array_equal(y_ini, y[tau - 2 : tau])
    draws = [int(np.random.default_rng(s).integers(2, len(u) + 1)) for s in range(40)]
    assert max(draws) > 256
    with pytest.raises(ValueError, match="needs data"):
        DeePCHuntTuner(plant, x0="data")
    with pytest.raises(ValueError, match="'data'"):
        DeePCHuntTuner(plant, x0="date", data=(u, y))


def test_gradient_with_a_data_window_matches_central_differences(plant_data):
    plant, u, y = plant_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", lambda_g=0.03, codegen=False)
    hunt = DeePCHuntTuner(plant, steps=15)
    xs, _ = plant.simulate_open_loop(u)
    tau = 137
    window = (u[tau - 2 : tau], y[tau - 2 : tau])
    lam = {"lambda_g": 0.03}
    J, grad = hunt.episode(ctrl, lam, xs[tau], window=window)
    e = 1e-6
    hi = hunt.episode(ctrl, {"lambda_g": 0.03 * np.exp(e)}, xs[tau], gradient=False, window=window)
    lo = hunt.episode(ctrl, {"lambda_g": 0.03 * np.exp(-e)}, xs[tau], gradient=False, window=window)
    fd = (hi[0] - lo[0]) / (2 * e)
    assert abs(grad[0] - fd) <= 1e-4 * max(abs(fd), 1e-12)
    # the window replaces the open-loop fill: a different cost than from the state alone
    assert J != hunt.episode(ctrl, lam, xs[tau], gradient=False)[0]


def test_batch_averages_episodes(plant_data):
    plant, u, y = plant_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", lambda_g=0.03, codegen=False)
    hunt = DeePCHuntTuner(plant, epochs=1, steps=8, x0="data", data=(u, y), seed=2, batch=2)
    hunt.fit(ctrl)
    rng = np.random.default_rng(2)
    costs = []
    for _ in range(2):
        x0, window = hunt._start(ctrl, rng)
        costs.append(hunt.episode(ctrl, {"lambda_g": 0.03}, x0, window=window)[0])
    assert hunt.history[0].cost == pytest.approx(np.mean(costs), rel=1e-12)


def test_multiple_starts_pick_the_lowest_evaluation_cost(plant_data):
    from tuners import HankeRausTuner

    plant, u, y = plant_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", lambda_g=0.03, codegen=False)
    kw = dict(epochs=2, steps=10, x0="data", data=(u, y), seed=3, eval_episodes=2)
    hunt = DeePCHuntTuner(plant, starts=[0.03, 1e3, "hanke_raus", "controller"], **kw)
    lam = hunt.fit(ctrl)
    assert len(hunt.runs) == 4
    hr = HankeRausTuner().fit(ctrl, y_ref=[1.0, 1.0])
    assert hunt.runs[2]["start"] == pytest.approx(hr)
    # every start trains on the same episodes: the two starts at 0.03 give the same run
    assert [h.cost for h in hunt.runs[0]["history"]] == [h.cost for h in hunt.runs[3]["history"]]
    best = min(hunt.runs, key=lambda r: r["eval_cost"])
    assert lam == best["lambda_g"] and hunt.history is best["history"]
    # the evaluation is the mean cost over the common episodes, recomputed here
    rng = np.random.default_rng([3, 1])
    costs = []
    for _ in range(2):
        x0, window = hunt._start(ctrl, rng)
        costs.append(hunt.episode(ctrl, {"lambda_g": lam}, x0, gradient=False, window=window)[0])
    assert best["eval_cost"] == pytest.approx(np.mean(costs), rel=1e-12)
    with pytest.raises(ValueError, match="a start must be"):
        DeePCHuntTuner(plant, starts=["hr"])
    with pytest.raises(ValueError, match="starts"):
        DeePCHuntTuner(plant, starts=[-1.0])
