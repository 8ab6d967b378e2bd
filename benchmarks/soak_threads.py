"""Threaded soak: 4 threads x N solves, one controller per thread and one shared controller.

Every answer is compared with the serial answer of the same window (computed first, on a
controller of its own): a "solved" answer whose plan or cost differs is counted as wrong, an
exception as a crash. One controller per thread repeats the serial sequence exactly, so its
answers must be bitwise equal; the shared controller interleaves the threads' windows
(different warm starts), so its plans are compared to 1e-5 relative.

    python benchmarks/soak_threads.py                 # 4 threads x 10 000 steps
    python benchmarks/soak_threads.py --steps 2000    # a shorter run
    python benchmarks/soak_threads.py --lock-cost     # one thread: solve with/without the lock
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from deepc_casadi import DeePC  # noqa: E402
from deepc_casadi.presets import RECOMMENDED_LTI as SETTINGS  # noqa: E402
from plants import GaussianNoise, collect_data, paper_lti  # noqa: E402

T_INI = SETTINGS["T_ini"]


def windows(u, y, count, seed):
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, u.shape[0] - T_INI, size=count)
    refs = rng.uniform(-0.05, 0.05, size=(count, y.shape[1]))  # near the regulated point
    return [(u[k : k + T_INI], y[k : k + T_INI], r) for k, r in zip(starts, refs, strict=True)]


def record(sol):
    return sol.status, sol.u.copy(), sol.cost


def compare(got, want, exact):
    """``(wrong solved, other status differences)`` of a thread's answers."""
    wrong = differ = 0
    for (st, u, c), (st0, u0, c0) in zip(got, want, strict=True):
        if st != st0:
            differ += 1
            wrong += st == "solved"
        elif st == "solved":
            same = (
                np.array_equal(u, u0) and c == c0
                if exact
                else np.allclose(u, u0, rtol=1e-5, atol=1e-6) and np.isclose(c, c0, rtol=1e-5)
            )
            wrong += not same
    return wrong, differ


def run(ctrl_of, work, threads):
    got = [[] for _ in range(threads)]
    crashes = []

    def loop(i):
        ctrl = ctrl_of(i)
        for w in work[i]:
            try:
                got[i].append(record(ctrl.solve(*w)))
            except Exception as err:  # noqa: BLE001 - counted as a crash
                crashes.append(repr(err))
                got[i].append(("crash", None, None))

    t0 = time.perf_counter()
    ts = [threading.Thread(target=loop, args=(i,)) for i in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    return got, crashes, time.perf_counter() - t0


def lock_cost(u, y, reps: int = 400) -> None:
    """Interleaved A/B on one thread: ``DeePC.solve`` against the same method without its lock."""
    from deepc_casadi.presets import PAPER_LTI

    for name, settings in (("RECOMMENDED_LTI", SETTINGS), ("PAPER_LTI", PAPER_LTI)):
        ctrl = DeePC(u, y, **settings)
        w = (u[:T_INI], y[:T_INI], np.full(y.shape[1], 0.01))
        locked, plain = DeePC.solve, DeePC.solve.__wrapped__
        for _ in range(20):
            locked(ctrl, *w)
        times: dict = {locked: [], plain: []}
        for i in range(reps):
            for f in (locked, plain) if i % 2 else (plain, locked):
                t0 = time.perf_counter()
                f(ctrl, *w)
                times[f].append(time.perf_counter() - t0)
        a, b = (statistics.median(times[f]) * 1e6 for f in (locked, plain))
        print(f"{name}: median solve {a:.1f} us with the lock, {b:.1f} us without")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000, help="solves per thread")
    ap.add_argument("--threads", type=int, default=4)
    ap.add_argument("--lock-cost", action="store_true", help="measure the lock's cost only")
    args = ap.parse_args()
    plant = paper_lti()
    u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
    if args.lock_cost:
        lock_cost(u, y)
        return
    work = [windows(u, y, args.steps, seed) for seed in range(args.threads)]

    t0 = time.perf_counter()
    want = []
    for ws in work:
        ref = DeePC(u, y, **SETTINGS)
        want.append([record(ref.solve(*w)) for w in ws])
    t_serial = time.perf_counter() - t0
    solved = sum(a[0] == "solved" for row in want for a in row)
    total = args.threads * args.steps
    print(f"serial: {total} solves in {t_serial:.1f} s, {solved} solved")

    own = [DeePC(u, y, **SETTINGS) for _ in range(args.threads)]
    shared = DeePC(u, y, **SETTINGS)
    for label, ctrl_of, exact in (
        ("one controller per thread", lambda i: own[i], True),
        ("one shared controller", lambda i: shared, False),
    ):
        got, crashes, dt = run(ctrl_of, work, args.threads)
        wrong = differ = 0
        for g, w in zip(got, want, strict=True):
            a, b = compare(g, w, exact)
            wrong, differ = wrong + a, differ + b
        print(
            f"{label}: {args.threads} threads x {args.steps} solves in {dt:.1f} s: "
            f"{wrong} wrong 'solved', {len(crashes)} crashes, {differ} other status changes"
        )
        for c in crashes[:3]:
            print("  crash:", c)


if __name__ == "__main__":
    main()
