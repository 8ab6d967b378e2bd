"""Two source trees of deepc_casadi in one process, on bench_solve's windows: every answer
(cost to every digit, u, y, g bytes, iterations, who answered) and status compared, and the
per-step medians interleaved window by window (A first on even windows, B first on odd).

Run:  python benchmarks/ab_trees.py TREE_B [WINDOWS] [--a TREE_A] [--regs l2,projection]
      [--solvers daqp,proxqp]
(tree A: /work/main by default; l1 forms get WINDOWS/2 windows, OSQP on l1 three; --regs and
--solvers keep only those configurations)
"""

# ruff: noqa: E402, E501 - the trees are loaded before plants imports the package; report lines
import argparse

import numpy as np
from source_trees import load_tree

cli = argparse.ArgumentParser()
cli.add_argument("tree_b", nargs="?", default="/work/wt/arch")
cli.add_argument("windows", nargs="?", type=int, default=200)
cli.add_argument("--a", default="/work/main", help="tree A (default /work/main)")
cli.add_argument("--regs", default="l1,l2,projection")
cli.add_argument("--solvers", default="proxqp,daqp,osqp")
ARGS = cli.parse_args()


load = load_tree


A = load("dc_main", ARGS.a)
import importlib

importlib.import_module("dc_main.presets")
B = load("dc_arch", ARGS.tree_b)
W = ARGS.windows
from plants import GaussianNoise, collect_data, paper_lti

plant = paper_lti()
u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
uw1, yw1 = collect_data(plant, T=W + 2, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
PAPER = dict(A.presets.PAPER_LTI)
c = A.DeePC(u, y, **PAPER, solver="daqp")
res = A.simulate(
    plant, c, steps=W + 2, reference=0.0, noise=GaussianNoise(1e-6), x0=[0.05, 0.0], seed=2
)
scen = {"record": (uw1, yw1), "closed-loop": (res.u, res.y)}
r = np.zeros(2)
configs = []
for reg in ("l1", "l2", "projection"):
    for solver in ("proxqp", "daqp", "osqp"):
        for reuse in (True, False):
            opts = [None] + ([{"screening": False}] if (reg, solver) == ("l1", "proxqp") else [])
            for o in opts:
                configs.append((reg, solver, reuse, o))
configs.append(("l1", "proxqp", True, None, "auto"))
configs.append(("l2", "daqp", True, None, "auto"))
configs.append(("l1", "daqp", True, None, "never"))
configs = [c for c in configs if c[0] in ARGS.regs.split(",") and c[1] in ARGS.solvers.split(",")]
diffs, n_cmp, ratios = 0, 0, []
for cfg in configs:
    reg, solver, reuse, o = cfg[:4]
    pol = cfg[4] if len(cfg) > 4 else "always"
    for sname, (uw, yw) in scen.items():
        ctrls = []
        for M in (A, B):
            ct = M.DeePC(
                u,
                y,
                T_ini=2,
                horizon=12,
                reg_g=reg,
                reg_y="l1",
                solver=solver,
                solver_options=o,
                polish=pol,
            )
            ct.reuse_active_set = reuse
            ctrls.append(ct)
        nw = min(
            3 if (solver, reg) == ("osqp", "l1") else (W // 2 if reg == "l1" else W),
            uw.shape[0] - 2,
        )
        ta, tb = [], []
        nsolved = 0
        for k in range(nw):
            args = (uw[k : k + 2], yw[k : k + 2], r)
            order = (0, 1) if k % 2 == 0 else (1, 0)
            sols = [None, None]
            for i in order:
                sols[i] = ctrls[i].solve(*args)
            sa, sb = sols
            ta.append(sa.solve_time)
            tb.append(sb.solve_time)
            n_cmp += 1
            same = (
                repr(sa.cost) == repr(sb.cost)
                and sa.status == sb.status
                and sa.u.tobytes() == sb.u.tobytes()
                and sa.y.tobytes() == sb.y.tobytes()
                and sa.g.tobytes() == sb.g.tobytes()
                and sa.iterations == sb.iterations
                and sa.info.get("solver") == sb.info.get("solver")
            )
            nsolved += sa.status == "solved"
            if not same:
                diffs += 1
                if diffs < 20:
                    what = [
                        f
                        for f in ("u", "y", "g")
                        if getattr(sa, f).tobytes() != getattr(sb, f).tobytes()
                    ]
                    print(
                        "DIFF",
                        cfg,
                        sname,
                        k,
                        repr(sa.cost),
                        repr(sb.cost),
                        sa.status,
                        "|",
                        sb.status,
                        what,
                        sa.iterations,
                        sb.iterations,
                        sa.info.get("solver"),
                        sb.info.get("solver"),
                    )
        ratio = np.median(tb) / np.median(ta)
        ratios.append(ratio)
        print(
            f"{reg:10s} {solver:6s} reuse={reuse!s:5s} opts={o} polish={pol:6s} {sname:11s} n={nw:3d} solved={nsolved:3d} "
            f"median main {np.median(ta) * 1e3:.3f} ms arch {np.median(tb) * 1e3:.3f} ms ratio {ratio:.3f}",
            flush=True,
        )
print(
    f"windows compared: {n_cmp}, differing: {diffs}; geometric mean of ratios arch/main {np.exp(np.mean(np.log(ratios))):.3f}"
)
