"""Two or more source trees of deepc_casadi on zoo cases' replayed ℓ1 windows, interleaved.

For each case, every tree's default controller (solver ``--solver``, ℓ1) solves each replayed
window in turn, the order rotated window by window; with ``--closed-loop``, the windows of the
case's closed loop (``plants.zoo.closed_loop``) driven by the first tree's controller instead
(every tree solves each).
Printed per case and tree: median, mean and largest ms per step (``Solution.solve_time``),
certified steps, and the largest relative cost difference against the first tree on the
windows both certify.

Run:  python benchmarks/ab_zoo.py TREE [TREE ...] [--cases unstable-2x2,pulley] [--windows 24]
      [--closed-loop]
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
cli.add_argument("--closed-loop", action="store_true", help="closed-loop windows (--windows steps)")
ARGS = cli.parse_args()


load = load_tree


MODS = [load(f"dc_tree{i}", t) for i, t in enumerate(ARGS.trees)]
from plants import zoo


def compare(name: str) -> None:
    """One case: every tree's controller on the same windows, the report lines."""
    case = zoo.build(name)
    n_w = ARGS.windows
    ctrls = [M.DeePC(**case.deepc_kwargs(ARGS.reg), solver=ARGS.solver) for M in MODS]
    nt = len(ctrls)
    times = [[] for _ in ctrls]
    certified = [0] * nt
    costs = np.full((nt, n_w), np.nan)

    def solve_all(k, w):
        u0 = None
        for j in range(nt):
            i = (j + k) % nt
            s = ctrls[i].solve(*w)
            times[i].append(s.solve_time * 1e3)
            if s.ok:
                certified[i] += 1
                costs[i, k] = s.cost
            if i == 0:
                u0 = s.u[0] if s.ok else np.zeros(case.m)
        return u0

    if ARGS.closed_loop:
        zoo.closed_loop(case, n_w, solve_all)
    else:
        for k, w in enumerate(zoo.replay_windows(case, n_w)):
            solve_all(k, w)
    n_w = len(times[0])
    source = "closed-loop steps" if ARGS.closed_loop else "windows"
    print(f"== {name} ({ARGS.reg}, {ARGS.solver}, {n_w} {source})")
    for i, t in enumerate(ARGS.trees):
        both = np.isfinite(costs[0]) & np.isfinite(costs[i])
        dc = np.abs(costs[i, both] - costs[0, both]) / np.maximum(np.abs(costs[0, both]), 1e-9)
        print(
            f"  {t[-24:]:>24s}  median {np.median(times[i]):7.2f}  mean {np.mean(times[i]):7.2f}"
            f"  max {np.max(times[i]):7.1f} ms  certified {certified[i]}/{n_w}"
            f"  cost diff {dc.max(initial=0.0):.1e}",
            flush=True,
        )


for case_name in ARGS.cases.split(","):
    compare(case_name)
