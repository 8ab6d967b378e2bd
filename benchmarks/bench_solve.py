"""Speed of one DeePC step on the paper system, against a cvxpy formulation in the same run.

Problem: paper_lti, data u ~ N(0, 1e-3), output noise N(0, 1e-6), T = 600, T_ini = 2, N = 12,
Q = 100, R = 1, λ_g = 0.03, λ_y = 1e4 (Nc = 587 Hankel columns). For each regularizer and
solver: the median over W windows of the whole ``DeePC.solve`` (data evaluation, QP solution,
polish, checks), of the QP solution alone (the backend call, or the KKT solve when the previous
step's active set is reused), the overhead split (parameter filling + generated C, polish,
recovery + cost + checks, the rest) and the same problem solved by cvxpy → Clarabel (as the
peers do; parameters as ``cp.Parameter`` so cvxpy compiles once). Each solver runs with the
defaults and, as variants, with every step sent through the solver (no active-set reuse) and,
for proxqp on ℓ1, also without the row screening (the configuration before both existed).
"x cvxpy" is the ratio of the medians of a cvxpy block (the first ``--cvxpy-windows`` windows)
run just before each solver's block, so that both see the same load of the shared cores.

Run:  python benchmarks/bench_solve.py [--windows 200] [--solvers proxqp,osqp,daqp]
"""

from __future__ import annotations

import argparse
import time

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from deepc_casadi import DeePC, simulate
from deepc_casadi.presets import PAPER_LTI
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


VARIANTS = {
    # name suffix -> (reuse_active_set, extra solver_options)
    "": (True, {}),
    " every step": (False, {}),
    " every step, unscreened": (False, {"screening": False}),
}


def run_solver(ctrl: DeePC, uw, yw, r, windows: int, costs_cvx, cvx) -> dict:
    """Solve all windows; medians of the step, of each phase and the checks' outcome.

    cvxpy solves the first ``len(costs_cvx)`` windows again just before (a block of its own,
    so both loops run with warm caches), and the ratio is taken between these two medians:
    the load of the shared cores drifts over a run, and both blocks see the same.
    """
    t_cvx = float(np.median([cvx(k) for k in range(len(costs_cvx))]))
    steps, phases, bad, fb, reused, dev = [], [], 0, 0, 0, []
    for k in range(windows):
        sol = ctrl.solve(uw[k : k + 2], yw[k : k + 2], r)
        steps.append(sol.solve_time)
        t = sol.info["times"]
        phases.append([t["data"], t["kkt_reuse"] + t["solver"], t["polish"], t["checks"]])
        bad += not sol.solved
        fb += "primary" in sol.info
        reused += sol.info.get("solver") == "reused active set"
        if k < len(costs_cvx):
            dev.append(abs(sol.cost - costs_cvx[k]) / abs(costs_cvx[k]))
    ph = np.array(phases)
    step = np.array(steps)
    return {
        "step": float(np.median(step)),
        # the QP solution: the backend call, or the KKT solve on the reused active set
        "solver": float(np.median(ph[:, 1])),
        # overhead = everything else, per step, then the median of its share
        "overhead": float(np.median((step - ph[:, 1]) / step)),
        # the same with the active-set polish counted as part of the QP solution, as OSQP
        # counts its own polish and as the KKT solve of a reused active set is counted
        "overhead_polished": float(np.median((step - ph[:, 1] - ph[:, 2]) / step)),
        "split": np.median(ph[:, [0, 2, 3]], axis=0),
        "rest": float(np.median(step - ph.sum(axis=1))),
        "bad": bad,
        "fb": fb,
        "reused": reused,
        "dev": max(dev) if dev else float("nan"),
        "t_cvx": t_cvx,
    }


