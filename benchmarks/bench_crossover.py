"""Would a crossover pay on the ℓ1 working sets? proxqp stopped early, then active-set steps.

Records every working set the default controller (proxqp, row screening) solves on replayed
windows of zoo cases (``ℓ1``), then solves each recorded set again:

* ``tight``: as the controller does (its options, its warm start);
* per early stop (a loose ``eps_abs`` or a small iteration cap): the loose solve, then the
  KKT system of its active set (rows with multiplier > slack) and up to ``--steps``
  primal-dual active-set corrections, either all changes at once (``pdas``: wrong-signed
  rows leave, violated rows join) or at most one row out and one in per step (``pdas-1``);
  accepted only when the point verifies (primal feasible, right-signed multipliers:
  :class:`deepc_casadi.polish.ActiveSetPolisher`), otherwise the tight solve is paid too.

Printed per case and early stop: iterations and ms of the loose solves against the tight
ones, how many sets the corrections settle, and the total ms with the tight solve added on
the sets they do not settle (the crossover's cost with its fallback).

With ``--ab N``: instead, N replayed windows per case through controllers with the crossover
off and on (:class:`deepc_casadi.backends.crossover.Crossover` at eps 1e-3 and 1e-4), in an
order rotated every window: median and mean ms per step, certified steps. With
``--ab-scaling N``: the same with the working sets scaled (the default,
``deepc_casadi.backends.SCALE_SETS``) and not.

Run:  python benchmarks/bench_crossover.py [--cases unstable-2x2,pulley] [--windows 8]
      python benchmarks/bench_crossover.py --ab 24
      python benchmarks/bench_crossover.py --ab-scaling 24
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from deepc_casadi import DeePC, backends
from deepc_casadi.backends import proxqp as pq
from deepc_casadi.backends.crossover import Crossover, correct
from deepc_casadi.polish import ActiveSetPolisher
from plants import zoo

#: the early stops tried (proxqp option overrides)
STOPS = {
    "eps 1e-2": {"eps_abs": 1e-2},
    "eps 1e-4": {"eps_abs": 1e-4},
    "2 outer x 10": {"max_iter": 2, "max_iter_in": 10},
}


def record_sets(name: str, windows: int) -> list[dict]:
    """The working sets proxqp solves on ``windows`` replayed windows of case ``name``."""
    sets: list[dict] = []
    solve = pq.ProxQPBackend.setup_and_solve

    def recorder(self, P, q, A, b, C, l, u, warm=None):
        res = solve(self, P, q, A, b, C, l, u, warm)
        sets.append(dict(qp=(P, q, A, b, C, l, u), warm=warm, opts=dict(self.options)))
        return res

    case = zoo.build(name)
    ctrl = DeePC(**case.deepc_kwargs("l1"), solver="proxqp")
    pq.ProxQPBackend.setup_and_solve = recorder
    try:
        for u_ini, y_ini, r in zoo.replay_windows(case, windows):
            ctrl.solve(u_ini, y_ini, r)
    finally:
        pq.ProxQPBackend.setup_and_solve = solve
    return sets


def timed(rec: dict, over: dict):
    """``(result, seconds)`` of the recorded set solved with options ``over`` (best of 2)."""
    be = pq.ProxQPBackend({**rec["opts"], **over})
    best, res = np.inf, None
    for _ in range(2):
        t0 = time.perf_counter()
        res = be.setup_and_solve(*rec["qp"], rec["warm"])
        best = min(best, time.perf_counter() - t0)
    return res, best


def corrections(pol, qp, lo, hi, active, steps: int, one: bool):
    """Up to ``steps`` active-set corrections from ``active``; the verified point or None."""
    P, q, _, b, C = qp[:5]
    up, dn = active[0].copy(), active[1].copy()
    for k in range(steps + 1):
        out = pol._solve(P, q, b, lo, hi, 0, (up, dn))
        if out is not None or pol.last_point is None or k == steps:
            return out
        if not correct(pol, C, lo, hi, up, dn, one=one):
            return None
    return None


def _crossover_controllers(case) -> dict:
    """The case's ℓ1 controller with the crossover off and at eps 1e-3 and 1e-4."""
    ctrls = {}
    for v, eps in {"off": None, "eps 1e-3": 1e-3, "eps 1e-4": 1e-4}.items():
        ctrl = DeePC(**case.deepc_kwargs("l1"), solver="proxqp")
        inner = ctrl._backends[0][0]
        getattr(inner, "inner", inner).crossover = None if eps is None else Crossover(eps)
        ctrls[v] = ctrl
    return ctrls


