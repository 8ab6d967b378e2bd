"""The cost of ``DeePC.update_data`` (new data without code generation) against one step.

Paper system: paper_lti, data u ~ N(0, 1e-3), output noise N(0, 1e-6), T = 600, the paper's
settings (PAPER_LTI) with each regularizer pair; zoo: every case of ``plants.zoo`` and each
of its regularizers, the second data set the case built with ``seed=1``. Per controller: the
median over ``--repeats`` updates (alternating between the two data sets) of the whole
``update_data`` call (and the fastest), how the new data are evaluated (its ``path``), and
the median over ``--windows`` windows of one ``DeePC.solve`` on the new data; the ratio
update / step.
Targets (issue 26): <= 5 ms on the paper system, <= 50x one step on every zoo case.

Run:  python benchmarks/bench_update.py [--repeats 20] [--windows 20] [--cases pulley,...]
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from deepc_casadi import DeePC
from deepc_casadi.presets import PAPER_LTI
from plants import GaussianNoise, collect_data, paper_lti, zoo


def measure(ctrl: DeePC, sets, windows, repeats: int) -> dict:
    """Median update and step times of ``ctrl`` over the data ``sets`` and ``windows``."""
    ups, path = [], ""
    for k in range(repeats):
        u, y = sets[(k + 1) % 2]
        t0 = time.perf_counter()
        path = ctrl.update_data(u, y).path
        ups.append(time.perf_counter() - t0)
    u, y = sets[repeats % 2]
    if not np.array_equal(ctrl.u_data, u):
        ctrl.update_data(u, y)
    steps, ok = [], 0
    for ui, yi, r in windows:
        sol = ctrl.solve(ui, yi, r)
        steps.append(sol.solve_time)
        ok += sol.solved
    up, st = float(np.median(ups)), float(np.median(steps))
    return dict(
        update=up, low=min(ups), step=st, ratio=up / st, path=path, solved=ok, n=len(windows)
    )


def paper(args) -> list[str]:
    plant = paper_lti()
    sets = [collect_data(plant, T=600, noise=GaussianNoise(1e-6), seed=s) for s in (0, 1)]
    u, y = sets[0]
    wins = [(u[t - 2 : t], y[t - 2 : t], np.array([0.1, -0.05])) for t in range(50, 550, 25)]
    wins = wins[: args.windows]
    out = []
    for reg_g, reg_y in (("l1", "l1"), ("l1", "l2"), ("l2", "l1"), ("projection", "l2")):
        ctrl = DeePC(*sets[0], **dict(PAPER_LTI, reg_g=reg_g, reg_y=reg_y))
        r = measure(ctrl, sets, wins, args.repeats)
        out.append(_row(f"paper {reg_g}/{reg_y}", r, 5e-3))
    return out


def _row(name: str, r: dict, target: float | None = None) -> str:
    verdict = ""
    if target is not None:
        verdict = "ok" if r["update"] <= target else "OVER 5 ms"
    else:
        verdict = "ok" if r["ratio"] <= 50 else "OVER 50x"
    return (
        f"| {name} | {r['path']} | {1e3 * r['update']:.2f} ({1e3 * r['low']:.2f}) | "
        f"{1e3 * r['step']:.2f} | "
        f"{r['ratio']:.1f} | {r['solved']}/{r['n']} | {verdict} |"
    )


def zoo_rows(args) -> list[str]:
    out = []
    for name in args.cases.split(","):
        case, other = zoo.build(name), zoo.build(name, seed=1)
        if other.u.shape != case.u.shape:
            out.append(f"| {name} | (second data set of another size: skipped) | | | | | |")
            continue
        wins = zoo.replay_windows(case, args.windows)
        for reg in case.lambda_g:
            kw = case.deepc_kwargs(reg)
            sets = [(case.u, case.y), (other.u, other.y)]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ctrl = DeePC(**kw)
                try:
                    r = measure(ctrl, sets, wins, args.repeats)
                except ValueError as err:  # the second set not exciting enough
                    out.append(f"| {name} {reg} | refused: {str(err)[:60]} | | | | | |")
                    continue
            out.append(_row(f"{name} {reg}", r))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--windows", type=int, default=20)
    ap.add_argument("--cases", default=",".join(zoo.CASES))
    ap.add_argument("--no-paper", action="store_true")
    args = ap.parse_args(argv)
    print("| controller | path | update ms (min) | step ms | update / step | solved | target |")
    print("|---|---|---|---|---|---|---|")
    rows = [] if args.no_paper else paper(args)
    for row in rows:
        print(row, flush=True)
    for row in zoo_rows(args):
        print(row, flush=True)


if __name__ == "__main__":
    main()
