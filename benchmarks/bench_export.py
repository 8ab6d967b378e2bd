"""Exported C controllers (``DeePC.export_c(..., solver=...)``): sizes, build and call times.

Problem: paper_lti, data u ~ N(0, 1e-3), output noise N(0, 1e-6), T = 600, T_ini = 2, N = 12,
default weights (Q = 100, R = 1, λ_y = 1e4). For each (solver, reg_g, reg_y, bounds) case the
script exports the controller, builds it with its own Makefile (``make``, wall time), and runs
``./prog -t K`` on W windows of the data (y_ref in [-1, 1]², λ_g log-uniform in [1e-3, 10]
drawn per window; K chosen for about 0.3 s of calls): the per-call time (``clock()``, CPU) is
the median over the windows of the mean over K calls. It also counts the windows whose status
is 0 and the largest |u_plan - DeePC.solve(...).u| over them. Prints one Markdown table.

``--compare`` instead times the exported ℓ1 controller (solver="daqp", reg_g = reg_y = "l1",
|u| <= 0.5) against ``DeePC.solve`` of the same controller from Python (solver "daqp" and the
default "proxqp") on one sequence of consecutive data windows (references switching every
``--segment`` steps, the paper's λ_g): the C step through ``./prog -s`` (one process per round,
its warm start carried from step to step, ``clock()`` CPU time per step), the Python steps
in this process (``time.process_time`` CPU time and wall time), rounds interleaved C / Python,
each round from a cold start (``DeePC.reset``). Prints the median ms per step over all steps
of all rounds, the steps each certified, the steps Python certified (daqp or proxqp) and the
C step did not, and the largest plan difference. ``--zoo`` adds the same comparison on zoo
cases (``plants.zoo``, their ℓ1 settings), on the windows of the case's closed loop driven by
``DeePC.make_step`` (proxqp), replayed in order, and on windows of a fresh open-loop run at
random times (``plants.zoo.replay_windows``).

Run:  python benchmarks/bench_export.py [--out /tmp/bench_export] [--windows 8] [--budget 0.3]
      [--cases daqp:l2:l1:b,osqp:l2:l2,daqp:l1:l1:b:t]  (b: |u| <= 0.5, t: GENERAL_TERMS)
      python benchmarks/bench_export.py --compare [--steps 60] [--rounds 3] [--segment 20]
          [--zoo oscillating-masses,linear-3x3]
"""

from __future__ import annotations

import argparse
import subprocess
import time
from pathlib import Path

import numpy as np

from deepc_casadi import DeePC
from plants import GaussianNoise, collect_data, paper_lti

CASES = [
    "daqp:l2:l2",
    "daqp:l2:l1:b",
    "daqp:projection:l2",
    "daqp:l1:l1",
    "daqp:l1:l1:b",
    "osqp:l2:l2",
    "osqp:l2:l1:b",
    "qrqp:l2:l2",
    "qrqp:l2:l2:b",
]


#: the terms of a case with the flag ``t`` (``daqp:l1:l1:b:t``)
GENERAL_TERMS = {
    "R_delta": 0.5,
    "du_min": -0.2,
    "du_max": 0.2,
    "y_bounds": "soft",
    "y_min": -2.0,
    "y_max": 2.0,
    "per_call_bounds": True,
}


def _prog(d: Path, params: np.ndarray, reps: int) -> dict:
    run = subprocess.run(
        ["./prog", "-t", str(reps), *map(repr, params.tolist())],
        cwd=d,
        capture_output=True,
        text=True,
    )
    return {ln.split()[0]: ln.split()[1:] for ln in run.stdout.splitlines()}


def run_case(case: str, u, y, root: Path, windows: int, budget: float) -> dict:
    solver, reg_g, reg_y, *flag = case.split(":")
    bounds = {"u_min": -0.5, "u_max": 0.5} if "b" in flag else {}
    if "t" in flag:  # general terms: rate weight and limits, soft output bounds, per call
        bounds |= GENERAL_TERMS
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg_g, reg_y=reg_y, **bounds)
    d = root / case.replace(":", "_")
    t = time.perf_counter()
    files = ctrl.export_c(d, solver=solver)
    t_export = time.perf_counter() - t
    t = time.perf_counter()
    subprocess.run(["make", "-B"], cwd=d, check=True, capture_output=True)
    t_build = time.perf_counter() - t
    rng = np.random.default_rng(0)
    per_call, errors, n_ok = [], [], 0
    for k in rng.choice(np.arange(20, 580), size=windows, replace=False):
        y_ref = rng.uniform(-1.0, 1.0, size=2)
        lam = float(10 ** rng.uniform(-3, 1))
        ini = (u[k : k + 2], y[k : k + 2])
        params = ctrl.qp_data(*ini, y_ref, lambda_g=lam)["params"]
        out = _prog(d, params, 3)
        # about `budget` seconds of calls per window, at least 3
        reps = int(np.clip(budget / max(float(out["seconds_per_call"][0]), 1e-7), 3, 20000))
        out = _prog(d, params, reps)
        per_call.append(float(out["seconds_per_call"][0]))
        if int(out["status"][0]) == 0:
            n_ok += 1
            plan = np.array(out["u_plan"], float)
            errors.append(np.abs(plan - ctrl.solve(*ini, y_ref, lambda_g=lam).u.ravel()).max())
    src = files.get("deepc_solver.c", files.get("deepc_data.c")).stat().st_size
    lib = sum(p.stat().st_size for k, p in files.items() if k.startswith("solver/lib/"))
    return {
        "case": case,
        "n": ctrl.form.n,
        "solver_c_kB": src / 1e3,
        "lib_kB": lib / 1e3,
        "export_s": t_export,
        "build_s": t_build,
        "opt": (d / "Makefile").read_text().split("-Werror ")[1].split()[0],
        "call_ms": 1e3 * float(np.median(per_call)),
        "ok": f"{n_ok}/{windows}",
        "max_err": max(errors) if errors else float("nan"),
    }


