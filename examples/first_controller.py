"""A first DeePC controller on the paper's 2×2 plant: collect data, build, run, plot.

Run from the repository root: ``python examples/first_controller.py [--steps 400] [--out DIR]``.
"""

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # write files, never open a window
import numpy as np

from deepc_casadi import DeePC, simulate
from deepc_casadi.presets import RECOMMENDED_LTI
from plants import GaussianNoise, collect_data, paper_lti
from tuners import FixedTuner

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=400)
parser.add_argument("--out", type=Path, default=Path("docs/figures"))
args = parser.parse_args()

# 1. data: 600 samples of white-noise input, measured with output noise N(0, 1e-6)
plant = paper_lti()
u_data, y_data = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)

# 2. the controller (T_ini=2, N=12, projection regularizer, lambda_g=1e6: see the preset)
ctrl = DeePC(u_data, y_data, **RECOMMENDED_LTI)


# 3. closed loop: start away from the origin, then follow a set-point step at t = 1 s
def reference(t: float) -> list[float]:
    return [0.0, 0.0] if t < 1.0 else [0.05, 0.0064]


res = simulate(
    plant,
    ctrl,
    FixedTuner(RECOMMENDED_LTI["lambda_g"]),
    steps=args.steps,
    reference=reference,
    noise=GaussianNoise(1e-6),
    x0=[0.05, 0.0],
    seed=1,
)
print(f"failed steps: {res.n_failed}, median solve time: {np.nanmedian(res.solve_time):.2e} s")
print(f"final outputs: {res.y_true[-1].round(4)}, reference: {res.r[-1]}")

# 4. the plot: outputs with their references, inputs (fallback steps would be shaded red)
fig = res.plot(title="DeePC on paper_lti(): regulation from x0 = [0.05, 0], then a set-point step")
args.out.mkdir(parents=True, exist_ok=True)
fig.savefig(args.out / "first_controller.png", dpi=110)
