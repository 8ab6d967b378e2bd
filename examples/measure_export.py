"""Measure exported-C sizes, compile times and per-call times (the table of docs/export.md).

Run from the repository root: ``python examples/measure_export.py OUT_DIR`` (a few minutes;
needs gcc). ``--quick`` measures one problem at -O0 with few calls (a smoke run).
"""

import argparse
import subprocess
import time
import timeit
from pathlib import Path

import numpy as np

from deepc_casadi import DeePC
from plants import GaussianNoise, collect_data, paper_lti

parser = argparse.ArgumentParser()
parser.add_argument("out", type=Path)
parser.add_argument("--quick", action="store_true")
args = parser.parse_args()

plant = paper_lti()
u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
cases = [
    ("l1", {}),
    ("l1", dict(u_min=-0.5, u_max=0.5)),
    ("l2", {}),
    ("l2", dict(u_min=-0.5, u_max=0.5)),
    ("projection", {}),
]
opts, calls, repeats = ("-O2", "-O0"), 200000, 3
if args.quick:
    cases, opts, calls, repeats = cases[2:3], ("-O0",), 2000, 1

print("reg_g bounds n n_in sizes[B] export[s] gcc[s] per_call_C[s] per_call_python[s]")
for reg, bnd in cases:
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg, **bnd)
    d = args.out / f"{reg}{'_b' if bnd else ''}"
    t = time.perf_counter()
    files = ctrl.export_c(d)
    t_exp = time.perf_counter() - t
    sizes = {k: v.stat().st_size for k, v in files.items()}
    compile_s, per_call = {}, {}
    for opt in opts:
        cmd = ["gcc", "-std=c99", "-Wall", "-Werror", opt, "main.c", "deepc_qp_data.c", "-lm"]
        t = time.perf_counter()
        subprocess.run([*cmd, "-o", f"prog{opt}"], cwd=d, check=True)
        compile_s[opt] = time.perf_counter() - t
    params = ctrl.qp_data(u[100:102], y[100:102], [1.0, 0.5])["params"]
    values = [repr(float(v)) for v in params]
    for opt in opts:
        runs = [
            subprocess.run(
                [f"./prog{opt}", "-t", str(calls), *values],
                cwd=d,
                capture_output=True,
                text=True,
                check=True,
            ).stdout.split()[-1]
            for _ in range(repeats)
        ]
        per_call[opt] = float(np.median([float(s) for s in runs]))
    python = min(timeit.repeat(ctrl.evaluator, number=calls // 10, repeat=repeats)) / (calls // 10)
    print(reg, bool(bnd), ctrl.form.n, ctrl.form.n_in, sizes, t_exp, compile_s, per_call, python)
