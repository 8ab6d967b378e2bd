"""The zoo benchmark: every case of ``plants.zoo`` with every solver, against cvxpy, same run.

Per case and regularizer, two sources of windows:

* **closed loop**: the case's closed loop driven by the default controller (proxqp); at each
  step every solver gets the same window (the other controllers' warm starts follow the same
  trajectory);
* **data**: windows of a fresh open-loop run of the plant (``plants.zoo.replay_windows``), or
  the case's own windows (the near-zero cases).

On each window the controllers (proxqp, daqp, osqp: library defaults otherwise) and the same
QP written in cvxpy (``cp.Parameter`` for the window and the reference, so cvxpy compiles
once) through ECOS and Clarabel are run one after the other, in an order rotated every
window, so that all of them see the same load of the shared cores. Printed: the share of
certified steps (``status == "solved"``), the median ms per step (the whole ``DeePC.solve``;
the whole ``Problem.solve`` for cvxpy), the ratios ECOS / proxqp and Clarabel / proxqp, and the
largest relative cost error ``(J - J_ref) / max(|J_ref|, 1e-9)`` of the certified steps, where
``J_ref`` is the lower of the cvxpy costs (recomputed here at the returned point, each point
checked feasible to 1e-6 relative). For a case whose windows are all infeasible: each
controller's status and its time relative to the median step of the feasible base case.

OSQP's steps of one row (case, regularizer, source) are capped at ``--osqp-cap`` seconds in
total (default 2 s; each call also gets it as its ``time_limit``): past it OSQP is not
called on that row's remaining windows and its figures are printed as "— (> cap)".

Run:  python benchmarks/bench_zoo.py [--quick] [--cases pulley,at-rest] [--windows 20]
      [--steps 60] [--clean] [--solvers proxqp,daqp] [--osqp-cap 2]
"""

from __future__ import annotations

import argparse
import collections
import re
import time
import warnings

import cvxpy as cp
import numpy as np

from deepc_casadi import DeePC
from plants import zoo

SOLVERS = ("proxqp", "daqp", "osqp")
CVXPY = ("ECOS", "CLARABEL")

# a short closed loop / few windows per case when --quick (the machine is shared)
QUICK = {"windows": 5, "steps": 15}
# per-case caps of the data windows (closed-loop steps: 3x) that keep one run's CPU time
# bounded on the slow cases (docs/performance.md, "The zoo")
CAPS = {"chain-scale": 2, "pulley-long": 3, "at-rest": 3, "tiny-windows": 4}
# OSQP's ℓ1 steps take seconds each (docs/performance.md, "The zoo"): its total per row
OSQP_CAP = 2.0


