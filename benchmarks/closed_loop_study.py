"""Closed-loop study of DeePC on the paper's 2x2 plant and on the triple-mass-spring.

Reproduces every number and figure of ``docs/closed_loop.md``::

    cd /work/main
    PYTHONPATH=. python3 benchmarks/closed_loop_study.py --part all     # ~15 min, 1 core
    PYTHONPATH=. python3 benchmarks/closed_loop_study.py --part paper   # 2200 steps
    PYTHONPATH=. python3 benchmarks/closed_loop_study.py --part sweep   # 400-step trials
    PYTHONPATH=. python3 benchmarks/closed_loop_study.py --part seeds   # 4 data sets
    PYTHONPATH=. python3 benchmarks/closed_loop_study.py --part spring  # triple-mass-spring
    PYTHONPATH=. python3 benchmarks/closed_loop_study.py --part checks  # fallback diagnosis
    PYTHONPATH=. python3 benchmarks/closed_loop_study.py --part lowrank --seeds 0,1,2,3,4

Parts
-----
``paper``   paper_lti with the paper's settings (T = 600, u ~ N(0, 1e-3), output noise
            N(0, 1e-6), T_ini = 2, N = 12, Q = 100, R = 1, λ_g = 0.03, ℓ1) over 2200 steps
            (dt = 0.01 s), next to open loop (u = 0), a model-based MPC with the true model and
            the same N, Q, R, and the recommended settings; figures ``lti_paper.png``,
            ``lti_best.png``, ``lti_prediction.png``.
``sweep``   400-step trials of many settings (same data set), both scenarios.
``seeds``   the paper's and the recommended settings on 4 independent data sets / noise
            realisations, 2200 steps.
``spring``  triple_mass_spring (dt = 0.1 s, |u| <= 0.7), discs from 10 rad to rest; figure
            ``spring.png``.
``checks``  whether the fallbacks of one setting are real failures (check_tol, ℓ2 slack).
``lowrank`` the paper's settings (daqp) on the raw data and with the paper's low-rank step
            (``hankel_rank="auto"``, ``order=2``), x0 = [0.1, 0.01], 2200 steps, over the data
            seeds ``--seeds``; tail max |y| and ‖u‖ over the last 1000 steps.

Scenarios on paper_lti (reference 0 in both; the paper gives no x0 / reference):

* ``noise``  — x0 = [0, 0]: pure noise regulation. The noise is on the *measurement* only, so
  the open loop is exactly at rest and any feedback can only add motion; this scenario measures
  how much a controller reacts to noise (and whether it stays near the origin at all).
* ``offset`` — x0 = [0.05, 0]: a small initial offset, inside the range the data cover
  (|y1| <= 0.62 in the data set); open loop it rings with a ~66-sample period and decays by only
  0.9995 per sample (peak |y1| = 0.27 by non-normal growth).

Metrics: ``rmse`` = RMS of measured y - r over all steps and channels, ``rmse_true`` the same for
the noise-free output, ``tail`` = RMS of the noise-free y over the last 500 steps,
``|u|`` = sqrt(Σ_t ‖u_t‖²), ``max|y|`` measured, ``pred`` = RMS of the one-step prediction error
``ŷ_t - y_t`` (first predicted output vs the measured one), ``fallbacks`` = steps not "solved"
(``SimulationResult.n_failed``; simulate then applies the shifted previous plan).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from collections import Counter

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from deepc_casadi import DeePC, simulate  # noqa: E402
from deepc_casadi.presets import FIEDLER_SPRING, PAPER_LOW_RANK, PAPER_LTI
from plants import GaussianNoise, collect_data, paper_lti, triple_mass_spring  # noqa: E402

# ----------------------------------------------------------------------------- paper_lti setup
LTI_NOISE_VAR = 1e-6
LTI_DATA = dict(T=600, variance=1e-3)  # the paper's data set
PAPER = PAPER_LTI
# the settings this study recommends for paper_lti (see docs/closed_loop.md)
BEST = dict(T_ini=2, horizon=12, Q=100.0, R=10.0, lambda_g=1e6, reg_g="projection")
SCENARIOS = {"noise": [0.0, 0.0], "offset": [0.05, 0.0]}
DATA_SEED, NOISE_SEED = 1, 2  # the main runs (data seed 1 = tests/conftest.py paper_data)

# (label, DeePC overrides of PAPER, data overrides)
SWEEP = [
    ("paper (l1, λ=0.03, N=12)", {}, {}),
    ("paper, |u|<=0.1", dict(u_min=-0.1, u_max=0.1), {}),
    ("paper, N=40", dict(horizon=40), {}),
    ("paper, T=1200", {}, dict(T=1200)),
    ("paper, data var 1e-2", {}, dict(variance=1e-2)),
    ("l1 λ=0.1", dict(lambda_g=0.1), {}),
    ("l1 λ=0.3", dict(lambda_g=0.3), {}),
    ("l1 λ=1", dict(lambda_g=1.0), {}),
    ("l1 λ=10", dict(lambda_g=10.0), {}),
    ("l2 λ=1e-6", dict(reg_g="l2", lambda_g=1e-6), {}),
    ("l2 λ=1e-2", dict(reg_g="l2", lambda_g=1e-2), {}),
    ("l2 λ=1", dict(reg_g="l2", lambda_g=1.0), {}),
    ("l2 λ=100", dict(reg_g="l2", lambda_g=100.0), {}),
    ("proj λ=1", dict(reg_g="projection", lambda_g=1.0), {}),
    ("proj λ=1e2", dict(reg_g="projection", lambda_g=1e2), {}),
    ("proj λ=1e4", dict(reg_g="projection", lambda_g=1e4), {}),
    ("proj λ=1e6", dict(reg_g="projection", lambda_g=1e6), {}),
    ("proj λ=1e6, R=10 (best)", dict(reg_g="projection", lambda_g=1e6, R=10.0), {}),
    ("proj λ=1e6, R=100", dict(reg_g="projection", lambda_g=1e6, R=100.0), {}),
    ("proj λ=1e6, N=40", dict(reg_g="projection", lambda_g=1e6, horizon=40), {}),
    ("proj λ=1e6, T_ini=4", dict(reg_g="projection", lambda_g=1e6, T_ini=4), {}),
]

# ----------------------------------------------------------------------------- spring setup
SPRING_NOISE_VAR = 2.5e-9
SPRING_LIMIT = 0.7
# uniform excitation on [-0.7, 0.7] (variance 0.7²/3), from rest, T = 400 samples (40 s)
SPRING_DATA = dict(T=400, excitation="uniform", variance=SPRING_LIMIT**2 / 3)
SPRING_DATA_SEED, SPRING_NOISE_SEED = 11, 12
SPRING_STEPS = 150  # 15 s
SPRING_CONTROL_START = 3  # t = 0.3 s; simulate starts at max(control_start, T_ini)
SPRING_REST_TOL = 0.05  # rad
FIEDLER = FIEDLER_SPRING
SPRING_VARIANTS = [
    ("Fiedler & Lucia (T_ini=4, N=40, l2)", {}, {}),
    ("  data collected at 10 rad", {}, dict(x0="plant")),
    ("  T=200", {}, dict(T=200)),
    ("  Gaussian excitation (clipped)", {}, dict(excitation="gaussian")),
    ("  N=12", dict(horizon=12), {}),
    ("  N=20", dict(horizon=20), {}),
    ("  T_ini=2", dict(T_ini=2), {}),
    ("  R=1", dict(R=1.0), {}),
    ("  λ_g=100", dict(lambda_g=100.0), {}),
    ("  projection λ_g=1e4", dict(reg_g="projection", lambda_g=1e4), {}),
    (
        "paper's 2x2 settings (T_ini=2, N=12, Q=100, R=1, l1 0.03)",
        dict(T_ini=2, horizon=12, Q=100.0, R=1.0, lambda_g=0.03, reg_g="l1", reg_y="l1"),
        {},
    ),
]


# ============================================================================= helpers
def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def md_table(rows: list[dict], cols: list[tuple[str, str, str]]) -> str:
    """Markdown table; cols = (key, header, format)."""
    out = ["| " + " | ".join(h for _, h, _ in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = []
        for k, _, f in cols:
            v = r.get(k, "")
            cells.append(format(v, f) if isinstance(v, (int, float, np.floating)) and f else str(v))
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def lti_data(seed: int = DATA_SEED, **over):
    kw = dict(LTI_DATA, **over)
    return collect_data(paper_lti(), noise=GaussianNoise(LTI_NOISE_VAR), seed=seed, **kw)


def lti_metrics(res, pred=None) -> dict:
    e = res.y - res.r
    d = dict(
        fallbacks=res.n_failed,
        rmse=float(np.sqrt(np.mean(e**2))),
        rmse_true=float(np.sqrt(np.mean((res.y_true - res.r) ** 2))),
        tail=float(np.sqrt(np.mean((res.y_true[-500:] - res.r[-500:]) ** 2))),
        unorm=float(np.linalg.norm(res.u)),
        umax=float(np.abs(res.u).max()),
        ymax=float(np.abs(res.y).max()),
        y_end=float(np.abs(res.y_true[-1]).max()),
        solve_ms=float(np.nanmedian(res.solve_time) * 1e3),
    )
    if pred is not None:
        ok = ~np.isnan(pred[:, 0])
        d["pred"] = float(np.sqrt(np.mean((pred[ok] - res.y[ok]) ** 2)))
    return d


def run_lti(cfg: dict, x0, steps: int, data_seed=DATA_SEED, noise_seed=NOISE_SEED, data=None):
    """One closed loop on paper_lti; returns (result, metrics, one-step predictions)."""
    plant = paper_lti()
    u, y = lti_data(data_seed, **(data or {}))
    ctrl = DeePC(u, y, **cfg)
    pred = np.full((steps, 2), np.nan)

    def cb(t, sol):
        if sol.solved:
            pred[t] = sol.y[0]

    res = simulate(
        plant,
        ctrl,
        steps=steps,
        reference=0.0,
        noise=GaussianNoise(LTI_NOISE_VAR),
        x0=x0,
        seed=noise_seed,
        callback=cb,
    )
    return res, lti_metrics(res, pred), pred, ctrl


def lti_open_loop(x0, steps: int, noise_seed=NOISE_SEED) -> dict:
    """u = 0; noise drawn exactly as simulate draws it (same seed, same stream)."""
    A, B, C, D = paper_lti().matrices
    rng = np.random.default_rng(noise_seed)
    v = GaussianNoise(LTI_NOISE_VAR).sample(steps, 2, 0.01, rng)
    x = np.asarray(x0, float)
    yt = np.zeros((steps, 2))
    for t in range(steps):
        yt[t] = C @ x
        x = A @ x
    y = yt + v
    return dict(
        y=y,
        y_true=yt,
        u=np.zeros((steps, 2)),
        fallbacks=0,
        rmse=float(np.sqrt(np.mean(y**2))),
        rmse_true=float(np.sqrt(np.mean(yt**2))),
        tail=float(np.sqrt(np.mean(yt[-500:] ** 2))),
        unorm=0.0,
        umax=0.0,
        ymax=float(np.abs(y).max()),
        y_end=float(np.abs(yt[-1]).max()),
    )


def lti_model_mpc(x0, steps: int, N=12, Q=100.0, R=1.0, noise_seed=NOISE_SEED) -> dict:
    """Unconstrained linear MPC with the *true* model and the DeePC cost (same N, Q, R, same
    timing: u_t from y_{t-1}, u_{t-1}; x̂_t = A y_{t-1} + B u_{t-1}, no filter)."""
    A, B, C, D = paper_lti().matrices
    n, m = B.shape
    p = C.shape[0]
    Phi = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(N)])
    G = np.zeros((p * N, m * N))
    for k in range(N):
        for j in range(k):
            G[k * p : (k + 1) * p, j * m : (j + 1) * m] = (
                C @ np.linalg.matrix_power(A, k - 1 - j) @ B
            )
    K = -np.linalg.solve(Q * G.T @ G + R * np.eye(m * N), Q * G.T @ Phi)[:m]
    rng = np.random.default_rng(noise_seed)
    v = GaussianNoise(LTI_NOISE_VAR).sample(steps, 2, 0.01, rng)
    x = np.asarray(x0, float)
    y, yt, u = np.zeros((steps, p)), np.zeros((steps, p)), np.zeros((steps, m))
    for t in range(steps):
        if t >= 2:
            u[t] = K @ (A @ y[t - 1] + B @ u[t - 1])
        yt[t] = C @ x
        y[t] = yt[t] + v[t]
        x = A @ x + B @ u[t]
    return dict(
        y=y,
        y_true=yt,
        u=u,
        fallbacks=0,
        rmse=float(np.sqrt(np.mean(y**2))),
        rmse_true=float(np.sqrt(np.mean(yt**2))),
        tail=float(np.sqrt(np.mean(yt[-500:] ** 2))),
        unorm=float(np.linalg.norm(u)),
        umax=float(np.abs(u).max()),
        ymax=float(np.abs(y).max()),
        y_end=float(np.abs(yt[-1]).max()),
    )


LTI_COLS = [
    ("setting", "setting", ""),
    ("scenario", "scenario", ""),
    ("fallbacks", "fallbacks", "d"),
    ("rmse", "RMSE y", ".2e"),
    ("rmse_true", "RMSE y (noise-free)", ".2e"),
    ("tail", "tail RMS (last 500)", ".2e"),
    ("unorm", "‖u‖", ".3g"),
    ("umax", "max|u|", ".3g"),
    ("ymax", "max|y|", ".3g"),
    ("pred", "1-step pred. RMSE", ".2e"),
    ("solve_ms", "median solve [ms]", ".2f"),
]


# ============================================================================= parts
def part_paper(args) -> None:
    steps = args.steps
    rows, keep = [], {}
    for scen, x0 in SCENARIOS.items():
        for label, cfg in (("paper settings", PAPER), ("recommended", BEST)):
            t0 = time.perf_counter()
            res, m, pred, ctrl = run_lti(cfg, x0, steps)
            log(f"  {label} / {scen}: {time.perf_counter() - t0:.1f} s")
            st = Counter(s for s in res.status if s not in ("solved", "open-loop"))
            m.update(setting=label, scenario=scen, statuses=dict(st))
            rows.append(m)
            keep[(label, scen)] = (res, pred, ctrl)
        ol = lti_open_loop(x0, steps)
        ol.update(setting="open loop (u = 0)", scenario=scen)
        rows.append(ol)
        keep[("open", scen)] = ol
        mp = lti_model_mpc(x0, steps)
        mp.update(setting="model MPC (true A,B; N=12,Q=100,R=1)", scenario=scen)
        rows.append(mp)
    print(
        f"\n### paper_lti, {steps} steps (dt = 0.01 s), data seed {DATA_SEED}, "
        f"noise seed {NOISE_SEED}\n"
    )
    print(md_table(rows, LTI_COLS))
    for r in rows:
        if r.get("statuses"):
            print(f"  non-solved statuses, {r['setting']} / {r['scenario']}: {r['statuses']}")

    # the paper settings' end state: what the controller predicts vs what happens
    res, pred, ctrl = keep[("paper settings", "offset")]
    t = steps - 1
    sol = ctrl.solve(res.u[t - 2 : t], res.y[t - 2 : t], np.zeros(2))
    A, B, C, D = paper_lti().matrices
    x = res.x[t].copy()
    ytrue = []
    for k in range(ctrl.horizon):
        ytrue.append(C @ x)
        x = A @ x + B @ sol.u[k]
    ytrue = np.array(ytrue)
    reg = sol.lambda_g * np.abs(sol.g).sum()
    print("\n### Why the paper settings drift (offset scenario, last step)\n")
    print(
        f"- y_ini (last measured) = {np.round(res.y[t - 1], 3)}, "
        f"applied u = {np.round(res.u[t - 1], 3)}"
    )
    print(
        f"- predicted y_t = {np.round(sol.y[0], 3)}, y_(t+N-1) = {np.round(sol.y[-1], 3)}; "
        f"true response to the plan: y_t = {np.round(ytrue[0], 3)}, "
        f"y_(t+N-1) = {np.round(ytrue[-1], 3)}"
    )
    print(
        f"- ‖g‖₁ = {np.abs(sol.g).sum():.4g}, λ_g‖g‖₁ = {reg:.4g} of J = {sol.cost:.4g}; "
        f"‖σ_y‖∞ = {np.abs(sol.sigma_y).max():.2e}"
    )
    print(
        f"- cost of the true response of that plan: "
        f"{float(np.sum(100 * ytrue**2) + np.sum(sol.u**2)):.4g}"
    )
    Gdc = C @ np.linalg.solve(np.eye(2) - A, B)
    print(
        f"- DC gain C(I-A)^-1 B · u_applied = {np.round(Gdc @ res.u[t - 1], 3)} "
        f"(the plant simply sits at the steady state of the held input)"
    )

    if args.figures:
        fig_lti(
            keep,
            "paper settings",
            "lti_paper.png",
            args.figdir,
            steps,
            "paper settings (ℓ1, λ_g = 0.03, N = 12, Q = 100, R = 1)",
        )
        fig_lti(
            keep,
            "recommended",
            "lti_best.png",
            args.figdir,
            steps,
            "recommended (projection, λ_g = 1e6, N = 12, Q = 100, R = 10)",
        )
        fig_pred(keep, args.figdir)


def fig_lti(keep, label, name, figdir, steps, title) -> None:
    t = np.arange(steps) * 0.01
    fig, ax = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
    for j, scen in enumerate(SCENARIOS):
        res, _, _ = keep[(label, scen)]
        ol = keep[("open", scen)]
        for i in range(2):
            ax[0, j].plot(t, res.y[:, i], lw=1, label=f"y{i + 1} closed loop")
            ax[0, j].plot(t, ol["y"][:, i], "--", lw=0.8, label=f"y{i + 1} open loop")
            ax[1, j].plot(t, res.u[:, i], lw=0.8, alpha=0.75, label=f"u{i + 1}")
        ax[0, j].set_title(f"{scen}: x0 = {SCENARIOS[scen]}, r = 0")
        ax[0, j].set_ylabel("y (measured)")
        ax[1, j].set_ylabel("u")
        ax[1, j].set_xlabel("t [s]")
        ax[0, j].legend(fontsize=7, ncol=2)
        ax[1, j].legend(fontsize=7)
        for a in ax[:, j]:
            a.grid(alpha=0.3)
    fig.suptitle(f"paper_lti, {title}")
    fig.tight_layout()
    path = os.path.join(figdir, name)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    log(f"  wrote {path}")


def fig_pred(keep, figdir) -> None:
    n = 300
    t = np.arange(n) * 0.01
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.6))
    for a, label in zip(ax, ("paper settings", "recommended"), strict=True):
        res, pred, _ = keep[(label, "offset")]
        a.plot(t, res.y[:n, 0], lw=1.2, label="measured y1")
        a.plot(t, pred[:n, 0], lw=0.9, label="DeePC's prediction of y1 (first step of the plan)")
        a.set_title(f"{label}, offset scenario")
        a.set_xlabel("t [s]")
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    path = os.path.join(figdir, "lti_prediction.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    log(f"  wrote {path}")


def part_sweep(args) -> None:
    steps = args.trial_steps
    rows = []
    for label, over, data in SWEEP:
        cfg = dict(PAPER, **over)
        for scen, x0 in SCENARIOS.items():
            t0 = time.perf_counter()
            res, m, _, _ = run_lti(cfg, x0, steps, data=data)
            log(f"  {label} / {scen}: {time.perf_counter() - t0:.1f} s")
            m.update(setting=label, scenario=scen)
            rows.append(m)
    for scen, x0 in SCENARIOS.items():
        ol = lti_open_loop(x0, steps)
        ol.update(setting="open loop (u = 0)", scenario=scen)
        rows.append(ol)
    print(f"\n### paper_lti sweep, {steps} steps, data seed {DATA_SEED}, noise seed {NOISE_SEED}\n")
    cols = [c for c in LTI_COLS if c[0] != "tail"]
    for scen in SCENARIOS:
        print(f"\nscenario {scen} (x0 = {SCENARIOS[scen]})\n")
        print(md_table([r for r in rows if r["scenario"] == scen], cols))


def part_seeds(args) -> None:
    steps = args.steps
    rows = []
    for label, cfg in (("paper settings", PAPER), ("recommended", BEST)):
        for ds in args.seeds:
            for scen, x0 in SCENARIOS.items():
                t0 = time.perf_counter()
                res, m, _, _ = run_lti(cfg, x0, steps, data_seed=ds, noise_seed=100 + ds)
                log(f"  {label} / seed {ds} / {scen}: {time.perf_counter() - t0:.1f} s")
                m.update(setting=label, scenario=scen, seed=ds)
                rows.append(m)
    print(f"\n### paper_lti, {steps} steps, data seeds {args.seeds} (noise seed 100 + data seed)\n")
    cols = [("setting", "setting", ""), ("seed", "data seed", "d")] + [
        c for c in LTI_COLS if c[0] not in ("setting",)
    ]
    print(md_table(rows, cols))

    # is a larger ℓ1 weight a robust fix? short trials of l1 λ = 0.3 / 1 on the same data sets
    rows = []
    for lam in (0.3, 1.0):
        for ds in args.seeds:
            res, m, _, _ = run_lti(
                dict(PAPER, lambda_g=lam),
                SCENARIOS["offset"],
                args.trial_steps,
                data_seed=ds,
                noise_seed=100 + ds,
            )
            log(f"  l1 λ={lam} / seed {ds} / offset: done")
            m.update(setting=f"l1 λ={lam}", scenario="offset", seed=ds)
            rows.append(m)
    print(
        f"\n### l1 with a larger λ_g, offset scenario, {args.trial_steps} steps, "
        f"data seeds {args.seeds}\n"
    )
    print(md_table(rows, [c for c in cols if c[0] != "tail"]))


def part_lowrank(args) -> None:
    """Raw data against the paper's low-rank step, same data, noise and x0 per seed."""
    steps, tail = args.steps, min(1000, args.steps)
    x0 = [0.1, 0.01]
    rows = []
    for ds in args.seeds:
        for label, cfg in (
            ("raw data", dict(PAPER, solver="daqp")),
            ("hankel_rank='auto' (n=2)", dict(PAPER_LOW_RANK, solver="daqp")),
        ):
            t0 = time.perf_counter()
            res, m, _, ctrl = run_lti(cfg, x0, steps, data_seed=ds, noise_seed=100 + ds)
            lr = ctrl.low_rank
            log(f"  {label} / seed {ds}: {time.perf_counter() - t0:.1f} s")
            m.update(
                setting=label,
                seed=ds,
                tail_ymax=float(np.abs(res.y[-tail:]).max()),
                tail_ymax_true=float(np.abs(res.y_true[-tail:]).max()),
                tail_unorm=float(np.linalg.norm(res.u[-tail:])),
                rounds="" if lr is None else lr.iterations,
                residual="" if lr is None else lr.residual[-1],
                sv_ratio="" if lr is None else lr.sv_ratio,
                statuses=dict(Counter(s for s in res.status if s not in ("solved", "open-loop"))),
            )
            rows.append(m)
    print(
        f"\n### paper_lti, paper settings (daqp), raw vs low-rank data, x0 = {x0}, {steps} "
        f"steps, data seeds {args.seeds} (noise seed 100 + data seed)\n"
    )
    print(
        md_table(
            rows,
            [
                ("setting", "data", ""),
                ("seed", "data seed", "d"),
                ("tail_ymax", f"max abs(y), last {tail}", ".3g"),
                ("tail_ymax_true", f"max abs(y) noise-free, last {tail}", ".3g"),
                ("tail_unorm", f"‖u‖, last {tail}", ".3g"),
                ("fallbacks", "steps not certified", "d"),
                ("rounds", "Cadzow rounds", "d"),
                ("residual", "‖w_d − ŵ‖", ".3g"),
                ("sv_ratio", "σ₃₁/σ₁", ".1e"),
            ],
        )
    )
    for r in rows:
        if r["statuses"]:
            print(f"  not certified, {r['setting']} / seed {r['seed']}: {r['statuses']}")


