"""Why S-DeePC behaves like a random λ_g: what its deployed decisions rest on (docs/tuners.md).

For each saved S-DeePC table (``compare`` keeps them in ``<out>/tuners/sarsa_*.npz`` with a
``.json`` beside them naming the data set), deploy it as ``compare`` does (ε = 0.35, learning
on) on the scenario's evaluation seeds and record every decision: the state, the action, the
action's visits and rank in the *trained* table's row (rank 1 = the offline greedy choice),
and whether the action was greedy under the table at that moment (online churn: the online
updates reorder the row). Prints one line per table and a total.

Run (the numbers of docs/tuners.md, after the runs of docs/results.md)::

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python benchmarks/sarsa_diagnosis.py \\
        --out runs/full_gaussian --seeds 3
"""

from __future__ import annotations

import argparse
import glob
import json
import warnings
from pathlib import Path

import numpy as np

from deepc_casadi import simulate
from deepc_casadi.experiments import get_scenario
from deepc_casadi.experiments.tasks import tuner_seed
from tuners import SarsaTuner


def deploy(path: str, sc, data_seed: int, seed: int) -> dict:
    """One deployed run of the table at ``path``, with every decision recorded."""
    tuner = SarsaTuner.load(path, seed=tuner_seed(seed))
    q0, v0 = tuner.q.copy(), tuner.visits.copy()
    rec = []
    select = tuner.select_action

    def recording(state):
        a = select(state)
        row = tuner.q[state]
        rank0 = 1 + int(np.sum(q0[state] > q0[(*state, a)]))
        rec.append((state, a, int(v0[(*state, a)]), rank0, bool(row[a] == row.max())))
        return a

    tuner.select_action = recording
    ctrl = sc.make_controller(data_seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(
            sc.make_plant(),
            ctrl,
            tuner,
            steps=sc.steps,
            reference=sc.reference,
            noise=sc.make_noise(),
            x0=sc.initial_state(),
            seed=seed,
            control_start=sc.control_start,
        )
    lam = res.lambda_g[np.isfinite(res.lambda_g)]
    feats = np.asarray(tuner.feature_history)
    tail = np.abs(res.y_true[-sc.window :]).max()
    return dict(rec=rec, lam=lam, feats=feats, tail=float(tail), visits=v0)


def summarize(runs: list[dict]) -> str:
    """One line of figures over the runs."""
    rec = [r for run in runs for r in run["rec"]]
    visits = np.array([r[2] for r in rec])
    greedy = np.array([r[4] for r in rec])
    ranks = np.array([r[3] for r in rec])[greedy]
    lam = np.concatenate([run["lam"] for run in runs])
    feats = np.concatenate([run["feats"] for run in runs])
    sw = np.mean([np.mean(np.diff(run["lam"]) != 0) for run in runs])
    blown = sum(run["tail"] > 1.0 for run in runs)
    return (
        f"decisions {len(rec)}: untried {100 * np.mean(visits == 0):.1f} %, visited ≤ 2 "
        f"{100 * np.mean(visits <= 2):.1f} %, greedy {100 * np.mean(greedy):.0f} % (their rank "
        f"in the trained row: median {np.median(ranks):.0f} of 101, rank 1 in "
        f"{100 * np.mean(ranks == 1):.0f} %); λ_g median {np.median(lam):.3g}, "
        f"≤ 0.03 {100 * np.mean(lam <= 0.03):.0f} %, switching {sw:.2f}; window ‖u‖₂ median "
        f"{np.median(feats[:, 0]):.3g}, M median {np.median(feats[:, 1]):.3g}; blown up "
        f"{blown}/{len(runs)}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="a compare output folder with tuners/")
    ap.add_argument("--scenario", default="gaussian")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument(
        "--data-seed", type=int, default=1, help="data set of tables whose metadata has none"
    )
    ap.add_argument("--steps", type=int, help="closed-loop samples (default the scenario's)")
    args = ap.parse_args()
    sc = get_scenario(args.scenario)
    if args.steps:
        sc = sc.with_steps(args.steps)
    allruns = []
    for meta in sorted(glob.glob(str(Path(args.out) / "tuners" / "sarsa_*.json"))):
        info = json.loads(Path(meta).read_text())
        path = str(Path(meta).with_suffix(".npz"))
        ds = int(info.get("data_seed", args.data_seed))
        runs = [deploy(path, sc, ds, s) for s in range(args.seeds)]
        allruns += runs
        v = runs[0]["visits"]
        tried = v.sum(axis=2) > 0
        per_state = (v > 0).sum(axis=2)[tried]
        print(
            f"{Path(path).name} (budget {info.get('budget')}, data set {ds}): visited states "
            f"{int(tried.sum())}, tried actions per visited state median "
            f"{np.median(per_state):.0f}; " + summarize(runs)
        )
    if allruns:
        print("all: " + summarize(allruns))


if __name__ == "__main__":
    main()