class CvxpyDeePC:
    """The DeePC problem of docs/problem.md in cvxpy, parametrised in the window.

    Written from the controller's data (``ctrl.spec``): the Hankel blocks, weights, bounds
    and the regularizers, with ``u_ini``, ``y_ini`` and ``y_ref`` as parameters.
    """

    def __init__(self, ctrl: DeePC) -> None:
        s = ctrl.spec
        self.spec = s
        Nc, m, p, Ti, N = s.Nc, s.m, s.p, s.T_ini, s.N
        self.g = g = cp.Variable(Nc)
        self.sig = sig = cp.Variable(p * Ti)
        self.u_ini, self.y_ini = cp.Parameter(m * Ti), cp.Parameter(p * Ti)
        self.r = cp.Parameter(p * N)
        FQ = np.kron(np.eye(N), _sqrt(s.Q))
        FR = np.kron(np.eye(N), _sqrt(s.R))
        self.lam_g, self.lam_y = ctrl.lambda_g, ctrl.lambda_y
        self.reg_g, self.reg_y = s.reg_g, s.reg_y
        if s.reg_g == "projection":
            Phi = np.vstack([s.Up, s.Yp, s.Uf])
            _, sv, Vt = np.linalg.svd(Phi, full_matrices=True)
            rank = int(np.sum(sv > max(Phi.shape) * np.finfo(float).eps * sv[0]))
            self.null = Vt[rank:].T
        cost = cp.sum_squares(FQ @ (s.Yf @ g - self.r)) + cp.sum_squares(FR @ (s.Uf @ g))
        cost += self.lam_g * self._reg_g_expr(g)
        cost += self.lam_y * (cp.norm1(sig) if s.reg_y == "l1" else cp.sum_squares(sig))
        cons = [s.Up @ g == self.u_ini, s.Yp @ g == self.y_ini + sig]
        ulo, uhi, ylo, yhi = s.stacked_bounds()
        for rows, lo, hi in ((s.Uf, ulo, uhi), (s.Yf, ylo, yhi)):
            for bound, sign in ((hi, 1.0), (lo, -1.0)):
                k = np.flatnonzero(np.isfinite(bound))
                if k.size:
                    cons.append(sign * (rows[k] @ g) <= sign * bound[k])
        self.prob = cp.Problem(cp.Minimize(cost), cons)
        self._FQ, self._FR = FQ, FR

    def _reg_g_expr(self, g):
        if self.reg_g == "l1":
            return cp.norm1(g)
        if self.reg_g == "l2":
            return cp.sum_squares(g)
        return cp.sum_squares(self.null.T @ g)

    def cost(self, g: np.ndarray, sig: np.ndarray, r: np.ndarray) -> float:
        """J(g, σ) in numpy (the benchmark's own evaluation, not the library's)."""
        s = self.spec
        J = np.sum((self._FQ @ (s.Yf @ g - r)) ** 2) + np.sum((self._FR @ (s.Uf @ g)) ** 2)
        if self.reg_g == "l1":
            J += self.lam_g * np.abs(g).sum()
        elif self.reg_g == "l2":
            J += self.lam_g * g @ g
        else:
            J += self.lam_g * np.sum((self.null.T @ g) ** 2)
        J += self.lam_y * (np.abs(sig).sum() if self.reg_y == "l1" else sig @ sig)
        return float(J)

    def feasible(self, g: np.ndarray, sig: np.ndarray, u_ini, y_ini, tol: float = 1e-6) -> bool:
        """Equalities and bounds at ``(g, σ)`` to ``tol`` relative (scale 1 + |data|)."""
        s = self.spec
        sc = 1.0 + max(np.abs(s.Up).max(), np.abs(s.Yp).max())
        eq = max(
            np.abs(s.Up @ g - u_ini).max(initial=0.0),
            np.abs(s.Yp @ g - y_ini - sig).max(initial=0.0),
        )
        ulo, uhi, ylo, yhi = s.stacked_bounds()
        plan = np.concatenate([s.Uf @ g, s.Yf @ g])
        lo, hi = np.concatenate([ulo, ylo]), np.concatenate([uhi, yhi])
        viol = max(0.0, np.max(plan - hi), np.max(lo - plan))
        bsc = 1.0 + np.abs(np.where(np.isfinite(hi), hi, 0.0)).max()
        return bool(eq <= tol * sc and viol <= tol * bsc)

    def solve(self, solver: str, u_ini, y_ini, r):
        """``(status, seconds, J or None)`` of one window."""
        self.u_ini.value = u_ini.reshape(-1)
        self.y_ini.value = y_ini.reshape(-1)
        self.r.value = r.reshape(-1)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.prob.solve(solver=solver)
            status = self.prob.status
        except cp.error.SolverError as err:
            status = f"solver error: {str(err)[:40]}"
        dt = time.perf_counter() - t0
        J = None
        if status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and self.g.value is not None:
            g, sig = np.asarray(self.g.value), np.asarray(self.sig.value)
            if self.feasible(g, sig, u_ini.reshape(-1), y_ini.reshape(-1)):
                J = self.cost(g, sig, r.reshape(-1))
        return status, dt, J


def _sqrt(W: np.ndarray) -> np.ndarray:
    ev, V = np.linalg.eigh(W)
    return (V * np.sqrt(np.clip(ev, 0.0, None))) @ V.T