# ----------------------------------------------------------------------------- spring
def spring_metrics(y_true, u, dt) -> dict:
    a = np.abs(y_true).max(axis=1)
    above = np.flatnonzero(a >= SPRING_REST_TOL)
    settle = (above[-1] + 1) * dt if above.size else 0.0
    if above.size and above[-1] == len(a) - 1:
        settle = float("nan")
    return dict(
        settle=settle,
        y_end=float(a[-1]),
        y_mid_end=float(abs(y_true[-1, 1])),
        umax=float(np.abs(u).max()),
        u_end=str(np.round(u[-1], 3).tolist()),
        rmse_true=float(np.sqrt(np.mean(y_true**2))),
    )


def spring_data(seed=SPRING_DATA_SEED, **over):
    plant = triple_mass_spring()
    kw = dict(SPRING_DATA, **over)
    x0 = kw.pop("x0", None)
    x0 = plant.x0 if isinstance(x0, str) else np.zeros(plant.nx) if x0 is None else x0
    return collect_data(plant, noise=GaussianNoise(SPRING_NOISE_VAR), seed=seed, x0=x0, **kw)


def run_spring(cfg: dict, steps=SPRING_STEPS, data=None, noise_seed=SPRING_NOISE_SEED):
    plant = triple_mass_spring()
    u, y = spring_data(**(data or {}))
    ctrl = DeePC(u, y, **cfg)
    res = simulate(
        plant,
        ctrl,
        steps=steps,
        reference=0.0,
        noise=GaussianNoise(SPRING_NOISE_VAR),
        seed=noise_seed,
        control_start=SPRING_CONTROL_START,
    )
    m = spring_metrics(res.y_true, res.u, plant.dt)
    m.update(
        fallbacks=res.n_failed,
        solve_ms=float(np.nanmedian(res.solve_time) * 1e3),
        start=res.control_start * plant.dt,
    )
    return res, m


