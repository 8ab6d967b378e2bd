"""The four built-in tuners on the paper's plant and settings, at a small scale.

A miniature of ``benchmarks/compare_tuners.py``: one data set, one short closed-loop run per
tuner under the paper's noise (variance doubling at t = 6 s; visible only with ``--steps``
above 600), small training budgets. Run from the repository root:
``python examples/compare_tuners_small.py [--steps 400] [--budget 1]``.
"""

import argparse

import numpy as np

from deepc_casadi import DeePC, simulate
from deepc_casadi.presets import PAPER_LTI
from plants import GaussianNoise, collect_data, gaussian_doubling, paper_lti
from tuners import DeePCHuntTuner, FixedTuner, HankeRausTuner, SarsaTuner

parser = argparse.ArgumentParser()
parser.add_argument("--steps", type=int, default=400)
parser.add_argument("--budget", type=int, default=1, help="scales the training effort")
args = parser.parse_args()

plant = paper_lti()
u_d, y_d = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
# the paper's settings (l1, lambda_g = 0.03), solved by DAQP with proxqp as the second opinion
ctrl = DeePC(u_d, y_d, **PAPER_LTI, solver="daqp", fallback_solver="proxqp")
noise = gaussian_doubling(1e-6, 6.0)

# offline stages: Hanke-Raus from the data, DeePC-Hunt on a surrogate, SARSA on a simulator
hr = HankeRausTuner(on_l1="ignore")  # its score is derived for ||g||², used here on ||g||₁
hr.fit(ctrl, y_ref=[1.0, 0.5])  # a set-point direction: the score is 0 for r = 0
hunt = DeePCHuntTuner(
    plant, epochs=3 * args.budget, steps=30, x0=[0.02, 0.0], seed=0, noise_variance=1e-6
)
hunt.fit(ctrl)
sarsa = SarsaTuner(actions=[0.006, 0.03, 0.1, 0.3], bins=11, seed=0)
sarsa.train(
    plant,
    ctrl,
    mode="grid",
    samples_per_action=100 * args.budget,
    noise=noise,
    seed=2,
    progress=False,
)

tuners = {
    "fixed 0.03": FixedTuner(0.03),
    "Hanke-Raus": hr,
    "DeePC-Hunt": hunt,
    "S-DeePC": sarsa,
}
print(f"{'tuner':12} {'mean λ_g':>9} {'RMSE y':>9} {'mean stage cost':>16} {'unsolved':>9}")
for name, tuner in tuners.items():
    res = simulate(plant, ctrl, tuner, steps=args.steps, noise=noise, seed=3)
    lam = np.nanmean(res.lambda_g)
    rmse = np.sqrt(np.mean((res.y - res.r) ** 2))
    print(f"{name:12} {lam:9.3g} {rmse:9.3g} {res.stage_cost.mean():16.3g} {res.n_failed:9d}")
