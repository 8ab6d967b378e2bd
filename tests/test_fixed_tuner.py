import numpy as np
import pytest

from deepc_casadi import DeePC, Tuner, simulate
from plants import GaussianNoise, collect_data, paper_lti
from tuners import FixedTuner


@pytest.mark.slow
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


@pytest.mark.parametrize("bad, shown", [("0.1", "'0.1'"), (True, "True"), (None, "None")])
def test_fixed_tuner_refuses_strings_and_bools(bad, shown):
    """As DeePC's weights and simulate's proposals: not converted, refused by name."""
    with pytest.raises(TypeError, match=f"lambda_g must be a finite number > 0, got {shown}"):
        FixedTuner(bad)
    for ok in (np.float32(0.5), np.int64(2), 3):
        assert FixedTuner(ok).lambda_g == float(ok) and type(FixedTuner(ok).lambda_g) is float