def closed_loop_windows(plant, u, y, steps: int):
    """``(u, y)`` of a closed loop with the paper's settings (ℓ1, solved by daqp) from the
    offset x0 = (0.05, 0), reference 0: the windows a controller really meets (outside the
    data's range once the loop drifts, docs/closed_loop.md)."""
    ctrl = DeePC(u, y, **PAPER_LTI, solver="daqp")
    res = simulate(
        plant,
        ctrl,
        steps=steps + 2,
        reference=0.0,
        noise=GaussianNoise(1e-6),
        x0=[0.05, 0.0],
        seed=2,
    )
    return res.u, res.y


def table(u, y, uw, yw, args) -> list:
    """One row per (regularizer, solver, variant) on the windows ``(uw, yw)``."""
    r = np.zeros(2)
    n_win = min(args.windows, uw.shape[0] - 2)
    rows = []
    for reg in args.regs.split(","):
        ctrl0 = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg, reg_y="l1")
        prob, (pu, py, pr, pl) = cvxpy_problem(ctrl0, reg, "l1")

        def cvx(k, prob=prob, pu=pu, py=py, pr=pr, pl=pl, lam=ctrl0.lambda_g):
            pu.value, py.value = uw[k : k + 2].ravel(), yw[k : k + 2].ravel()
            pr.value, pl.value = np.tile(r, 12), lam
            t0 = time.perf_counter()
            prob.solve(solver=cp.CLARABEL)
            return time.perf_counter() - t0

        cvx(0)  # the first call compiles
        tc, costs_cvx = [], []
        for k in range(args.cvxpy_windows):
            tc.append(cvx(k))
            costs_cvx.append(prob.value)
        rows.append((reg, "cvxpy+Clarabel", float(np.median(tc)), None, args.cvxpy_windows))
        for solver in args.solvers.split(","):
            for suffix, (reuse, extra) in VARIANTS.items():
                if args.variants == "default" and suffix:
                    continue
                if "unscreened" in suffix and not (reg == "l1" and solver == "proxqp"):
                    continue
                ctrl = DeePC(
                    u,
                    y,
                    T_ini=2,
                    horizon=12,
                    reg_g=reg,
                    reg_y="l1",
                    solver=solver,
                    solver_options=extra or None,
                )
                ctrl.reuse_active_set = reuse
                nw = args.osqp_l1_windows if (solver, reg) == ("osqp", "l1") else n_win
                res = run_solver(ctrl, uw, yw, r, nw, costs_cvx, cvx)
                res["ratio"] = res["t_cvx"] / res["step"]
                rows.append((reg, solver + suffix, res["step"], res, nw))
    return rows


def print_rows(rows) -> None:
    print(
        f"{'reg_g':6} {'solver':32} {'step ms':>8} {'QP ms':>7} {'overh.':>6} {'x cvxpy':>7} "
        f"{'data us':>7} {'polish us':>9} {'checks us':>9} {'rest us':>7} {'reused':>6} "
        f"{'unsolved':>8}  notes"
    )
    for reg, name, tm, res, n in rows:
        if res is None:
            print(f"{reg:6} {name:32} {tm * 1e3:8.2f} {'':>7} {'':>6} {1.0:7.1f}   ({n} windows)")
            continue
        d, pol, chk = res["split"] * 1e6
        print(
            f"{reg:6} {name:32} {tm * 1e3:8.3f} {res['solver'] * 1e3:7.3f} "
            f"{res['overhead']:6.0%} {res['ratio']:7.1f} {d:7.1f} {pol:9.1f} {chk:9.1f} "
            f"{res['rest'] * 1e6:7.1f} {res['reused']:6d} {res['bad']:5d}/{n:<3d}  cvxpy "
            f"{res['t_cvx'] * 1e3:.1f} ms, fallbacks {res['fb']}, "
            f"max |J - J_cvxpy|/J {res['dev']:.1e}"
        )
    print()