class Runner:
    """All controllers and cvxpy solvers of one (case, regularizer), interleaved per window.

    ``caps`` (seconds per solver name): a controller whose steps of one source of windows
    have taken more than its cap in total is not called on the rest of them (its figures are
    printed as "—"), and each of its calls gets the cap as its ``time_limit``.
    """

    def __init__(self, case: zoo.ZooCase, reg: str, solvers=None, caps=None) -> None:
        solvers = tuple(solvers or SOLVERS)
        kw = case.deepc_kwargs(reg)
        t0 = time.perf_counter()
        self.ctrls = {s: DeePC(**kw, solver=s) for s in solvers}
        self.build_s = time.perf_counter() - t0
        self.caps = {n: c for n, c in (caps or {}).items() if n in self.ctrls}
        for n, cap in self.caps.items():
            self.ctrls[n].time_limit = cap
        self.capped: set[str] = set()
        self.cvx = CvxpyDeePC(self.ctrls[solvers[0]])
        self.names = list(solvers) + list(CVXPY)
        self.rec = {n: {"t": [], "status": [], "J": []} for n in self.names}
        self.ref = []
        self._turn = 0

    def reset(self) -> None:
        """Forget the warm starts and the records (a new source of windows)."""
        for c in self.ctrls.values():
            c.reset()
        self.rec = {n: {"t": [], "status": [], "J": []} for n in self.names}
        self.ref = []
        self.capped = set()

    def window(self, u_ini, y_ini, r, drive: bool = False):
        """Every solver on one window (rotated order). With ``drive`` the first controller
        is called through ``make_step`` (its fallback plan applies) and the input to apply
        is returned."""
        order = (
            self.names[self._turn % len(self.names) :] + self.names[: self._turn % len(self.names)]
        )
        self._turn += 1
        u0 = None
        refs = []
        for n in order:
            rec = self.rec[n]
            if n in self.capped or (n in self.caps and sum(rec["t"]) > self.caps[n]):
                self.capped.add(n)  # its time on this source is spent: skipped
                continue
            if n in self.ctrls:
                ctrl = self.ctrls[n]
                if drive and n == self.names[0]:
                    u0 = ctrl.make_step(u_ini, y_ini, r)
                    sol = ctrl.last_solution
                else:
                    sol = ctrl.solve(u_ini, y_ini, r)
                rec["t"].append(sol.solve_time)
                rec["status"].append(sol.status)
                rec["J"].append(sol.cost)
            else:
                status, dt, J = self.cvx.solve(n, u_ini, y_ini, r)
                rec["t"].append(dt)
                rec["status"].append(status)
                rec["J"].append(J)
                if J is not None:
                    refs.append(J)
        self.ref.append(min(refs) if refs else None)
        for n in self.capped:  # aligned with the reference: a skipped window has no figure
            self.rec[n]["t"].append(None)
            self.rec[n]["status"].append(None)
            self.rec[n]["J"].append(None)
        return u0

    def summary(self) -> dict:
        out = {}
        for n in self.names:
            rec = self.rec[n]
            if n in self.capped:
                out[n] = {"capped": True, "cap": self.caps[n], "statuses": collections.Counter()}
                continue
            ok = [s in ("solved", cp.OPTIMAL) for s in rec["status"]]
            errs = [
                (J - R) / max(abs(R), 1e-9)
                for J, R, good in zip(rec["J"], self.ref, ok, strict=True)
                if good and R is not None and J is not None
            ]
            out[n] = {
                "cert": float(np.mean(ok)) if ok else float("nan"),
                "ms": 1e3 * float(np.median(rec["t"])) if rec["t"] else float("nan"),
                "err": max(errs) if errs else float("nan"),
                "statuses": collections.Counter(_short(s) for s in rec["status"]),
            }
        return out


def _short(status: str) -> str:
    """A status without its figures (so equal failures count together)."""
    head = status.split(" above ")[0].split(" after ")[0]
    return re.sub(r"\s+", " ", re.sub(r"[-+]?\d[\d.]*(e[-+]?\d+)?", "", head)).strip()[:48]


def closed_loop(runner: Runner, case: zoo.ZooCase, steps: int, seed: int = 3):
    """The case's closed loop driven by the first controller; every solver on each window."""
    return zoo.closed_loop(case, steps, lambda k, w: runner.window(*w, True), seed)


def run_case(case: zoo.ZooCase, windows: int, steps: int, solvers=SOLVERS, caps=None) -> list[dict]:
    rows = []
    for reg in case.lambda_g:
        runner = Runner(case, reg, solvers, caps)
        w = min(windows, CAPS.get(case.name.removesuffix("-clean"), windows))
        s = min(steps, 3 * CAPS.get(case.name.removesuffix("-clean"), steps))
        sources = []
        if case.expect == "solved":
            sources.append(("closed loop", lambda r=runner, s=s: closed_loop(r, case, s)))
        wins = zoo.replay_windows(case, w)
        sources.append(("data", lambda r=runner, ws=wins: [r.window(*x) for x in ws]))
        for label, run in sources:
            runner.reset()
            run()
            n = len(runner.rec[runner.names[0]]["t"])
            rows.append(
                {
                    "case": case.name,
                    "reg": reg,
                    "source": label,
                    "n": n,
                    "build_s": runner.build_s,
                    "res": runner.summary(),
                    "expect": case.expect,
                }
            )
            print(_format_row(rows[-1]), flush=True)
    return rows