def spring_open_loop(steps=SPRING_STEPS):
    plant = triple_mass_spring()
    _, yt = plant.simulate_open_loop(np.zeros((steps, 2)))
    return yt


def spring_model_mpc(steps=SPRING_STEPS, N=40, Q=1.0, R=0.1, start=4):
    """Constrained MPC with the true model and exact state (same N, Q, R, bounds, start):
    the best a predictive controller with this horizon can do, for comparison."""
    import qpsolvers
    import scipy.sparse as sp

    plant = triple_mass_spring()
    A, B, C, D = plant.matrices
    n, m = B.shape
    p = C.shape[0]
    # y_k (k = 0..N-1) = C A^k x_t + Σ_{j<k} C A^{k-1-j} B u_j
    Phi = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(N)])
    G = np.zeros((p * N, m * N))
    for k in range(1, N):
        for j in range(k):
            G[k * p : (k + 1) * p, j * m : (j + 1) * m] = (
                C @ np.linalg.matrix_power(A, k - 1 - j) @ B
            )
    H = 2 * (Q * G.T @ G + R * np.eye(m * N))
    lb, ub = -SPRING_LIMIT * np.ones(m * N), SPRING_LIMIT * np.ones(m * N)
    x = plant.x0.copy()
    yt, u = np.zeros((steps, p)), np.zeros((steps, m))
    for t in range(steps):
        if t >= start:
            f = 2 * Q * G.T @ (Phi @ x)
            z = qpsolvers.solve_qp(sp.csc_matrix(H), f, lb=lb, ub=ub, solver="proxqp", eps_abs=1e-9)
            u[t] = np.clip(z[:m], -SPRING_LIMIT, SPRING_LIMIT)
        yt[t] = C @ x
        x = A @ x + B @ u[t]
    return yt, u