#: the standing targets (issue 22 and the decisions of round 29): minimum speed-up against
#: cvxpy + Clarabel per regularizer and solver; the overhead share is printed, no longer a
#: target (retired for steps answered by a verified active-set re-solve)
TARGETS = {"l1": {"proxqp": 20.0, "daqp": 40.0}, "l2": {"proxqp": 100.0, "daqp": 100.0}}


def print_targets(rows) -> None:
    """One line per regularizer: the default configurations against the standing targets."""
    for reg, targets in TARGETS.items():
        cells = []
        for r, name, _, res, _ in rows:
            if r != reg or res is None or name not in targets:
                continue
            speed = "met" if res["ratio"] >= targets[name] else "NOT met"
            label = f"{name} (default)" if name == "proxqp" else name
            cells.append(
                f"{label} {res['ratio']:.1f}x (>= {targets[name]:g}x: {speed}), overhead "
                f"{res['overhead']:.0%} ({res['overhead_polished']:.0%} with the polish in the QP)"
            )
        if cells:
            print(f"targets {reg} (against cvxpy + Clarabel): " + "; ".join(cells))
    print()


AB_CONFIGS = {
    "screened, auto (default)": {},
    "unscreened, auto": {"screening": False},
    "screened, Automatic": {"dense_backend": "Automatic"},
    "screened, PrimalDualLDLT": {"dense_backend": "PrimalDualLDLT"},
    "screened, PrimalLDLT": {"dense_backend": "PrimalLDLT"},
}


def previous_screening(ctrl: DeePC) -> DeePC:
    """The row screening as it was before the predicted working sets: the rows within 75 %
    of their bound at the previous solution, sizes 64-256, <= 3 rounds (proxqp's own dense
    backend choice and initial penalty come from ``solver_options={"dense_backend":
    "Automatic", "mu_in": None}``)."""
    sb = ctrl._backends[0][0].inner
    sb.uses_prediction = False
    sb.margin_previous, sb.max_rounds, sb.sizes = 0.75, 3, (64, 96, 128, 192, 256)
    return ctrl


def ab_scenarios(plant, u, y, windows: int) -> dict:
    """The two sets of windows of the A/B runs: a second data record and a closed loop."""
    return {
        "record": collect_data(
            plant, T=windows + 2, variance=1e-3, noise=GaussianNoise(1e-6), seed=1
        ),
        "closed loop": closed_loop_windows(plant, u, y, windows),
    }


def interleaved(ctrls: dict, uw, yw, windows: int, check: bool = True):
    """Step times and costs of every controller on the same windows; the order of the
    controllers alternates every window, so that all see the same load and caches. With
    ``check``, an unsolved step raises, and steps answered by the fallback solver instead of
    the configuration under test are counted and printed."""
    times = {k: [] for k in ctrls}
    costs = {k: [] for k in ctrls}
    fallbacks = dict.fromkeys(ctrls, 0)
    names = list(ctrls)
    for k in range(windows):
        for cfg in names if k % 2 else names[::-1]:
            sol = ctrls[cfg].solve(uw[k : k + 2], yw[k : k + 2], np.zeros(2))
            if check and not sol.solved:
                raise RuntimeError(f"{cfg}: window {k} not solved ({sol.status})")
            fallbacks[cfg] += "fallback_solver" in sol.info
            times[cfg].append(sol.solve_time)
            costs[cfg].append(sol.cost)
    if check:
        print(
            "  steps answered by the fallback solver: "
            + ", ".join(f"{cfg} {n}" for cfg, n in fallbacks.items())
        )
    return {k: np.array(v) for k, v in times.items()}, {k: np.array(v) for k, v in costs.items()}


