import numpy as np
import pytest

from deepc_casadi import DeePC, Tuner, simulate
from plants import GaussianNoise, collect_data, paper_lti
from tuners import FixedTuner


def test_fixed_tuner_equals_controller_default():
    plant = paper_lti()
    u, y = collect_data(plant, T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=2)
    kw = dict(steps=30, reference=[0.0, 0.0], noise=GaussianNoise(1e-6), x0=[0.02, 0.0], seed=5)
    c1 = DeePC(u, y, reg_g="l2", lambda_g=0.05)
    c2 = DeePC(u, y, reg_g="l2", lambda_g=0.9)
    tuner = FixedTuner(0.05)
    assert isinstance(tuner, Tuner)
    a = simulate(plant, c1, None, **kw)
    b = simulate(plant, c2, tuner, **kw)  # the tuner overrides c2's own 0.9
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(b.lambda_g[2:], 0.05)
    assert tuner.lambda_history.shape == (28,)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_fixed_tuner_rejects_bad_values(bad):
    with pytest.raises(ValueError, match="lambda_g must be a finite number > 0"):
        FixedTuner(bad)