def spring_min_settle(steps=SPRING_STEPS, start=SPRING_CONTROL_START) -> float:
    """Physical bound: the earliest sample Ts for which *some* input sequence with |u| <= 0.7
    (applied from ``start``, exact model and state) keeps all discs within the rest tolerance
    for every k in [Ts, steps) — a linear feasibility problem, bisected over Ts."""
    import scipy.optimize as so

    plant = triple_mass_spring()
    A, B, C, D = plant.matrices
    powers = [np.eye(plant.nx)]
    for _ in range(steps):
        powers.append(A @ powers[-1])
    free = list(range(start, steps))
    nf = 2 * len(free)

    def feasible(Ts: int) -> bool:
        Aub, bub = [], []
        for k in range(Ts, steps):
            M = np.zeros((3, nf))
            for i, j in enumerate(free):
                if j < k:
                    M[:, 2 * i : 2 * i + 2] = C @ powers[k - 1 - j] @ B
            c = C @ powers[k] @ plant.x0
            Aub += [M, -M]
            bub += [SPRING_REST_TOL - c, SPRING_REST_TOL + c]
        r = so.linprog(
            np.zeros(nf),
            A_ub=np.vstack(Aub),
            b_ub=np.concatenate(bub),
            bounds=[(-SPRING_LIMIT, SPRING_LIMIT)] * nf,
            method="highs",
        )
        return r.status == 0

    lo, hi = start, steps - 1
    if not feasible(hi):
        return float("nan")
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    return hi * plant.dt