def _blocks(text: str) -> list[dict]:
    """The output of ``./prog -s``: one dict of label -> values per step."""
    out: list[dict] = []
    for ln in text.splitlines():
        label, *vals = ln.split()
        if label == "status":
            out.append({})
        out[-1][label] = np.array(vals, float)
    return out


def _build_step(ctrl: DeePC, d: Path, polish_variant: bool) -> list[str]:
    """Export ``ctrl`` with DAQP into ``d`` and build ``./prog`` (and ``./prog_nopolish``)."""
    ctrl.export_c(d, solver="daqp")
    progs = ["./prog"]
    if polish_variant:  # the same step without its active-set polish, as ./prog_nopolish
        opt = (d / "Makefile").read_text().split("CFLAGS ?= ")[1].split("\n")[0]
        cflags = f"CFLAGS={opt} -DDEEPC_POLISH=0"
        subprocess.run(["make", "-B", cflags], cwd=d, check=True, capture_output=True)
        (d / "prog").rename(d / "prog_nopolish")
        progs.append("./prog_nopolish")
    subprocess.run(["make", "-B"], cwd=d, check=True, capture_output=True)
    return progs


def _rounds(ctrls: dict, d: Path, progs: list[str], windows: list, rounds: int) -> dict:
    """Each round: every C program on the whole sequence (``-s``: its warm start carried from
    step to step), then each Python controller from a cold start (``DeePC.reset``)."""
    stdin = "\n".join(
        " ".join(map(repr, ctrls["daqp"].qp_data(ui, yi, r)["params"].tolist()))
        for ui, yi, r in windows
    )
    rec = {p: {"ms": [], "blocks": []} for p in progs}
    py = {s: {"cpu": [], "wall": [], "ok": [], "u": []} for s in ctrls}
    for _ in range(rounds):
        for prog in progs:
            run = subprocess.run([prog, "-s"], cwd=d, input=stdin, capture_output=True, text=True)
            blocks = _blocks(run.stdout)
            rec[prog]["ms"] += [1e3 * b["seconds"][0] for b in blocks]
            rec[prog]["blocks"].append(blocks)
        for s, ctrl in ctrls.items():
            ctrl.reset()
            for ui, yi, r in windows:
                t_cpu, t_wall = time.process_time(), time.perf_counter()
                sol = ctrl.solve(ui, yi, r)
                py[s]["cpu"].append(1e3 * (time.process_time() - t_cpu))
                py[s]["wall"].append(1e3 * (time.perf_counter() - t_wall))
                py[s]["ok"].append(sol.status == "solved")
                py[s]["u"].append(sol.u.ravel())
    return {"c": rec, "py": py}


def _report(title: str, res: dict, n: int, rounds: int) -> None:
    """Print one sequence's table: medians, certified steps, the C step's misses."""
    c, py = res["c"], res["py"]
    blocks = [b for bl in c["./prog"]["blocks"] for b in bl]
    ok_c = [int(b["status"][0]) == 0 for b in blocks]
    # a window Python certifies (with either solver) and the C step does not
    ok_py = np.any([py[s]["ok"] for s in py], axis=0)
    missed = int(np.sum(ok_py & ~np.array(ok_c)))
    diff = max(
        (
            float(np.abs(b["u_plan"] - u_py).max())
            for b, u_py, good in zip(blocks, py["daqp"]["u"], py["daqp"]["ok"], strict=True)
            if int(b["status"][0]) == 0 and good
        ),
        default=float("nan"),
    )
    its = np.median([b["iterations"][0] for b in blocks])
    total = n * rounds
    print(title)
    print("| step | median ms (CPU) | median ms (wall) | certified |")
    print("|---|---:|---:|---:|")
    labels = {"./prog": "exported C, daqp (warm)", "./prog_nopolish": "same, without polish"}
    for prog, r in c.items():
        n_ok = sum(int(b["status"][0]) == 0 for bl in r["blocks"] for b in bl)
        print(f"| {labels[prog]} | {np.median(r['ms']):.3f} | - | {n_ok}/{total} |")
    for s in py:
        print(
            f"| DeePC.solve, {s} | {np.median(py[s]['cpu']):.3f} | "
            f"{np.median(py[s]['wall']):.3f} | {sum(py[s]['ok'])}/{total} |"
        )
    ratio = np.median(c["./prog"]["ms"]) / np.median(py["daqp"]["cpu"])
    print(
        f"C / Python daqp (CPU medians): {ratio:.2f}; C median DAQP iterations per step "
        f"{its:g}; steps Python certified and C did not: {missed}; largest |u_plan C - Python "
        f"daqp| where both certified {diff:.1e}",
        flush=True,
    )