def ab_screening(plant, u, y, windows: int) -> None:
    """Interleaved A/B of the default ℓ1 proxqp step against the previous screening."""
    print(
        "interleaved A/B, proxqp on l1, defaults against the previous screening, "
        f"{windows} windows:"
    )
    for name, (uw, yw) in ab_scenarios(plant, u, y, windows).items():
        old = {"dense_backend": "Automatic", "mu_in": None}
        ctrls = {
            "previous": previous_screening(DeePC(u, y, **PAPER_LTI, solver_options=old)),
            "default": DeePC(u, y, **PAPER_LTI),
        }
        times, costs = interleaved(ctrls, uw, yw, windows)
        a, b = times["previous"], times["default"]
        dev = np.max(np.abs(costs["default"] - costs["previous"]) / np.abs(costs["previous"]))
        print(
            f"  {name:12} previous {np.median(a) * 1e3:6.2f} ms, "
            f"default {np.median(b) * 1e3:6.2f} ms, "
            f"per-window ratio {np.median(a / b):5.2f}, max cost difference {dev:.1e}"
        )
    print()


class _Recorder:
    """A working-set backend that keeps every problem it solves with its warm start."""

    def __init__(self, inner, store: list) -> None:
        self.inner, self.store = inner, store

    def setup_and_solve(self, P, q, A, b, C, l, u, warm=None):
        warm = tuple(v.copy() for v in warm) if warm is not None else None
        self.store.append((P.toarray(), A, C.copy(), q.copy(), b.copy(), l.copy(), u.copy(), warm))
        return self.inner.setup_and_solve(P, q, A, b, C, l, u, warm)


def replay_penalty(problems: list, mu_in) -> list:
    """``(rows, iterations, seconds)`` of recorded working sets solved again by proxqp,
    initialised and warm-started as in the controller (``setup_and_solve``), with the
    initial penalty ``mu_in``."""
    from deepc_casadi.backends.proxqp import ProxQPBackend

    out = []
    be = ProxQPBackend({"preconditioner": False, "mu_in": mu_in})
    for Pd, A, C, q, b, l, u, warm in problems:
        P = sp.csc_matrix(Pd)
        t0 = time.perf_counter()
        r = be.setup_and_solve(P, q, A, b, C, l, u, warm)
        out.append((C.shape[0], r.iterations, time.perf_counter() - t0))
    return out


def ab_penalty(plant, u, y, windows: int) -> None:
    """The initial penalty μ_in of the ℓ1 screening's working sets: interleaved A/B in the
    controller, and the recorded working sets of the record windows replayed per size."""
    print(f"proxqp on l1, initial penalty of the working sets, {windows} windows:")
    configs = {
        "default (1e-3 up to 80 rows)": {},
        "0.1 (proxsuite's default)": {"mu_in": None},
        "1e-3 on all": {"mu_in": 1e-3},
    }
    problems: list = []
    for name, (uw, yw) in ab_scenarios(plant, u, y, windows).items():
        ctrls = {k: DeePC(u, y, **PAPER_LTI, solver_options=o) for k, o in configs.items()}
        if name == "record":
            sb = ctrls["0.1 (proxsuite's default)"]._backends[0][0].inner
            factory = sb._factory
            sb._factory = lambda rows, f=factory: _Recorder(f(rows), problems)
        times, costs = interleaved(ctrls, uw, yw, windows)
        base = times["0.1 (proxsuite's default)"]
        ref = costs["0.1 (proxsuite's default)"]
        for cfg in ctrls:
            dev = np.max(np.abs(costs[cfg] - ref) / np.abs(ref))
            print(
                f"  {name:12} {cfg:30} step {np.median(times[cfg]) * 1e3:6.2f} ms, "
                f"per-window x vs 0.1 {np.median(base / times[cfg]):5.2f}, "
                f"max cost difference {dev:.1e}"
            )
    if not problems:
        raise RuntimeError("no working set was recorded (the recorder was bypassed)")
    print(f"  {len(problems)} working sets of the record windows replayed (iterations / us):")
    runs = {mu: np.array(replay_penalty(problems, mu)) for mu in (None, 1e-3)}
    for rows in np.unique(runs[None][:, 0]).astype(int):
        cells = []
        for mu, a in runs.items():
            sel = a[:, 0] == rows
            cells.append(
                f"mu_in {mu or 0.1:g}: {np.median(a[sel, 1]):4.1f} / "
                f"{np.median(a[sel, 2]) * 1e6:5.0f}"
            )
        print(f"    {rows:4d} rows ({int(sel.sum()):3d}): " + ", ".join(cells))
    print()


