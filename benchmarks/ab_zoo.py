"""Two or more source trees of deepc_casadi on zoo cases' replayed ℓ1 windows, interleaved.

For each case, every tree's default controller (solver ``--solver``, ℓ1) solves each replayed
window in turn, the order rotated window by window. Printed per case and tree: median, mean
and largest ms per step (``Solution.solve_time``), certified steps, and the largest relative
cost difference against the first tree on the windows both certify.

Run:  python benchmarks/ab_zoo.py TREE [TREE ...] [--cases unstable-2x2,pulley] [--windows 24]
"""

# ruff: noqa: E402 - the trees are loaded before plants imports the package
import argparse

import numpy as np
from source_trees import load_tree

cli = argparse.ArgumentParser()
cli.add_argument("trees", nargs="+")
cli.add_argument("--cases", default="unstable-2x2,pulley,linear-3x3,oscillating-masses")
cli.add_argument("--windows", type=int, default=24)
cli.add_argument("--solver", default="proxqp")
cli.add_argument("--reg", default="l1")
ARGS = cli.parse_args()


load = load_tree


MODS = [load(f"dc_tree{i}", t) for i, t in enumerate(ARGS.trees)]
from plants import zoo

for name in ARGS.cases.split(","):
    case = zoo.build(name)
    windows = zoo.replay_windows(case, ARGS.windows)
    ctrls = [M.DeePC(**case.deepc_kwargs(ARGS.reg), solver=ARGS.solver) for M in MODS]
    nt = len(ctrls)
    times = [[] for _ in ctrls]
    certified = [0] * nt
    costs = np.full((nt, len(windows)), np.nan)
    for k, w in enumerate(windows):
        for j in range(nt):
            i = (j + k) % nt
            s = ctrls[i].solve(*w)
            times[i].append(s.solve_time * 1e3)
            if s.ok:
                certified[i] += 1
                costs[i, k] = s.cost
    print(f"== {name} ({ARGS.reg}, {ARGS.solver}, {len(windows)} windows)")
    for i, t in enumerate(ARGS.trees):
        both = np.isfinite(costs[0]) & np.isfinite(costs[i])
        dc = np.abs(costs[i, both] - costs[0, both]) / np.maximum(np.abs(costs[0, both]), 1e-9)
        print(
            f"  {t[-24:]:>24s}  median {np.median(times[i]):7.2f}  mean {np.mean(times[i]):7.2f}"
            f"  max {np.max(times[i]):7.1f} ms  certified {certified[i]}/{len(windows)}"
            f"  cost diff {dc.max(initial=0.0):.1e}",
            flush=True,
        )
