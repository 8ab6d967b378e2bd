"""Online against fixed data on a plant-parameter change (issue 26's demonstration).

The S-DeePC paper's 2x2 plant (plants.changes.paper_lti_change) changes at ``--change``
(``--change-kind B``: B's gain times ``--gain``; ``A``: the unstable A of its docstring).
Both controllers are built on the same ``--T`` samples of the nominal plant (u ~ N(0, 1e-3),
output noise N(0, 1e-6)) with RECOMMENDED_LTI; the online one runs with
``OnlineData(every=--every, probe=--probe)``, the fixed one with the same probing signal and
no updates (so the two differ only in the data). The closed loop tracks ``--ref`` from rest,
output noise N(0, 1e-6). Per seed (data and noise): the RMS tracking error before the change
(the ``--T``.. change window) and over the last ``--tail`` steps, the number of updates made
and refused. A controller "regulates" when its tail RMS is below ``--ok``.

Run:  python benchmarks/online_vs_fixed.py [--seeds 5] [--steps 1200] [--change 400]
"""

from __future__ import annotations

import argparse

import numpy as np

from deepc_casadi import DeePC, OnlineData, simulate
from deepc_casadi.presets import RECOMMENDED_LTI
from plants import GaussianNoise, collect_data
from plants.changes import paper_lti_change

UNSTABLE_A = [[0.49, 4.0], [-0.066, 1.51]]


def run(seed: int, args, online: bool) -> dict:
    if args.change_kind == "A":
        plant = paper_lti_change(A=UNSTABLE_A, change_step=args.change)
    else:
        plant = paper_lti_change(B_gain=args.gain, change_step=args.change)
    u, y = collect_data(plant.nominal, T=args.T, noise=GaussianNoise(1e-6), seed=seed)
    ctrl = DeePC(u, y, **RECOMMENDED_LTI)
    every = args.every if online else 10**9
    res = simulate(
        plant,
        ctrl,
        steps=args.steps,
        reference=args.ref,
        noise=GaussianNoise(1e-6),
        seed=100 + seed,
        x0=plant.state(args.x0),
        data=OnlineData(every=every, probe=args.probe, seed=200 + seed),
    )
    e = res.y - res.r
    before = e[args.T : args.change]
    tail = e[-args.tail :]
    ups = res.data_updates
    return dict(
        before=float(np.sqrt(np.mean(before**2))),
        tail=float(np.sqrt(np.mean(tail**2))),
        updates=sum(x.updated for x in ups),
        refused=sum(not x.updated for x in ups),
        failed=res.n_failed,
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--T", type=int, default=200)
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--change", type=int, default=400)
    ap.add_argument("--change-kind", choices=("A", "B"), default="B")
    ap.add_argument("--gain", type=float, default=0.5)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--probe", type=float, default=0.01)
    ap.add_argument("--ref", type=float, nargs=2, default=[0.05, -0.02])
    ap.add_argument("--x0", type=float, nargs=2, default=[0.0, 0.0])
    ap.add_argument("--tail", type=int, default=200)
    ap.add_argument("--ok", type=float, default=5e-3)
    args = ap.parse_args(argv)
    print(f"change {args.change_kind} at step {args.change}; {vars(args)}")
    print("| seed | data | RMS before | RMS last steps | regulates | updates | refused | failed |")
    print("|---|---|---|---|---|---|---|---|")
    count = {"fixed": 0, "online": 0}
    for seed in range(args.seeds):
        for label, online in (("fixed", False), ("online", True)):
            r = run(seed, args, online)
            ok = r["tail"] < args.ok
            count[label] += ok
            print(
                f"| {seed} | {label} | {r['before']:.2e} | {r['tail']:.2e} | {ok} | "
                f"{r['updates']} | {r['refused']} | {r['failed']} |",
                flush=True,
            )
    print(
        f"regulating after the change: fixed {count['fixed']}/{args.seeds}, "
        f"online {count['online']}/{args.seeds}"
    )


if __name__ == "__main__":
    main()
