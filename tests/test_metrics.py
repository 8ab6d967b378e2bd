"""The metrics beside J (deepc_casadi.experiments.metrics) against hand computations."""

import math

import numpy as np
import pytest

from deepc_casadi.experiments.metrics import (
    input_variation,
    resettle_steps,
    stage_cost,
    switching_rate,
    tail_rms,
)


def test_stage_cost_by_hand_and_by_loop():
    y = np.array([[1.0, 0.0], [2.0, -1.0], [0.5, 0.5]])
    u = np.array([[1.0], [0.0], [-2.0]])
    r = np.array([1.0, 0.0])
    # e = (0, 0), (1, -1), (-0.5, 0.5); Q = diag(1, 3): 0 + (1 + 3) + (0.25 + 0.75) = 5
    # R = 2: 2 (1 + 0 + 4) = 10
    assert stage_cost(y, u, r, Q=[1.0, 3.0], R=2.0) == pytest.approx(15.0)
    Q = np.array([[2.0, 0.5], [0.5, 1.0]])
    loop = sum((yt - r) @ Q @ (yt - r) + ut @ ut for yt, ut in zip(y[1:], u[1:], strict=True))
    assert stage_cost(y, u, r, Q=Q, start=1) == pytest.approx(loop)
    with pytest.raises(ValueError, match="Q must"):
        stage_cost(y, u, Q=np.ones(3))
    with pytest.raises(ValueError, match="same number"):
        stage_cost(y, u[:2])


def test_tail_rms_uses_only_the_tail():
    y = np.array([[100.0, 100.0], [1.0, -1.0], [3.0, 1.0]])
    # last two rows: (1 + 1 + 9 + 1) / 4 = 3
    assert tail_rms(y, tail=2) == pytest.approx(math.sqrt(3.0))
    assert tail_rms(y, r=[1.0, 1.0], tail=1) == pytest.approx(math.sqrt(2.0))
    with pytest.raises(ValueError, match="tail"):
        tail_rms(y, tail=4)


def test_input_variation_by_hand():
    u = np.array([[0.0, 1.0], [1.0, 1.0], [1.0, -1.0], [4.0, -1.0]])
    assert input_variation(u) == pytest.approx(1.0 + 4.0 + 9.0)
    assert input_variation(u, start=2) == pytest.approx(9.0)
    assert input_variation([[1.0]]) == 0.0


def test_switching_rate_by_hand():
    assert switching_rate([0.03] * 10) == 0.0
    assert switching_rate([1.0, 2.0, 1.0, 2.0]) == 1.0
    assert switching_rate([np.nan, 0.1, 0.1, 0.2, 0.2, 0.1]) == pytest.approx(2 / 4)
    assert math.isnan(switching_rate([0.1]))
    assert switching_rate([0.1, 0.1 * (1 + 1e-12)]) == 0.0


def test_resettle_steps_band_rules():
    y = np.zeros((20, 2))
    y[:10, 0] = 0.1 * (-1) ** np.arange(10)  # pre-change peak 0.1 -> default band 0.2
    y[10:14, 1] = [1.0, 0.5, 0.3, 0.21]
    y[14:, 1] = 0.19
    assert resettle_steps(y, change_step=10) == 4.0
    assert resettle_steps(y, change_step=10, band=0.4) == 2.0  # 0.3 at k = 12 is inside
    assert resettle_steps(y, change_step=10, factor=20.0) == 0.0  # never left the band
    # the window sets the band: the last 3 samples before the change peak at 0.1 too
    assert resettle_steps(y, change_step=10, window=3) == 4.0
    late = y.copy()
    late[-1, 0] = 5.0
    assert math.isnan(resettle_steps(late, change_step=10))
    with pytest.raises(ValueError, match="change_step"):
        resettle_steps(y, change_step=20)
    with pytest.raises(ValueError, match="band"):
        resettle_steps(y, change_step=10, band=0.0)
