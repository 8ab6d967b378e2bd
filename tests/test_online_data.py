"""simulate(..., data=OnlineData(...)): the closed loop's data replace the controller's."""

from __future__ import annotations

import numpy as np
import pytest

from deepc_casadi import DeePC, OnlineData, simulate
from deepc_casadi.online import excitation_margin
from deepc_casadi.presets import RECOMMENDED_LTI
from plants import GaussianNoise, collect_data
from plants.changes import paper_lti_change

T = 120


@pytest.fixture(scope="module")
def setup():
    plant = paper_lti_change(B_gain=0.5, change_step=60)
    u, y = collect_data(plant.nominal, T=T, noise=GaussianNoise(1e-6), seed=0)
    return plant, u, y


def _run(setup, data, steps=200, ctrl=None):
    plant, u, y = setup
    ctrl = ctrl or DeePC(u, y, **RECOMMENDED_LTI)
    res = simulate(
        plant,
        ctrl,
        steps=steps,
        reference=[0.05, -0.02],
        noise=GaussianNoise(1e-6),
        seed=3,
        x0=plant.state([0.0, 0.0]),
        data=data,
    )
    return ctrl, res


def test_updates_every_k_steps_from_the_last_window(setup):
    ctrl, res = _run(setup, OnlineData(every=15, probe=0.01, seed=1))
    steps = [e.step for e in res.data_updates]
    assert steps == list(range(T - 1, 200, 15))
    assert all(e.updated and e.reason == "updated" for e in res.data_updates)
    last = res.data_updates[-1].step
    np.testing.assert_array_equal(ctrl.u_data, res.u[last + 1 - T : last + 1])
    np.testing.assert_array_equal(ctrl.y_data, res.y[last + 1 - T : last + 1])
    depth = ctrl.T_ini + ctrl.horizon
    assert res.data_updates[-1].margin == pytest.approx(excitation_margin(ctrl.u_data, depth))
    assert res.n_failed == 0


def test_the_probe_is_applied_and_seeded(setup):
    _, plain = _run(setup, OnlineData(every=1000))
    _, a = _run(setup, OnlineData(every=1000, probe=0.05, seed=7))
    _, b = _run(setup, OnlineData(every=1000, probe=0.05, seed=7))
    np.testing.assert_array_equal(a.u, b.u)
    start = a.control_start
    dev = a.u[start:] - plain.u[start:]
    assert 0.02 < dev.std() < 0.2  # closed-loop inputs move with the probe as well


def test_a_low_margin_is_refused_and_the_data_kept(setup):
    plant, u, y = setup
    ctrl, res = _run(setup, OnlineData(every=20, min_rank_margin=0.99))
    assert res.data_updates and not any(e.updated for e in res.data_updates)
    assert "min_rank_margin" in res.data_updates[0].reason
    np.testing.assert_array_equal(ctrl.u_data, u)


def test_a_refused_update_is_recorded_and_the_run_goes_on(setup):
    plant, u, y = setup

    class Refusing(DeePC):
        def update_data(self, u_data, y_data):
            raise ValueError("u_data is not persistently exciting (test)")

    ctrl, res = _run(setup, OnlineData(every=30), ctrl=Refusing(u, y, **RECOMMENDED_LTI))
    assert res.data_updates and all("not persistently" in e.reason for e in res.data_updates)
    assert len(res.status) == 200


def test_bad_policies_are_refused(setup):
    plant, u, y = setup
    with pytest.raises(ValueError, match="data length"):
        _run(setup, OnlineData(every=5, window=T + 1))
    with pytest.raises(TypeError, match="OnlineData"):
        _run(setup, {"every": 5})
    with pytest.raises(ValueError, match="every"):
        OnlineData(every=0)
    with pytest.raises(ValueError, match="probe"):
        OnlineData(every=3, probe=float("nan"))