def part_spring(args) -> None:
    plant = triple_mass_spring()
    dt = plant.dt
    steps = args.spring_steps
    rows, keep = [], {}
    variants = SPRING_VARIANTS if not args.spring_main_only else SPRING_VARIANTS[:1]
    for label, over, data in variants:
        t0 = time.perf_counter()
        res, m = run_spring(dict(FIEDLER, **over), steps=steps, data=data)
        log(f"  {label.strip()}: {time.perf_counter() - t0:.1f} s")
        m.update(setting=label)
        rows.append(m)
        keep[label] = res
    yo = spring_open_loop(steps)
    mo = spring_metrics(yo, np.zeros((steps, 2)), dt)
    mo.update(setting="open loop (u = 0)", fallbacks=0)
    rows.append(mo)
    ym, um = spring_model_mpc(steps)
    mm = spring_metrics(ym, um, dt)
    mm.update(setting="model MPC (true model + state, N=40, Q=I, R=0.1)", fallbacks=0, start=0.4)
    rows.append(mm)
    yo_long = spring_open_loop(600)
    ol_settle = spring_metrics(yo_long, np.zeros((600, 2)), dt)["settle"]
    print(
        f"\n### triple_mass_spring, {steps} steps (dt = {dt} s), discs from 10 rad, r = 0, "
        f"|u| <= {SPRING_LIMIT}\n"
    )
    cols = [
        ("setting", "setting", ""),
        ("fallbacks", "fallbacks", "d"),
        ("start", "control from [s]", ".1f"),
        ("settle", f"settled (|y|<{SPRING_REST_TOL}) [s]", ".1f"),
        ("y_end", f"max|y| at {steps * dt:.0f} s", ".2e"),
        ("umax", "max|u|", ".3f"),
        ("u_end", "u at the end", ""),
        ("rmse_true", "RMS y", ".3f"),
        ("solve_ms", "median solve [ms]", ".2f"),
    ]
    print(md_table(rows, cols))
    print(f"\nopen loop reaches |y| < {SPRING_REST_TOL} rad for good only at t = {ol_settle:.1f} s")
    tmin = spring_min_settle(steps)
    print(
        f"physical bound (LP, exact model, |u| <= {SPRING_LIMIT} from t = "
        f"{SPRING_CONTROL_START * dt:.1f} s): no input keeps all discs within "
        f"{SPRING_REST_TOL} rad before t = {tmin:.1f} s"
    )

    if args.figures:
        res = keep[SPRING_VARIANTS[0][0]]
        t = np.arange(steps) * dt
        fig, ax = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
        for i in range(3):
            ax[0].plot(t, res.y[:, i], lw=1.2, label=f"disc {i + 1} (DeePC)")
        ax[0].plot(t, yo[:, 1], "k--", lw=0.8, label="disc 2, open loop")
        ax[0].plot(t, ym[:, 1], "k:", lw=1.0, label="disc 2, model MPC (true model)")
        ax[0].axhspan(-SPRING_REST_TOL, SPRING_REST_TOL, color="g", alpha=0.15)
        ax[0].set_ylabel("disc angle [rad]")
        ax[0].legend(fontsize=7, ncol=2)
        ax[0].set_title(
            "triple_mass_spring: Fiedler & Lucia settings (T_ini=4, N=40, Q=I, "
            "R=0.1I, ℓ2 λ_g=1, λ_y=1e4), |u| ≤ 0.7"
        )
        for i in range(2):
            ax[1].step(t, res.u[:, i], where="post", lw=1.2, label=f"motor {i + 1}")
        ax[1].axhline(SPRING_LIMIT, color="r", lw=0.6)
        ax[1].axhline(-SPRING_LIMIT, color="r", lw=0.6)
        ax[1].set_ylabel("u (motor angle) [rad]")
        ax[1].set_xlabel("t [s]")
        ax[1].legend(fontsize=7)
        for a in ax:
            a.grid(alpha=0.3)
        fig.tight_layout()
        path = os.path.join(args.figdir, "spring.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        log(f"  wrote {path}")


def part_checks(args) -> None:
    """Are the fallbacks of e.g. projection/T_ini = 4 real solver failures? Re-run the same
    loop with a looser solution check (check_tol) and with an ℓ2 slack: if the trajectory is
    unchanged while the fallbacks vanish, the rejected answers were accurate."""
    steps = args.trial_steps
    rows = []
    proj = dict(PAPER, reg_g="projection", lambda_g=1e6, T_ini=4)
    l1 = dict(PAPER, lambda_g=10.0)
    for label, cfg in (
        ("proj λ=1e6, T_ini=4 (check_tol=1e-6, default)", proj),
        ("  check_tol=1e-5", dict(proj, check_tol=1e-5)),
        ("  reg_y='l2'", dict(proj, reg_y="l2")),
        ("l1 λ=10 (check_tol=1e-6, default)", l1),
        ("  check_tol=1e-5", dict(l1, check_tol=1e-5)),
    ):
        res, m, _, _ = run_lti(cfg, SCENARIOS["offset"], steps)
        bad = Counter(
            re.sub(r"\d[\d.e+-]*", "#", s.split(" -> ")[0])
            for s in res.status
            if s not in ("solved", "open-loop")
        )
        m.update(setting=label, scenario="offset", kinds=str(dict(bad)) if bad else "")
        rows.append(m)
    print(f"\n### Fallback check, offset scenario, {steps} steps\n")
    print(
        md_table(
            rows,
            [
                ("setting", "setting", ""),
                ("fallbacks", "fallbacks", "d"),
                ("rmse", "RMSE y", ".4e"),
                ("kinds", "rejections", ""),
            ],
        )
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--part",
        choices=["paper", "sweep", "seeds", "spring", "checks", "lowrank", "all"],
        default="all",
    )
    ap.add_argument("--steps", type=int, default=2200, help="paper_lti long runs (default 2200)")
    ap.add_argument("--trial-steps", type=int, default=400, help="sweep trials (default 400)")
    ap.add_argument(
        "--seeds",
        type=lambda s: [int(v) for v in s.split(",")],
        default=[1, 2, 3, 4],
        help="data seeds for --part seeds and lowrank (default 1,2,3,4)",
    )
    ap.add_argument("--spring-steps", type=int, default=SPRING_STEPS)
    ap.add_argument(
        "--spring-main-only",
        action="store_true",
        help="only the Fiedler & Lucia settings (skip the variants)",
    )
    ap.add_argument("--figdir", default=os.path.join("docs", "figures"))
    ap.add_argument("--no-figures", dest="figures", action="store_false")
    args = ap.parse_args(argv)
    if args.figures:
        os.makedirs(args.figdir, exist_ok=True)
    parts = ["paper", "sweep", "seeds", "spring", "checks"] if args.part == "all" else [args.part]
    for part in parts:
        t0 = time.perf_counter()
        log(f"== part {part}")
        globals()[f"part_{part}"](args)
        log(f"== part {part} done in {time.perf_counter() - t0:.0f} s")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
