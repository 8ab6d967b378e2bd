"""Speed of one DeePC step with and without the general terms, against cvxpy in the same run.

Problem: paper_lti, data u ~ N(0, 1e-3), output noise N(0, 1e-6), T = 600, T_ini = 2, N = 12,
Q = 100, R = 1, λ_y = 1e4 with an ℓ1 slack (Nc = 587 Hankel columns); ℓ1 with λ_g = 0.03
and ℓ2 with λ_g = 1e3. The "terms" controllers add ``R_delta = 1`` and ``|Δu| <= 0.05``.
Windows: W consecutive windows of a second data record (seed 5). For each controller and
solver: the median and the maximum of ``DeePCSolution.solve_time`` (the whole ``solve``) and
how many steps were certified; the QP form the registry chose; the relative cost difference
to cvxpy → Clarabel on the same problem written in ``g`` (``cp.Parameter`` windows, so that
cvxpy compiles once), whose median step is timed in the same run. ``--full-primal W`` also
runs ℓ1 + terms on the full primal (the form before the dual with the plan terms) for W
windows; ``--per-call`` the plain ℓ1 controller with ``solve(..., u_max=[0.05, 0.05])``
(rebuilt at its first call with rows on every bound side; "build s" includes that call);
``--proj L`` ℓ1 + ``lambda_proj = L`` and ``--extra`` ℓ1 + a user cost ``10 Σ (u_k,0 − 0.005)²``,
each on the dual with the plan terms and on the full primal (``--full-primal W`` windows).

Run:  python benchmarks/bench_terms.py [--windows 100] [--solvers proxqp,daqp]
      [--full-primal 3] [--per-call] [--only l1] [--proj 10] [--extra]
      python benchmarks/bench_terms.py --closed-loop 400   (PAPER_LOW_RANK + the terms)
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import cvxpy as cp
import numpy as np

import deepc_casadi.forms as forms
from deepc_casadi import DeePC
from deepc_casadi.problem import row_space_basis
from plants import GaussianNoise, collect_data, paper_lti

BASE = dict(T_ini=2, horizon=12, Q=100.0, R=1.0, lambda_y=1e4, reg_y="l1")
TERMS = dict(R_delta=1.0, du_min=-0.05, du_max=0.05)
LAMBDA = {"l1": 0.03, "l2": 1e3}


#: ℓ1 with a user cost with a linear part (--extra)
EXTRA_W, EXTRA_U0 = 10.0, 0.005


def extra_cost(u, y, g):
    """A user cost: input channel 0 held near ``EXTRA_U0`` (quadratic with a linear part)."""
    return EXTRA_W * ca.sumsqr(u[:, 0] - EXTRA_U0)


def cvxpy_step(ctrl: DeePC, reg_g: str, terms: bool, u_max=None, kind: str = ""):
    """The problem in ``g`` as cvxpy (Clarabel): ``solve(u_ini, y_ini) -> (cost, time)``."""
    s = ctrl.spec
    m, p, Ti = s.m, s.p, s.T_ini
    g, sig = cp.Variable(s.Nc), cp.Variable(p * Ti)
    u_ini, y_ini = cp.Parameter(m * Ti), cp.Parameter(p * Ti)
    u, y = s.Uf @ g, s.Yf @ g
    lam = LAMBDA[reg_g]
    cost = 100.0 * cp.sum_squares(y) + cp.sum_squares(u)
    cost += lam * (cp.norm1(g) if reg_g == "l1" else cp.sum_squares(g))
    cost += 1e4 * cp.norm1(sig)
    cons = [s.Up @ g == u_ini, s.Yp @ g == y_ini + sig]
    if terms:
        du = u - cp.hstack([u_ini[-m:], u[:-m]])
        cost += TERMS["R_delta"] * cp.sum_squares(du)
        cons += [du <= TERMS["du_max"], du >= TERMS["du_min"]]
    if u_max is not None:
        cons.append(u <= np.tile(u_max, s.N))
    if kind == "proj":
        B = row_space_basis(np.vstack([s.Up, s.Yp, s.Uf]), s.rank_rtol)
        cost += s.lambda_proj * cp.sum_squares(g - B @ (B.T @ g))
    if kind == "extra":
        cost += EXTRA_W * cp.sum_squares(s.Uf[:: s.m] @ g - EXTRA_U0)
    prob = cp.Problem(cp.Minimize(cost), cons)

    def solve(ui: np.ndarray, yi: np.ndarray):
        u_ini.value, y_ini.value = ui.ravel(), yi.ravel()
        t0 = time.perf_counter()
        prob.solve(solver="CLARABEL")
        return float(prob.value), time.perf_counter() - t0

    return solve


def run(ctrl: DeePC, uw, yw, windows: int, ref: list, call: dict) -> dict:
    steps, bad, dev = [], 0, []
    for k in range(windows):
        sol = ctrl.solve(uw[k : k + 2], yw[k : k + 2], [0.0, 0.0], **call)
        steps.append(sol.solve_time)
        bad += not sol.solved
        if k < len(ref):
            dev.append(abs(sol.cost - ref[k]) / abs(ref[k]))
    return {
        "median_ms": 1e3 * float(np.median(steps)),
        "max_ms": 1e3 * float(np.max(steps)),
        "certified": f"{windows - bad}/{windows}",
        "dev": float(np.max(dev)) if dev else np.nan,
    }


def closed_loop(u_d, y_d, steps: int, solvers: list[str]) -> None:
    """The paper's low-rank settings with the terms in closed loop (``simulate``)."""
    from deepc_casadi import simulate
    from deepc_casadi.presets import PAPER_LOW_RANK
    from tuners import FixedTuner

    print("\n| closed loop, PAPER_LOW_RANK + R_delta + |Δu| | solver | steps not certified | "
          "median ms | max ms | tail max abs(y) | max abs(Δu) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for solver in solvers:
        ctrl = DeePC(u_d, y_d, **PAPER_LOW_RANK, **TERMS, solver=solver)
        loop = dict(reference=[0.0, 0.0], noise=GaussianNoise(1e-6), x0=[0.1, 0.01], seed=1)
        res = simulate(paper_lti(), ctrl, FixedTuner(0.03), steps=steps, **loop)
        st = np.asarray(res.solve_time, dtype=float)
        u, y = np.asarray(res.u), np.asarray(res.y)
        du = np.abs(np.diff(u[res.control_start - 1 :], axis=0)).max()
        tail = np.abs(y[-min(100, steps) :]).max()
        print(
            f"| {ctrl.form.label} ({ctrl.form.n}) | {solver} | {res.n_failed} of {st.size} | "
            f"{1e3 * np.nanmedian(st):.1f} | {1e3 * np.nanmax(st):.1f} | {tail:.4f} | {du:.4f} |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--windows", type=int, default=100)
    ap.add_argument("--cvxpy-windows", type=int, default=20)
    ap.add_argument("--solvers", default="proxqp,daqp")
    ap.add_argument("--full-primal", type=int, default=0, metavar="W")
    ap.add_argument("--per-call", action="store_true", help="also plain ℓ1 + a per-call u_max")
    ap.add_argument("--only", default=None, help="run only these reg_g (e.g. l1)")
    ap.add_argument("--proj", type=float, default=0.0, metavar="LAMBDA_PROJ",
                    help="also ℓ1 + this lambda_proj (dual, primal)")  # fmt: skip
    ap.add_argument("--extra", action="store_true", help="also ℓ1 + a user cost (dual, primal)")
    ap.add_argument("--closed-loop", type=int, default=0, metavar="STEPS",
                    help="only the closed loop of PAPER_LOW_RANK + the terms")  # fmt: skip
    args = ap.parse_args()
    plant = paper_lti()
    u_d, y_d = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    if args.closed_loop:
        closed_loop(u_d, y_d, args.closed_loop, args.solvers.split(","))
        return
    uw, yw = collect_data(plant, T=args.windows + 2, variance=1e-3, noise=GaussianNoise(1e-6),
                          seed=5)  # fmt: skip
    rows = []
    regs = ("l1", "l2") if args.only is None else tuple(args.only.split(","))
    cases = [(reg, terms) for reg in regs for terms in (False, True)]
    if args.full_primal:
        cases.append(("l1", "full primal"))
    if args.per_call:
        cases.append(("l1", "per-call"))
    for kind in ("proj", "extra"):
        if getattr(args, kind):
            cases += [("l1", kind), ("l1", f"{kind} full primal")]
    for reg_g, terms in cases:
        with_terms = terms in (True, "full primal")
        kind = str(terms).split(" ")[0] if str(terms)[:4] in ("proj", "extr") else ""
        kw = dict(BASE, reg_g=reg_g, lambda_g=LAMBDA[reg_g], **(TERMS if with_terms else {}))
        kw.update({"lambda_proj": args.proj} if kind == "proj" else {})
        kw.update({"extra_cost": extra_cost} if kind == "extra" else {})
        call = {"u_max": [0.05, 0.05]} if terms == "per-call" else {}
        saved = list(forms.GENERAL)
        if str(terms).endswith("full primal"):
            forms.GENERAL[:] = [forms.ReducedPrimal, forms.FullPrimal]
        try:
            peer = cvxpy_step(DeePC(u_d, y_d, **kw), reg_g, with_terms, call.get("u_max"), kind)
            ref = [peer(uw[k : k + 2], yw[k : k + 2]) for k in range(args.cvxpy_windows)]
            t_cvx = 1e3 * float(np.median([t for _, t in ref]))
            costs = [c for c, _ in ref]
            for solver in args.solvers.split(","):
                t0 = time.perf_counter()
                ctrl = DeePC(u_d, y_d, solver=solver, **kw)
                build = time.perf_counter() - t0
                n = args.full_primal if str(terms).endswith("full primal") else args.windows
                if call:  # the first call rebuilds the controller with rows on every side
                    t0 = time.perf_counter()
                    ctrl.solve(uw[:2], yw[:2], [0.0, 0.0], **call)
                    build += time.perf_counter() - t0
                r = run(ctrl, uw, yw, n, costs[:n], call)
                label = {False: "basic", "per-call": "solve(u_max=0.05)",
                         "proj": f"lambda_proj = {args.proj:g}", "extra": "extra_cost"}.get(
                    kind or terms, "R_delta + |Δu|"
                )  # fmt: skip
                rows.append((reg_g, label, ctrl.form.label, ctrl.form.n, solver, build, r, t_cvx))
                print(*rows[-1][:6], r, f"cvxpy {t_cvx:.1f} ms", flush=True)
        finally:
            forms.GENERAL[:] = saved
    print()
    print("| reg_g | terms | form (variables) | solver | build s | median ms | max ms | "
          "certified | cvxpy+Clarabel median ms | x cvxpy | max rel. cost dev. |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for reg_g, label, form, n, solver, build, r, t_cvx in rows:
        print(
            f"| {reg_g} | {label} | {form} ({n}) | {solver} | {build:.1f} | "
            f"{r['median_ms']:.1f} | {r['max_ms']:.1f} | {r['certified']} | {t_cvx:.1f} | "
            f"{t_cvx / r['median_ms']:.1f} | {r['dev']:.1e} |"
        )


if __name__ == "__main__":
    main()
