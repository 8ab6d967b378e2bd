"""Writing a λ_g tuner: a class with reset / propose / observe, plugged into ``simulate``.

``ErrorScheduledTuner`` trusts the data (small λ_g) while the tracking error is large and
regularizes harder (large λ_g) once the loop has settled, where measurement noise dominates.
Run from the repository root: ``python examples/custom_tuner.py [--steps 300]``.
"""

import argparse

import numpy as np

from deepc_casadi import DeePC, Tuner, simulate
from deepc_casadi.presets import RECOMMENDED_LTI
from plants import GaussianNoise, collect_data, paper_lti


class ErrorScheduledTuner:
    """λ_g = ``small`` while the RMSE of y - r over the last ``window`` samples exceeds
    ``threshold``, else ``large``."""

    def __init__(self, small: float, large: float, threshold: float, window: int = 20):
        if not 0 < small <= large:
            raise ValueError(f"need 0 < small <= large, got small={small}, large={large}")
        self.small, self.large = small, large
        self.threshold, self.window = threshold, window
        self.reset()

    def reset(self) -> None:
        # called by simulate() at the start of every run
        self.lambda_history: list[float] = []

    def propose(self, t: int, history) -> float:
        # history holds the samples 0 .. t-1: y, u, r, lambda_g, status
        lo = max(0, t - self.window)
        err = history.y[lo:t] - history.r[lo:t]
        rmse = float(np.sqrt(np.mean(err**2)))
        lam = self.small if rmse > self.threshold else self.large
        self.lambda_history.append(lam)
        return lam

    def observe(self, t: int, history) -> None:
        """Nothing to learn: the schedule is fixed."""


parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=300)
args = parser.parse_args()

plant = paper_lti()
u_d, y_d = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
ctrl = DeePC(u_d, y_d, **RECOMMENDED_LTI)

tuner = ErrorScheduledTuner(small=1e3, large=1e6, threshold=5e-3)
assert isinstance(tuner, Tuner)  # the protocol is runtime-checkable
res = simulate(
    plant, ctrl, tuner, steps=args.steps, noise=GaussianNoise(1e-6), x0=[0.05, 0.0], seed=1
)
lam = res.lambda_g[res.control_start :]
print(
    f"failed steps: {res.n_failed}; steps at the small / large λ_g: "
    f"{np.sum(lam == 1e3)} / {np.sum(lam == 1e6)}"
)
print(f"max |y| over the last 100 steps: {np.abs(res.y_true[-100:]).max():.2e}")