def compare(u, y, root: Path, steps: int, rounds: int, segment: int) -> None:
    """The exported ℓ1 DAQP step against DeePC.solve on one replayed window sequence."""
    kw = dict(T_ini=2, horizon=12, reg_g="l1", reg_y="l1", u_min=-0.5, u_max=0.5)
    ctrls = {s: DeePC(u, y, solver=s, **kw) for s in ("daqp", "proxqp")}
    d = root / "compare_l1_daqp"
    progs = _build_step(ctrls["daqp"], d, polish_variant=True)
    refs = ([1.0, 0.5], [-0.5, 0.2], [0.3, -0.4])
    seq = [(100 + j, refs[(j // segment) % len(refs)]) for j in range(steps)]
    windows = [(u[k : k + 2], y[k : k + 2], r) for k, r in seq]
    res = _rounds(ctrls, d, progs, windows, rounds)
    title = f"paper system, l1/l1, |u| <= 0.5, {steps} consecutive windows x {rounds} rounds"
    _report(title, res, steps, rounds)


def _closed_loop_windows(case, ctrl: DeePC, steps: int, seed: int = 3) -> list:
    """The windows of the case's closed loop driven by ``ctrl.make_step``."""
    A, B, C, _ = case.plant.matrices
    rng = np.random.default_rng(seed)
    Ti = case.T_ini
    x = np.asarray(case.x0, dtype=float).copy()
    us, ys = np.zeros((steps + Ti, case.m)), np.zeros((steps + Ti, case.p))
    windows = []
    for t in range(steps + Ti):
        ys[t] = C @ x
        if case.noise is not None:
            ys[t] += case.noise.sample(1, case.p, case.plant.dt, rng)[0]
        if t >= Ti:
            w = (us[t - Ti : t].copy(), ys[t - Ti : t].copy(), case.reference_at(t - Ti))
            windows.append(w)
            us[t] = ctrl.make_step(*w)
        x = A @ x + B @ us[t]
    ctrl.reset()
    return windows


def compare_zoo(name: str, root: Path, steps: int, rounds: int) -> None:
    """The exported ℓ1 DAQP step against DeePC.solve on a zoo case's closed-loop windows."""
    from plants import zoo

    case = zoo.build(name)
    kw = case.deepc_kwargs("l1")
    ctrls = {s: DeePC(**kw, solver=s) for s in ("daqp", "proxqp")}
    sources = {
        "closed-loop": _closed_loop_windows(case, ctrls["proxqp"], steps),
        "replayed data": zoo.replay_windows(case, steps),
    }
    d = root / f"compare_{name}"
    progs = _build_step(ctrls["daqp"], d, polish_variant=False)
    for label, windows in sources.items():
        res = _rounds(ctrls, d, progs, windows, rounds)
        title = (
            f"{case.name}, l1 (λ_g = {kw['lambda_g']:g}) / {case.reg_y}, T = {case.T}, "
            f"T_ini = {case.T_ini}, N = {case.horizon}: {len(windows)} {label} windows x "
            f"{rounds} rounds"
        )
        _report(title, res, len(windows), rounds)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/bench_export")
    ap.add_argument("--windows", type=int, default=8)
    ap.add_argument("--budget", type=float, default=0.3, help="seconds of calls per window")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--compare", action="store_true", help="C l1 step vs DeePC.solve")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--segment", type=int, default=20, help="steps per reference")
    ap.add_argument("--zoo", default="", help="with --compare: zoo cases, e.g. linear-3x3")
    args = ap.parse_args()
    plant = paper_lti()
    u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
    root = Path(args.out)
    if args.compare:
        compare(u, y, root, args.steps, args.rounds, args.segment)
        for name in filter(None, args.zoo.split(",")):
            compare_zoo(name, root, args.steps, args.rounds)
        return
    print(
        "| solver:reg_g:reg_y[:b] | n | generated C [kB] | static lib [kB] | export [s] "
        "| make [s] | gcc opt | per call [ms] | status 0 | max err vs solve |"
    )
    print("|---|---:|---:|---:|---:|---:|---|---:|---:|---:|")
    for case in args.cases.split(","):
        r = run_case(case, u, y, root, args.windows, args.budget)
        print(
            f"| {r['case']} | {r['n']} | {r['solver_c_kB']:.0f} | {r['lib_kB']:.0f} | "
            f"{r['export_s']:.2f} | {r['build_s']:.1f} | {r['opt']} | {r['call_ms']:.3g} | "
            f"{r['ok']} | {r['max_err']:.1e} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