def ab_proxqp(plant, u, y, windows: int) -> None:
    """Interleaved A/B of proxqp configurations on the ℓ1 dual: every configuration solves
    window k before any solves window k+1, so all see the same load; per-window ratios. (The
    order of the configurations alternates every window since 2026-12-13; before, it was
    fixed.)"""
    print(f"interleaved A/B, proxqp on l1, every step through the solver, {windows} windows:")
    for name, (uw, yw) in ab_scenarios(plant, u, y, windows).items():
        ctrls = {}
        for cfg, opts in AB_CONFIGS.items():
            ctrls[cfg] = DeePC(u, y, **PAPER_LTI, solver_options=opts)
            ctrls[cfg].reuse_active_set = False
        times, _ = interleaved(ctrls, uw, yw, windows, check=False)
        base = times["unscreened, auto"]
        for cfg in ctrls:
            t = times[cfg]
            print(
                f"  {name:12} {cfg:36} step {np.median(t) * 1e3:7.2f} ms, "
                f"x vs unscreened {np.median(base / t):5.2f}"
            )
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=200)
    ap.add_argument("--cvxpy-windows", type=int, default=30)
    ap.add_argument("--solvers", default="proxqp,osqp,daqp")
    ap.add_argument("--osqp-l1-windows", type=int, default=10, help="OSQP needs ~1 s per l1 step")
    ap.add_argument("--regs", default="l1,l2")
    ap.add_argument(
        "--scenarios",
        default="record,closed-loop",
        help="windows of a second data record and/or of a closed loop with the paper settings",
    )
    ap.add_argument(
        "--variants",
        default="all",
        help="'all' or 'default': also run every step through the solver (no active-set "
        "reuse) and, for proxqp on l1, without the row screening",
    )
    ap.add_argument(
        "--ab-proxqp",
        type=int,
        default=0,
        metavar="WINDOWS",
        help="only run the interleaved A/B of proxqp configurations on l1 (docs/performance.md)",
    )
    ap.add_argument(
        "--ab-screening",
        type=int,
        default=0,
        metavar="WINDOWS",
        help="only run the interleaved A/B of the l1 proxqp defaults against the previous "
        "row screening (docs/performance.md)",
    )
    ap.add_argument(
        "--ab-penalty",
        type=int,
        default=0,
        metavar="WINDOWS",
        help="only run the A/B of the initial proxqp penalty of the l1 working sets and the "
        "replay of the recorded working sets per size (docs/performance.md)",
    )
    args = ap.parse_args()

    plant = paper_lti()
    u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    if args.ab_proxqp:
        ab_proxqp(plant, u, y, args.ab_proxqp)
        return
    if args.ab_screening:
        ab_screening(plant, u, y, args.ab_screening)
        return
    if args.ab_penalty:
        ab_penalty(plant, u, y, args.ab_penalty)
        return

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
    for scenario in args.scenarios.split(","):
        if scenario == "record":
            print("windows of a second noisy data record (u ~ N(0, 1e-3), seed 1):")
            uw, yw = collect_data(
                plant, T=args.windows + 2, variance=1e-3, noise=GaussianNoise(1e-6), seed=1
            )
        elif scenario == "closed-loop":
            print("windows of a closed loop with the paper settings from x0 = (0.05, 0):")
            uw, yw = closed_loop_windows(plant, u, y, args.windows)
        else:
            raise SystemExit(f"unknown scenario {scenario!r}: use record and/or closed-loop")
        rows = table(u, y, uw, yw, args)
        print_rows(rows)
        print_targets(rows)


if __name__ == "__main__":
    main()