HEADER = (
    "| case | reg_g | windows | n | certified (proxqp / daqp / osqp) | ms proxqp | daqp | osqp "
    "| ECOS | Clarabel | ECOS / proxqp | Clarabel / proxqp | max cost err (proxqp) |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def _format_row(row: dict) -> str:
    r = row["res"]

    def shown(n, key, fmt):
        if n not in r:
            return "—"
        if r[n].get("capped"):
            return f"— (> {r[n]['cap']:g} s)"
        return fmt(r[n][key])

    cert = " / ".join(shown(s, "cert", lambda v: f"{100 * v:.0f} %") for s in SOLVERS)
    ms = " | ".join(shown(n, "ms", lambda v: f"{v:.3g}") for n in (*SOLVERS, *CVXPY))
    base = r["proxqp"]["ms"]
    ratios = " | ".join(f"{r[n]['ms'] / base:.2g}x" for n in CVXPY)
    err = r["proxqp"]["err"]
    return (
        f"| {row['case']} | {row['reg']} | {row['source']} | {row['n']} | {cert} | {ms} | "
        f"{ratios} | {err:.1e} |"
    )


def _failures(rows: list[dict]) -> list[str]:
    out = []
    for row in rows:
        for n in (*SOLVERS, *CVXPY):
            if n not in row["res"]:
                continue
            bad = collections.Counter(
                {
                    k: v
                    for k, v in row["res"][n]["statuses"].items()
                    if k not in ("solved", "optimal")
                }
            )
            if bad:
                what = ", ".join(f"{v}x '{k}'" for k, v in bad.most_common(3))
                out.append(f"* {row['case']} / {row['reg']} / {row['source']} / {n}: {what}")
    return out


def infeasible_report(case: zoo.ZooCase, rows: list[dict]) -> list[str]:
    """Each solver's status and time on the infeasible windows, against the feasible base
    case's median step (linear-3x3, same regularizer, data windows)."""
    out = []
    base = {
        (r["reg"]): r["res"]
        for r in rows
        if r["case"].startswith("linear-3x3") and r["source"] == "data"
    }
    for row in rows:
        if row["case"] != case.name:
            continue
        for n in (*SOLVERS, *CVXPY):
            if n not in row["res"]:
                continue
            res = row["res"][n]
            if res.get("capped"):
                out.append(f"* {row['reg']} / {n}: not run past its cap of {res['cap']:g} s")
                continue
            ref = base.get(row["reg"], {}).get(n, {}).get("ms", float("nan"))
            statuses = ", ".join(f"{v}x '{k}'" for k, v in res["statuses"].most_common(2))
            out.append(
                f"* {row['reg']} / {n}: {statuses}; median {res['ms']:.3g} ms = "
                f"{res['ms'] / ref:.2g}x the feasible case's median step ({ref:.3g} ms)"
            )
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="few windows, short closed loops")
    ap.add_argument("--cases", default=",".join(zoo.CASES), help="comma-separated case names")
    ap.add_argument("--windows", type=int, default=30, help="data windows per case")
    ap.add_argument("--steps", type=int, default=100, help="closed-loop steps per case")
    ap.add_argument("--clean", action="store_true", help="also the noise-free variants")
    ap.add_argument(
        "--solvers",
        default=",".join(SOLVERS),
        help="controllers' solvers (the first drives the closed loop; left out: '—')",
    )
    ap.add_argument(
        "--osqp-cap",
        type=float,
        default=OSQP_CAP,
        help="seconds of OSQP steps per case, regularizer and source of windows (also each "
        "call's time_limit); beyond it OSQP is skipped and printed as '—'",
    )
    args = ap.parse_args(argv)
    windows, steps = args.windows, args.steps
    if args.quick:
        windows, steps = min(windows, QUICK["windows"]), min(steps, QUICK["steps"])
    names = [c.strip() for c in args.cases.split(",") if c.strip()]
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    if "infeasible-3x3" in names and "linear-3x3" not in names:
        names.insert(names.index("infeasible-3x3"), "linear-3x3")  # its time scale
    print(f"bench_zoo: {time.strftime('%Y-%m-%d %H:%M')} windows={windows} steps={steps}")
    print(HEADER, flush=True)
    rows, cases = [], []
    for name in names:
        variants = [{}]
        builder = zoo.CASES[name]
        if args.clean and "noisy" in builder.__code__.co_varnames:
            variants.append({"noisy": False})
        for kw in variants:
            case = zoo.build(name, **kw)
            cases.append(case)
            rows += run_case(case, windows, steps, solvers, {"osqp": args.osqp_cap})
    print("\nNot certified (status counts):")
    print("\n".join(_failures(rows)) or "none")
    for case in cases:
        if case.expect == "infeasible":
            print(f"\nInfeasible case {case.name} (a correct answer says 'infeasible'):")
            print("\n".join(infeasible_report(case, rows)))
    print("\nSubstitutions (terms the library does not have):")
    for case in cases:
        if case.unsupported:
            print(f"* {case.name}: {', '.join(case.unsupported)} -- {case.notes}")


if __name__ == "__main__":
    main()
