"""Speed of the tuners on the paper system (medians; not a timed test).

* SARSA: one ``propose`` (window features, binning, ε-greedy choice, SARSA update) on a
  40-sample window of a closed-loop history — target ≤ 50 µs;
* Hanke-Raus: one ``fit`` on the controller's data (T = 600, T_ini = 2, N = 12) — target
  ≤ 100 ms (the paper reports 2–3 s for Hanke whenever the noise changes);
* DeePC-Hunt: one epoch = one 40-step episode with its gradient, ℓ1 and ℓ2.

Run:  python benchmarks/bench_tuners.py [--repeats 2000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from deepc_casadi import DeePC, simulate
from plants import GaussianNoise, collect_data, paper_lti
from tuners import DeePCHuntTuner, HankeRausTuner, SarsaTuner


def median_time(fn, repeats: int) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2000)
    args = ap.parse_args()
    plant = paper_lti()
    u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l1", lambda_g=0.03)

    # SARSA: a history from a short closed loop, then propose() on it repeatedly
    sarsa = SarsaTuner(ranges=(0.5, 0.01), seed=0)
    res = simulate(plant, ctrl, sarsa, steps=120, noise=GaussianNoise(1e-6), seed=1)
    from deepc_casadi.simulate import ClosedLoopHistory

    hist = ClosedLoopHistory(
        plant.dt,
        res.y,
        res.u,
        res.r,
        res.lambda_g,
        ctrl.spec.Q,
        ctrl.spec.R,
        t=120,
        control_start=2,
        status=res.status,
    )
    t_sarsa = median_time(lambda: sarsa.propose(120, hist), args.repeats)

    hr = HankeRausTuner(on_l1="ignore")
    t_hr = median_time(lambda: hr.fit(ctrl, [1.0, 0.5]), 20)

    rows = [
        ("SARSA propose (decision + update)", t_sarsa, "<= 50 us"),
        ("Hanke-Raus fit", t_hr, "<= 100 ms"),
    ]
    for reg in ("l1", "l2"):
        c = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg, lambda_g=0.03)
        hunt = DeePCHuntTuner(plant, steps=40, x0=[0.05, 0.0])
        lam = {"lambda_g": 0.03, "lambda_y": 1e4}
        t_ep = median_time(lambda c=c, hunt=hunt, lam=lam: hunt.episode(c, lam, plant.x0 + 0.05), 3)
        rows.append((f"DeePC-Hunt epoch, 40 steps, {reg}", t_ep, ""))
    print(f"{'what':40} {'median':>12}  target")
    for name, t, target in rows:
        unit = f"{t * 1e6:9.1f} us" if t < 1e-3 else f"{t * 1e3:9.2f} ms"
        print(f"{name:40} {unit:>12}  {target}")


if __name__ == "__main__":
    main()
