"""Long closed-loop run with injected solver faults: does it finish, and does memory stay flat?

A DeePC controller (``reg_g="l2"``, DAQP primary, proxqp fallback: a fast configuration)
drives a stable 2-state plant for ``--steps`` steps while :class:`tests.faults.FaultyBackend`
injects faults into both solvers at random (each fault kind in turn, on a fraction
``--fault-rate`` of the primary solver's calls and on half of the fallback solver's calls).
Every ``--sample-every`` steps the resident set size (RSS) and, with ``--trace``, the Python
heap traced by :mod:`tracemalloc` are recorded; the growth after the warm-up is the figure to
watch.

Usage::

    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. python benchmarks/soak.py --steps 100000
    OPENBLAS_NUM_THREADS=1 PYTHONPATH=. python benchmarks/soak.py --steps 100000 --trace

The test suite runs a 3 000-step version (``tests/test_reliability.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
import tracemalloc
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from faults import FAULTS, inject, small_lti_data  # noqa: E402

from deepc_casadi import DeePC  # noqa: E402


def _rss_bytes() -> int:
    # current resident set size (Linux /proc; elsewhere the peak from getrusage)
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return _peak_rss_bytes()


def _peak_rss_bytes() -> int:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak if sys.platform == "darwin" else peak * 1024


def run(
    steps: int = 100_000,
    fault_rate: float = 0.02,
    sample_every: int = 5_000,
    warmup: int = 2_000,
    seed: int = 0,
    trace: bool = False,
) -> dict:
    """Run the soak; returns the figures (counts, memory samples, growth after warm-up).

    Parameters
    ----------
    steps : int
        Closed-loop steps.
    fault_rate : float
        Probability that a solver call is replaced by a fault (per backend call).
    sample_every : int
        Memory sampling period, in steps.
    warmup : int
        Steps after which the memory baseline is taken.
    seed : int
        Seeds the data, the noise, the reference and the fault schedule.
    trace : bool
        Also trace Python allocations (tracemalloc: slower, exact).
    """
    u_data, y_data, (A, B, C) = small_lti_data(T=300, seed=seed, noise=1e-3)
    ctrl = DeePC(
        u_data,
        y_data,
        T_ini=3,
        horizon=10,
        Q=10.0,
        R=0.1,
        lambda_g=1e-2,
        lambda_y=1e3,
        reg_g="l2",
        reg_y="l2",
        u_min=-2.0,
        u_max=2.0,
        y_min=-3.0,
        y_max=3.0,
        solver="daqp",
        fallback_solver="proxqp",
    )
    rng = np.random.default_rng(seed + 1)
    kinds = sorted(FAULTS)
    # the schedules are drawn per call from their own generators: O(1) memory for any length
    schedules = [np.random.default_rng(seed + 2), np.random.default_rng(seed + 3)]
    counter = [0]

    def planner(k_backend: int, rate: float):
        def plan(call: int):
            if schedules[k_backend].random() >= rate:
                return None
            counter[0] += 1
            return kinds[counter[0] % len(kinds)]

        return plan

    # the fallback solver is asked only after the primary failed; faulting half of those
    # calls makes the loop's own fallback (shifted plan, safe input) happen often
    fbs = inject(ctrl, planner(0, fault_rate), which="primary", seed=seed)
    fbs += inject(ctrl, planner(1, 0.5), which="fallback", seed=seed)
    Ti = ctrl.T_ini
    x = np.zeros(2)
    u_win = np.zeros((Ti, 1))
    y_win = np.zeros((Ti, 1))
    statuses: Counter = Counter()
    samples = []
    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    base_rss = base_traced = None
    ref = 1.0
    for t in range(steps):
        if t % 500 == 0:
            ref = float(rng.uniform(-1.5, 1.5))  # a new set point every 500 steps
        y_t = C @ x + 1e-3 * rng.standard_normal(1)
        u_t = ctrl.make_step(u_win, y_win, ref) if t >= Ti else np.zeros(1)
        if t >= Ti:
            statuses["solved" if ctrl.last_step_status == "solved" else "fallback"] += 1
        x = A @ x + B @ u_t
        u_win = np.roll(u_win, -1, axis=0)
        y_win = np.roll(y_win, -1, axis=0)
        u_win[-1], y_win[-1] = u_t, y_t
        if (t + 1) % sample_every == 0 or t + 1 == warmup:
            s = {"step": t + 1, "rss": _rss_bytes(), "time": time.perf_counter() - t0}
            if trace:
                s["traced"], s["traced_peak"] = tracemalloc.get_traced_memory()
            samples.append(s)
            if t + 1 == warmup:
                base_rss, base_traced = s["rss"], s.get("traced")
    elapsed = time.perf_counter() - t0
    if trace:
        tracemalloc.stop()
    after = [s for s in samples if s["step"] >= warmup] or samples[-1:]
    out = {
        "steps": steps,
        "seconds": elapsed,
        "faults": sum(fb.n_injected for fb in fbs),
        "faults_by_kind": dict(sum((fb.injected for fb in fbs), Counter())),
        "solved_steps": statuses["solved"],
        "fallback_steps": statuses["fallback"],
        "rss_start": samples[0]["rss"] if samples else _rss_bytes(),
        "rss_after_warmup": base_rss,
        "rss_max_after_warmup": max(s["rss"] for s in after),
        "rss_growth_bytes": max(s["rss"] for s in after) - (base_rss or after[0]["rss"]),
        "peak_rss": _peak_rss_bytes(),
        "samples": samples,
    }
    if trace:
        out["traced"] = [s["traced"] for s in samples]
        out["traced_growth_bytes"] = max(s["traced"] for s in after) - (
            base_traced if base_traced is not None else after[0]["traced"]
        )
        out["traced_peak"] = max(s["traced_peak"] for s in samples)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--fault-rate", type=float, default=0.02)
    ap.add_argument("--sample-every", type=int, default=5_000)
    ap.add_argument("--warmup", type=int, default=2_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trace", action="store_true", help="trace Python allocations too")
    ap.add_argument("--json", type=Path, help="write the figures to this file")
    a = ap.parse_args(argv)
    out = run(a.steps, a.fault_rate, a.sample_every, a.warmup, a.seed, a.trace)
    mb = 1 / 2**20
    print(
        f"steps {out['steps']} in {out['seconds']:.1f} s "
        f"({1e6 * out['seconds'] / out['steps']:.0f} µs/step)"
    )
    print(f"faults injected {out['faults']}: {out['faults_by_kind']}")
    print(f"solved steps {out['solved_steps']}, fallback steps {out['fallback_steps']}")
    print(
        f"RSS after warm-up {out['rss_after_warmup'] * mb:.1f} MiB, max after "
        f"{out['rss_max_after_warmup'] * mb:.1f} MiB (growth {out['rss_growth_bytes'] * mb:.2f}"
        f" MiB), peak RSS {out['peak_rss'] * mb:.1f} MiB"
    )
    if a.trace:
        print(
            f"traced Python heap growth after warm-up {out['traced_growth_bytes'] / 1024:.1f} "
            f"KiB, traced peak {out['traced_peak'] * mb:.2f} MiB"
        )
    for s in out["samples"]:
        extra = f", traced {s['traced'] / 1024:.0f} KiB" if "traced" in s else ""
        print(f"  step {s['step']:>7}: RSS {s['rss'] * mb:.1f} MiB{extra}, {s['time']:.0f} s")
    if a.json:
        from deepc_casadi.fileio import atomic_write_text

        atomic_write_text(a.json, json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
