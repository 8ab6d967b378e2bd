"""Speed of one DeePC step on the paper system, against a cvxpy formulation in the same run.

Problem: paper_lti, data u ~ N(0, 1e-3), output noise N(0, 1e-6), T = 600, T_ini = 2, N = 12,
Q = 100, R = 1, λ_g = 0.03, λ_y = 1e4 (Nc = 587 Hankel columns). For each regularizer and
solver: the median over W windows of the whole ``DeePC.solve`` (data evaluation, solver,
polish, checks), of the solver call alone, and of the same problem solved by cvxpy → Clarabel
(as the peers do; parameters as ``cp.Parameter`` so cvxpy compiles once). Prints one table;
ratios are against the cvxpy time of the same regularizer in this run.

Run:  python benchmarks/bench_solve.py [--windows 200] [--solvers proxqp,osqp,daqp]
"""

from __future__ import annotations

import argparse
import time

import cvxpy as cp
import numpy as np

from deepc_casadi import DeePC
from plants import GaussianNoise, collect_data, paper_lti


def cvxpy_problem(ctrl: DeePC, reg_g: str, reg_y: str):
    s = ctrl.spec
    Nc, m, p, Ti, N = s.Nc, s.m, s.p, s.T_ini, s.N
    g = cp.Variable(Nc)
    sig = cp.Variable(p * Ti)
    u_ini, y_ini = cp.Parameter(m * Ti), cp.Parameter(p * Ti)
    r = cp.Parameter(p * N)
    lam = cp.Parameter(nonneg=True)
    Qh = np.sqrt(s.Q[0, 0])
    Rh = np.sqrt(s.R[0, 0])
    cost = cp.sum_squares(Qh * (s.Yf @ g - r)) + cp.sum_squares(Rh * (s.Uf @ g))
    cost += lam * (cp.norm1(g) if reg_g == "l1" else cp.sum_squares(g))
    lam_y = ctrl.lambda_y
    cost += lam_y * (cp.norm1(sig) if reg_y == "l1" else cp.sum_squares(sig))
    cons = [s.Up @ g == u_ini, s.Yp @ g == y_ini + sig]
    prob = cp.Problem(cp.Minimize(cost), cons)
    return prob, (u_ini, y_ini, r, lam)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=200)
    ap.add_argument("--cvxpy-windows", type=int, default=30)
    ap.add_argument("--solvers", default="proxqp,osqp,daqp")
    ap.add_argument("--regs", default="l1,l2")
    args = ap.parse_args()

    plant = paper_lti()
    u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    # windows of a closed-loop-like trajectory: a second noisy data record
    uw, yw = collect_data(
        plant, T=args.windows + 2, variance=1e-3, noise=GaussianNoise(1e-6), seed=1
    )
    r = np.zeros(2)
    rows = []
    for reg in args.regs.split(","):
        ctrl0 = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg, reg_y="l1")
        prob, (pu, py, pr, pl) = cvxpy_problem(ctrl0, reg, "l1")
        tc, costs_cvx = [], []
        for k in range(args.cvxpy_windows):
            pu.value, py.value = uw[k : k + 2].ravel(), yw[k : k + 2].ravel()
            pr.value, pl.value = np.tile(r, 12), ctrl0.lambda_g
            t0 = time.perf_counter()
            prob.solve(solver=cp.CLARABEL)
            tc.append(time.perf_counter() - t0)
            costs_cvx.append(prob.value)
        t_cvx = float(np.median(tc[1:]))  # the first call compiles
        rows.append((reg, "cvxpy+Clarabel", t_cvx, float("nan"), 1.0, args.cvxpy_windows, 0, ""))
        for solver in args.solvers.split(","):
            ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg, reg_y="l1", solver=solver)
            ts, tsol, bad, fb, dev = [], [], 0, 0, []
            for k in range(args.windows):
                sol = ctrl.solve(uw[k : k + 2], yw[k : k + 2], r)
                ts.append(sol.solve_time)
                tsol.append(
                    sum(v for kk, v in sol.info.items() if kk == "solver_time")
                    + sol.info.get("primary", {}).get("solver_time", 0.0)
                )
                bad += not sol.solved
                fb += "primary" in sol.info
                if k < args.cvxpy_windows:
                    dev.append(abs(sol.cost - costs_cvx[k]) / abs(costs_cvx[k]))
            tm = float(np.median(ts))
            rows.append(
                (
                    reg,
                    solver,
                    tm,
                    float(np.median(tsol)),
                    t_cvx / tm,
                    args.windows,
                    bad,
                    f"fallbacks {fb}, max |J - J_cvxpy|/J {max(dev):.1e}",
                )
            )
    # the generated C against CasADi's virtual machine, same function, through buffers
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l1", reg_y="l1")
    ev = ctrl.evaluator
    vm_buf, vm_trig = ctrl.form.data_fn.buffer()
    out = np.zeros_like(ev.res)
    vm_buf.set_arg(0, memoryview(ev.arg))
    vm_buf.set_res(0, memoryview(out))
    times = {}
    for name, fn in (("compiled C", ev.__call__), ("CasADi VM", vm_trig)):
        for _ in range(100):
            fn()
        t0 = time.perf_counter()
        for _ in range(5000):
            fn()
        times[name] = (time.perf_counter() - t0) / 5000
    print(
        f"QP data evaluation per step (l1 dual, {ev.res.size} outputs): "
        + ", ".join(f"{k} {v * 1e6:.2f} us" for k, v in times.items())
    )
    print()
    print(
        f"{'reg_g':6} {'solver':16} {'step ms':>9} {'solver ms':>9} {'overhead':>8} "
        f"{'x cvxpy':>8} {'n':>4} {'unsolved':>8}  notes"
    )
    for reg, s, tm, tsv, ratio, n, bad, note in rows:
        ov = "" if np.isnan(tsv) else f"{(tm - tsv) / tm:8.0%}"
        print(
            f"{reg:6} {s:16} {tm * 1e3:9.2f} {tsv * 1e3:9.2f} {ov:>8} {ratio:8.1f} {n:4d} "
            f"{bad:8d}  {note}"
        )


if __name__ == "__main__":
    main()
