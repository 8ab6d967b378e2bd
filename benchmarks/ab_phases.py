"""Per-phase step times of several source trees of deepc_casadi in one process, on the paper
system's closed-loop windows (ab_trees.py's "closed-loop" scenario): for each configuration,
the trees' controllers solve each window in turn (the order rotated window by window) and the
medians of the step and of each phase of ``sol.info["times"]`` are printed per tree, with the
ratio to the first tree. Answers (status, cost repr, u and g bytes) are compared against the
first tree's: "differing" counts the windows of every other tree that differ.

Run:  python benchmarks/ab_phases.py TREE [TREE ...] [--windows 200]
      [--configs l2:daqp:reuse,l1:proxqp:every] [--zoo two-tank]
(configs reg:solver:reuse|every; --zoo: that zoo case's controller and replayed data windows;
"cpu-sum" is the process CPU time of the tree's solves)
"""

# ruff: noqa: E402, E501 - the trees are loaded before plants imports the package; report lines
import argparse
import importlib
import time

import numpy as np
from source_trees import load_tree

cli = argparse.ArgumentParser()
cli.add_argument("trees", nargs="+")
cli.add_argument("--windows", type=int, default=200)
cli.add_argument("--configs", default="l2:daqp:reuse,l2:proxqp:reuse,l1:proxqp:reuse,l1:daqp:reuse")
cli.add_argument("--zoo", default="", help="a plants.zoo case's replayed windows instead")
ARGS = cli.parse_args()


load = load_tree


MODS = [load(f"dc_tree{i}", t) for i, t in enumerate(ARGS.trees)]
importlib.import_module("dc_tree0.presets")
from plants import GaussianNoise, collect_data, paper_lti, zoo

A = MODS[0]
W = ARGS.windows
plant = paper_lti()
u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
c0 = A.DeePC(u, y, **dict(A.presets.PAPER_LTI), solver="daqp")
res = A.simulate(
    plant, c0, steps=W + 2, reference=0.0, noise=GaussianNoise(1e-6), x0=[0.05, 0.0], seed=2
)
uw, yw = res.u, res.y
r = np.zeros(2)
WINDOWS = [(uw[k : k + 2], yw[k : k + 2], r) for k in range(W)]
CASE = zoo.build(ARGS.zoo) if ARGS.zoo else None
if CASE is not None:
    WINDOWS = zoo.replay_windows(CASE, W)
PH = ("data", "kkt_reuse", "solver", "polish", "checks")
for cfg in ARGS.configs.split(","):
    reg, solver, mode = cfg.split(":")
    ctrls = []
    for M in MODS:
        if CASE is None:
            ct = M.DeePC(u, y, T_ini=2, horizon=12, reg_g=reg, reg_y="l1", solver=solver)
        else:
            ct = M.DeePC(**CASE.deepc_kwargs(reg), solver=solver)
        ct.reuse_active_set = mode == "reuse"
        ctrls.append(ct)
    nt = len(ctrls)
    steps = [[] for _ in ctrls]
    cpu = [[] for _ in ctrls]
    phases = [[] for _ in ctrls]
    diffs = 0
    nw = min(W if reg != "l1" or CASE is not None else W // 2, len(WINDOWS))
    for k in range(nw):
        args = WINDOWS[k]
        sols = [None] * nt
        for j in range(nt):
            i = (j + k) % nt
            c1 = time.process_time()
            sols[i] = ctrls[i].solve(*args)
            cpu[i].append(time.process_time() - c1)
        for i, s in enumerate(sols):
            steps[i].append(s.solve_time)
            t = s.info["times"]
            phases[i].append([t.get(p, 0.0) for p in PH])
            if i and not (
                repr(s.cost) == repr(sols[0].cost)
                and s.u.tobytes() == sols[0].u.tobytes()
                and s.g.tobytes() == sols[0].g.tobytes()
                and str(s.status) == str(sols[0].status)
            ):
                diffs += 1
                if diffs <= 3:
                    print(
                        "DIFF",
                        i,
                        k,
                        repr(s.cost),
                        repr(sols[0].cost),
                        s.status,
                        sols[0].status,
                        s.u.tobytes() == sols[0].u.tobytes(),
                        s.g.tobytes() == sols[0].g.tobytes(),
                        s.info.get("solver"),
                        sols[0].info.get("solver"),
                    )
    m0 = np.median(steps[0])
    print(f"== {cfg} n={nw} differing answers vs tree 0: {diffs}")
    for i, t in enumerate(ARGS.trees):
        ph = np.median(np.array(phases[i]), axis=0) * 1e6
        st = np.median(steps[i])
        rest = np.median(np.array(steps[i]) - np.array(phases[i]).sum(axis=1)) * 1e6
        print(
            f"  {t[-14:]:>14s} step {st * 1e3:.4f} ms x{st / m0:.3f} cpu-sum {np.sum(cpu[i]):.3f} s | "
            + " ".join(f"{p} {v:7.1f}" for p, v in zip(PH, ph, strict=True))
            + f" rest {rest:6.1f} us",
            flush=True,
        )