def _scaling_controllers(case) -> dict:
    """The case's ℓ1 controller with the working sets scaled (the default) and not."""
    ctrls = {}
    for v, flag in {"sets unscaled": False, "sets scaled": True}.items():
        backends.SCALE_SETS = flag  # read when the controller builds its backend
        ctrls[v] = DeePC(**case.deepc_kwargs("l1"), solver="proxqp")
    backends.SCALE_SETS = True
    return ctrls


def ab(cases, windows: int, build=_crossover_controllers) -> None:
    """Controllers of ``build(case)`` interleaved on the same windows."""
    labels = list(build(zoo.build(cases[0])))
    print("| case | " + " | ".join(f"{v}: median / mean ms, certified" for v in labels) + " |")
    print("|---|" + "---|" * len(labels))
    for name in cases:
        case = zoo.build(name)
        ctrls = build(case)
        t = {v: [] for v in ctrls}
        ok = dict.fromkeys(ctrls, 0)
        for i, window in enumerate(zoo.replay_windows(case, windows)):
            order = list(ctrls)[i % len(ctrls) :] + list(ctrls)[: i % len(ctrls)]
            for v in order:
                sol = ctrls[v].solve(*window)
                t[v].append(1e3 * sol.solve_time)
                ok[v] += sol.status == "solved"
        cells = [f"{np.median(t[v]):.2f} / {np.mean(t[v]):.2f}, {ok[v]}/{windows}" for v in ctrls]
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="unstable-2x2,pulley,oscillating-masses,linear-3x3")
    ap.add_argument("--windows", type=int, default=8)
    ap.add_argument("--steps", type=int, default=8, help="active-set corrections at most")
    ap.add_argument("--ab", type=int, default=0, metavar="WINDOWS", help="controller A/B")
    ap.add_argument(
        "--ab-scaling", type=int, default=0, metavar="WINDOWS", help="A/B of the sets' scaling"
    )
    args = ap.parse_args(argv)
    n = args.ab or args.ab_scaling or args.windows
    print(f"bench_crossover: {time.strftime('%Y-%m-%d %H:%M')} windows={n}")
    if args.ab or args.ab_scaling:
        build = _crossover_controllers if args.ab else _scaling_controllers
        ab(args.cases.split(","), n, build)
        return
    print(
        "| case | sets | early stop | iterations loose / tight | ms loose / tight | "
        "settled pdas / pdas-1 | ms with fallback pdas / pdas-1 (tight alone) |"
    )
    print("|---|---|---|---|---|---|---|")
    for name in args.cases.split(","):
        sets = record_sets(name, args.windows)
        tight = [timed(rec, {}) for rec in sets]
        t_tight = sum(t for _, t in tight)
        for label, over in STOPS.items():
            it_l = it_t = 0
            t_loose, settled, with_fb = 0.0, [0, 0], [0.0, 0.0]
            for rec, (rt, tt) in zip(sets, tight, strict=True):
                r, tl = timed(rec, over)
                it_l, it_t, t_loose = it_l + r.iterations, it_t + rt.iterations, t_loose + tl
                P, _, A, _, C, l, u = rec["qp"]
                lo, hi = np.where(l <= -1e20, -np.inf, l), np.where(u >= 1e20, np.inf, u)
                for k, one in enumerate((False, True)):
                    pol = ActiveSetPolisher(A, C)
                    t0 = time.perf_counter()
                    act = pol.complementarity_sets(r.x, r.w, lo, hi)
                    ok = corrections(pol, rec["qp"], lo, hi, act, args.steps, one) is not None
                    with_fb[k] += tl + time.perf_counter() - t0 + (0.0 if ok else tt)
                    settled[k] += ok
            print(
                f"| {name} | {len(sets)} | {label} | {it_l} / {it_t} | "
                f"{1e3 * t_loose:.1f} / {1e3 * t_tight:.1f} | {settled[0]} / {settled[1]} | "
                f"{1e3 * with_fb[0]:.1f} / {1e3 * with_fb[1]:.1f} ({1e3 * t_tight:.1f}) |",
                flush=True,
            )


if __name__ == "__main__":
    main()
