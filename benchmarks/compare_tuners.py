"""Tuner comparison on the paper's Gaussian scenario (S-DeePC paper §4.2; docs/tuners.md).

paper_lti (dt = 0.01 s), data u ~ N(0, 1e-3), output noise N(0, 1e-6), T = 600 (one data set,
``--data-seed``), DeePC T_ini = 2, N = 12, Q = 100, R = 1, ℓ1 on g and σ_y, λ_y = 1e4,
2200 closed-loop steps, reference 0, noise ``gaussian_doubling(1e-6, 6.0)`` (variance doubled
at t = 6 s = step 600). Every tuner runs in ``simulate`` with the same noise realisation per
seed (simulate seed = evaluation seed) and is scored after the fact, the same way for all, by
the paper's window objective on sliding 40-sample windows::

    J_t = | ‖u_{t-39..t}‖₂ - RMSE(y - r)_{t-39..t} |     (a = b = 1; ‖·‖₂ of the stacked
                                                        inputs, RMSE over samples and channels)

Tuners: FixedTuner(0.03) (the paper's baseline); HankeRausTuner (fit once with y_ref = [1, 0.5],
on_l1="ignore"); DeePCHuntTuner trained by deepc_casadi.experiments.training.train_hunt (the
pipeline of ``deepc-casadi compare``: Rprop on log λ_g over noisy 40-step episodes of a
perturbed copy of the plant, initial windows from the data, starts at 0.03 and at
Hanke-Raus's λ_g); SarsaTuner trained offline on the simulator —
mode "grid" (the paper's data set: λ_g held at each of the 101 grid values for
``--grid-samples`` samples) and mode "episodes" (``--sarsa-episodes`` 2200-step ε-greedy runs)
— then deployed with learning on (the paper's online stage), ε = 0.35 and, as an extra row,
greedy (ε = 0). "open loop" (u = 0, same noise) is shown for scale, it is not a tuner.

Scenarios: ``noise`` (x0 = 0, the main one) and ``offset`` (x0 = [0.02, 0]).

Run (the numbers of docs/tuners.md)::

    cd /work/main
    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python3 benchmarks/compare_tuners.py --seeds 10
    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 python3 benchmarks/compare_tuners.py --sweep --seeds 3

``--quick`` is a smoke run (2 seeds, 800 steps, small training budgets).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from deepc_casadi import DeePC, simulate  # noqa: E402
from deepc_casadi.experiments import mean_ci95, window_objective
from deepc_casadi.presets import PAPER_LTI
from plants import (  # noqa: E402
    GaussianNoise,
    collect_data,
    gaussian_doubling,
    paper_lti,
)
from tuners import FixedTuner, HankeRausTuner, SarsaTuner  # noqa: E402

DT = 0.01
T_CHANGE = 6.0
WINDOW = 40
NOISE_VAR = 1e-6
# the solver setup of docs/tuners.md: daqp, with proxqp as the second opinion (daqp's flag is
# wrong on ~1 % of the steps at λ_g >= 0.1); the defaults (proxqp first) are 4x slower here
DEEPC = dict(PAPER_LTI, solver="daqp", fallback_solver="proxqp")
SCENARIOS = {"noise": [0.0, 0.0], "offset": [0.02, 0.0]}
HR_REF = [1.0, 0.5]
TRAIN_SEED = 12345
HUNT_X0_STD = 0.01


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- metrics
def window_J(y: np.ndarray, u: np.ndarray, r: np.ndarray, n: int = WINDOW) -> np.ndarray:
    """J_t = |‖u‖₂ - M| on the window of the n samples ending at t (NaN for t < n - 1)."""
    return window_objective(y, u, r, n)


def metrics(y, u, r, status, k_change: int, Q=100.0, R=1.0) -> dict:
    J = window_J(y, u, r)
    after = slice(k_change, None)
    e = y - r
    stage = Q * np.sum(e**2, axis=1) + R * np.sum(u**2, axis=1)
    controlled = [s for s in status if s != "open-loop"]
    return dict(
        J=J,
        J_before=float(np.nanmean(J[WINDOW - 1 : k_change])),
        # windows lying entirely after the change
        J_after=float(np.nanmean(J[k_change + WINDOW - 1 :])),
        stage_after=float(np.mean(stage[after])),
        rmse_after=float(np.sqrt(np.mean(e[after] ** 2))),
        solved=(sum(s == "solved" for s in controlled) / len(controlled)) if controlled else 1.0,
        max_y=float(np.abs(y).max()),
        drifted=bool(np.abs(y).max() > 0.1),
    )


def ci95(x) -> tuple[float, float]:
    return mean_ci95(x)


# ----------------------------------------------------------------------------- runs
def open_loop(plant, x0, steps: int, seed: int):
    """u = 0 with the noise simulate would draw for the same seed (first draw of the stream)."""
    rng = np.random.default_rng(seed)
    v = gaussian_doubling(NOISE_VAR, T_CHANGE).sample(steps, plant.ny, plant.dt, rng)
    A, B, C, D = plant.matrices
    x = np.asarray(x0, float)
    y = np.zeros((steps, plant.ny))
    for t in range(steps):
        y[t] = C @ x
        x = A @ x
    return y + v, np.zeros((steps, plant.nu))


def train_hunt(plant, ctrl, epochs: int) -> tuple[FixedTuner, dict]:
    """DeePC-Hunt through the experiments' pipeline (the one ``deepc-casadi compare`` uses):
    noisy episodes, initial windows from the data, starts at the controller's λ_g and
    Hanke-Raus's (deepc_casadi/experiments/training.py)."""
    from deepc_casadi.experiments import get_scenario
    from deepc_casadi.experiments.registry import TrainContext
    from deepc_casadi.experiments.training import hunt_surrogate
    from deepc_casadi.experiments.training import train_hunt as pipeline

    t0 = time.perf_counter()
    ctx = TrainContext(get_scenario("gaussian"), ctrl, plant, epochs, 12345, "")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = pipeline(ctx)
    t_fit = time.perf_counter() - t0
    info = dict(
        fit_time=t_fit,
        lambdas=np.array(out["epochs"]),
        cost=np.array(out["costs"]),
        # the pipeline compares its starts on common evaluation episodes instead
        val=np.full(len(out["costs"]), np.nan),
        eig=np.abs(np.linalg.eigvals(hunt_surrogate(plant).matrices[0])),
        failures=out["attempts"] - 1,
        seed=12345,
        starts=out["starts"],
    )
    return FixedTuner(out["lambda_g"]), info


def train_sarsa(plant, ctrl, mode: str, budget: int, seed: int, path: str) -> dict:
    tuner = SarsaTuner(seed=seed)
    noise = gaussian_doubling(NOISE_VAR, T_CHANGE)
    t0 = time.perf_counter()
    if mode == "grid":
        tr = tuner.train(
            plant,
            ctrl,
            mode="grid",
            samples_per_action=budget,
            noise=noise,
            x0=[0.0, 0.0],
            seed=seed,
            progress=False,
        )
    else:
        tr = tuner.train(
            plant,
            ctrl,
            mode="episodes",
            episodes=budget,
            steps=2200,
            noise=noise,
            x0=[0.0, 0.0],
            seed=seed,
            progress=False,
        )
    tr = dict(tr)
    tr["time"] = time.perf_counter() - t0
    tuner.save(path)
    tried = tuner.visits > 0
    visited = tried.any(axis=2)
    # rewards are <= 0, so a tried pair has Q < 0 while an untried one keeps Q = 0: in a state
    # where any action is untried the greedy choice is a random untried action
    n_tried = tried.sum(axis=2)[visited]
    q_tried = np.where(tried, tuner.q, -np.inf)
    tr["greedy_tried_lambdas"] = tuner.actions[np.argmax(q_tried, axis=2)][visited]
    tr["n_visited"] = int(visited.sum())
    tr["tried_per_state"] = n_tried
    tr["share_states_untried"] = float(np.mean(n_tried < tuner.actions.size))
    tr["actions"] = tuner.actions
    tr["visits"] = tuner.visits.copy()
    return tr


class RandomTuner:
    """λ_g drawn uniformly from the S-DeePC grid at every step (a control for S-DeePC)."""

    def __init__(self, actions, seed: int) -> None:
        self.actions, self.seed = np.asarray(actions, float), seed

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def propose(self, t, history) -> float:
        return float(self.actions[self.rng.integers(self.actions.size)])

    def observe(self, t, history) -> None:
        pass


def sarsa_deployed(path: str, seed: int, explore: bool) -> SarsaTuner:
    t = SarsaTuner.load(path, seed=seed)
    t.explore, t.learn = explore, True
    return t


# ----------------------------------------------------------------------------- figures
COLORS = {
    "fixed λ_g = 0.03": "k",
    "Hanke-Raus": "tab:blue",
    "DeePC-Hunt": "tab:green",
    "S-DeePC grid, ε=0.35": "tab:red",
    "S-DeePC grid, greedy": "tab:orange",
    "S-DeePC episodes, ε=0.35": "tab:purple",
    "random λ_g (uniform grid)": "tab:brown",
    "open loop (u = 0)": "0.6",
}


def fig_J(runs, names, scenarios, steps, figdir):
    t = np.arange(steps) * DT
    fig, ax = plt.subplots(1, len(scenarios), figsize=(6.2 * len(scenarios), 4.2), squeeze=False)
    for a, scen in zip(ax[0], scenarios, strict=True):
        for nm in names:
            Js = np.array([m["J"] for m in runs[scen][nm]])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # the first 39 steps are NaN
                Jm = np.nanmean(Js, axis=0)
            a.semilogy(t, Jm, color=COLORS[nm], lw=1.0, label=nm)
        a.axvline(T_CHANGE, color="0.3", ls="--", lw=0.8)
        a.text(T_CHANGE, a.get_ylim()[1], " variance ×2", va="top", fontsize=8)
        a.set_title(f"{scen}: x0 = {SCENARIOS[scen]}, mean over {len(runs[scen][names[0]])} seeds")
        a.set_xlabel("t [s]")
        a.set_ylabel("J = |‖u‖₂ − M| (40-sample window)")
        a.grid(alpha=0.3, which="both")
    ax[0, 0].legend(fontsize=7)
    fig.tight_layout()
    p = os.path.join(figdir, "tuners_J.png")
    fig.savefig(p, dpi=110)
    plt.close(fig)
    log(f"wrote {p}")


def fig_lambda(runs, lams, names, steps, figdir, scen="noise"):
    t = np.arange(steps) * DT
    fig, ax = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    for nm in names:
        if nm.startswith(("open", "random")):
            continue
        lam = lams[scen][nm][0]
        if nm.startswith("S-DeePC"):
            ax[0].plot(t, lam, ".", ms=1.2, color=COLORS[nm], label=nm, alpha=0.6)
        else:
            ax[0].plot(t, lam, color=COLORS[nm], lw=1.5, label=nm)
    ax[0].set_yscale("log")
    ax[0].set_ylabel("λ_g (seed 0)")
    ax[0].axvline(T_CHANGE, color="0.3", ls="--", lw=0.8)
    ax[0].legend(fontsize=7, markerscale=8, ncol=2)
    ax[0].grid(alpha=0.3, which="both")
    ax[0].set_title(f"{scen} scenario, seed 0: λ_g per step (S-DeePC: one decision per step)")
    for nm in names:
        y = runs[scen][nm][0]["y1"]
        ax[1].plot(t, y, color=COLORS[nm], lw=0.9, label=nm)
    ax[1].axvline(T_CHANGE, color="0.3", ls="--", lw=0.8)
    ax[1].set_ylabel("measured y1 (seed 0)")
    ax[1].set_xlabel("t [s]")
    ax[1].set_yscale("symlog", linthresh=1e-2)
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    p = os.path.join(figdir, "tuners_lambda.png")
    fig.savefig(p, dpi=110)
    plt.close(fig)
    log(f"wrote {p}")


def fig_training(sarsa_logs, hunt_info, figdir):
    fig, ax = plt.subplots(1, 3, figsize=(15, 4))
    g = sarsa_logs.get("grid")
    if g is not None:
        ax[0].plot(g["actions"], -g["mean_reward"], "o-", ms=3, color="tab:red")
        ax[0].axvline(0.03, color="k", ls=":", lw=0.8)
        ax[0].set_xlabel("λ_g held during the run")
        ax[0].set_ylabel("mean window J = −reward")
        ax[0].set_yscale("log")
        ax[0].set_title(f"S-DeePC grid training: {g['runs']} runs × {g['samples']} samples")
        ax[0].grid(alpha=0.3, which="both")
    e = sarsa_logs.get("episodes")
    if e is not None:
        ax[1].plot(np.arange(1, e["runs"] + 1), -e["mean_reward"], "o-", color="tab:purple")
        ax[1].set_xlabel("episode (1 = uniformly random λ_g, range pass)")
        ax[1].set_ylabel("mean window J = −reward")
        ax[1].set_yscale("log")
        ax[1].set_title(f"S-DeePC episodes training: {e['runs']} × 2200 steps")
        ax[1].grid(alpha=0.3, which="both")
    h = hunt_info
    k = np.arange(len(h["cost"]))
    ax[2].semilogy(k, h["cost"], "o-", color="tab:green", label="training episode cost (random x0)")
    ax[2].semilogy(k, h["val"], "s--", color="tab:olive", label="validation cost (8 fixed x0)")
    ax[2].set_xlabel("epoch")
    ax[2].set_ylabel("Σ stage cost over 40 steps")
    a2 = ax[2].twinx()
    a2.semilogy(k, h["lambdas"], "k.-", lw=0.8, label="λ_g")
    a2.set_ylabel("λ_g")
    ax[2].set_title("DeePC-Hunt (surrogate, noisy episodes, windows from the data)")
    ax[2].legend(fontsize=7, loc="upper right")
    ax[2].grid(alpha=0.3, which="both")
    fig.tight_layout()
    p = os.path.join(figdir, "tuners_training.png")
    fig.savefig(p, dpi=110)
    plt.close(fig)
    log(f"wrote {p}")


# ----------------------------------------------------------------------------- λ_g sweep
SWEEP_LAMBDAS = [
    1e-5,
    1e-4,
    1e-3,
    0.003,
    0.006,
    0.012,
    0.018,
    0.024,
    0.03,
    0.045,
    0.06,
    0.1,
    0.1443,
    0.3,
    0.606,
]


def run_sweep(args, plant, ctrl, k_change: int) -> None:
    """Fixed λ_g over a grid (noise scenario, x0 = 0): where does the drift start?"""
    rows = []
    for lam in SWEEP_LAMBDAS:
        ms = []
        for s in range(args.seeds):
            res = simulate(
                plant,
                ctrl,
                FixedTuner(lam),
                steps=args.steps,
                reference=0.0,
                noise=gaussian_doubling(NOISE_VAR, T_CHANGE),
                x0=SCENARIOS["noise"],
                seed=s,
            )
            ms.append(metrics(res.y, res.u, res.r, res.status, k_change))
        rows.append((lam, ms))
        log(f"sweep λ_g = {lam:g}: J after {np.mean([m['J_after'] for m in ms]):.3g}")
    print(
        f"\n## fixed-λ_g sweep, scenario `noise` (x0 = 0), {args.steps} steps, data seed "
        f"{args.data_seed}, seeds 0..{args.seeds - 1} (mean ± 95 % t-interval)\n"
    )
    print(
        "| λ_g | J after change | J before change | stage cost after | RMSE y after "
        "| solved | runs drifted |"
    )
    print("|---|---|---|---|---|---|---|")
    for lam, ms in rows:
        cells = []
        for key in ("J_after", "J_before", "stage_after", "rmse_after"):
            mu, h = ci95([m[key] for m in ms])
            cells.append(f"{mu:.3g} ± {h:.2g}")
        solved = 100 * np.mean([m["solved"] for m in ms])
        drift = sum(m["drifted"] for m in ms)
        print(f"| {lam:g} | " + " | ".join(cells) + f" | {solved:.2f} % | {drift}/{len(ms)} |")
    if not args.no_figures:
        os.makedirs(args.figdir, exist_ok=True)
        fig, ax = plt.subplots(figsize=(7, 4.2))
        lam = np.array([r[0] for r in rows])
        for key, lab, c in (
            ("J_after", "after the change", "tab:red"),
            ("J_before", "before the change", "tab:blue"),
        ):
            v = np.array([[m[key] for m in r[1]] for r in rows])
            ax.loglog(lam, v.mean(axis=1), "o-", color=c, label=f"mean J {lab}")
            ax.loglog(np.repeat(lam, v.shape[1]), v.ravel(), ".", color=c, alpha=0.35, ms=4)
        ax.axvline(0.03, color="k", ls=":", lw=0.8)
        ax.axvspan(0.006, 0.606, color="0.9", zorder=-1, label="S-DeePC action grid")
        ax.set_xlabel("fixed λ_g")
        ax.set_ylabel("J = |‖u‖₂ − M| (40-sample windows)")
        ax.set_title(f"fixed λ_g, x0 = 0, {args.seeds} seeds (dots: single runs)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = os.path.join(args.figdir, "tuners_sweep.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        log(f"wrote {p}")


# ----------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="evaluation noise seeds 0..K-1")
    ap.add_argument("--steps", type=int, default=2200, help="closed-loop steps per run")
    ap.add_argument("--quick", action="store_true", help="smoke run: 2 seeds, 800 steps")
    ap.add_argument("--data-seed", type=int, default=1, help="seed of the one data set")
    ap.add_argument("--scenarios", default="noise,offset", help="comma list of noise,offset")
    ap.add_argument("--grid-samples", type=int, default=1000, help="S-DeePC grid: per λ_g")
    ap.add_argument("--sarsa-episodes", type=int, default=10, help="S-DeePC episodes mode")
    ap.add_argument("--hunt-epochs", type=int, default=20)
    ap.add_argument(
        "--figdir",
        default=None,
        help="PNG folder (default docs/figures; a temporary one with --quick)",
    )
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--sweep", action="store_true", help="only a fixed-λ_g sweep (x0 = 0) instead")
    args = ap.parse_args()
    if args.quick:
        args.seeds, args.steps = min(args.seeds, 2), min(args.steps, 800)
        args.grid_samples, args.sarsa_episodes, args.hunt_epochs = 100, 2, 4
    if args.figdir is None:
        # a smoke run must not overwrite the documented figures
        args.figdir = (
            tempfile.mkdtemp(prefix="compare_tuners_")
            if args.quick
            else os.path.join("docs", "figures")
        )
    scenarios = [s for s in args.scenarios.split(",") if s]
    k_change = int(round(T_CHANGE / DT))
    t_all = time.perf_counter()

    plant = paper_lti()
    u_d, y_d = collect_data(
        plant, T=600, variance=1e-3, noise=GaussianNoise(NOISE_VAR), seed=args.data_seed
    )
    ctrl = DeePC(u_d, y_d, **DEEPC)
    if args.sweep:
        run_sweep(args, plant, ctrl, k_change)
        log(f"total wall time {time.perf_counter() - t_all:.0f} s")
        return

    # ---------------------------------------------------------------- offline stages
    timing = {}
    t0 = time.perf_counter()
    hr = HankeRausTuner(on_l1="ignore")
    lam_hr = hr.fit(ctrl, y_ref=HR_REF)
    timing["Hanke-Raus fit"] = time.perf_counter() - t0
    log(f"Hanke-Raus: λ_g = {lam_hr:.4g} ({timing['Hanke-Raus fit'] * 1e3:.1f} ms)")

    hunt, hunt_info = train_hunt(plant, ctrl, args.hunt_epochs)
    timing["DeePC-Hunt fit"] = hunt_info["fit_time"]
    log(
        f"DeePC-Hunt: λ_g = {hunt.lambda_g:.4g} after {args.hunt_epochs} epochs "
        f"({hunt_info['fit_time']:.1f} s); surrogate |eig A| = {hunt_info['eig'].round(4)}"
    )

    tmp = tempfile.mkdtemp(prefix="compare_tuners_")
    paths, sarsa_logs = {}, {}
    for mode, budget in (("grid", args.grid_samples), ("episodes", args.sarsa_episodes)):
        paths[mode] = os.path.join(tmp, f"sarsa_{mode}.npz")
        log(f"S-DeePC training, mode {mode!r}, budget {budget} ...")
        tr = train_sarsa(plant, ctrl, mode, budget, TRAIN_SEED, paths[mode])
        tr["samples"] = budget
        sarsa_logs[mode] = tr
        timing[f"S-DeePC train ({mode})"] = tr["time"]
        log(
            f"  {tr['runs']} runs, {tr['decisions']} decisions, {tr['time']:.1f} s; ranges "
            f"U_max = {tr['ranges'][0]:.3g}, M_max = {tr['ranges'][1]:.3g}; visited states "
            f"{tr['n_visited']} ({100 * tr['visited_states']:.2f} %)"
        )

    # ---------------------------------------------------------------- evaluation
    makers = {
        "fixed λ_g = 0.03": lambda s: FixedTuner(0.03),
        "Hanke-Raus": lambda s: hr,
        "DeePC-Hunt": lambda s: hunt,
        "S-DeePC grid, ε=0.35": lambda s: sarsa_deployed(paths["grid"], s, True),
        "S-DeePC grid, greedy": lambda s: sarsa_deployed(paths["grid"], s, False),
        "S-DeePC episodes, ε=0.35": lambda s: sarsa_deployed(paths["episodes"], s, True),
        "random λ_g (uniform grid)": lambda s: RandomTuner(sarsa_logs["grid"]["actions"], s),
    }
    sarsa_untried = {}
    names = [*makers, "open loop (u = 0)"]
    runs = {sc: {nm: [] for nm in names} for sc in scenarios}
    lams = {sc: {nm: [] for nm in names} for sc in scenarios}
    run_time = {nm: [] for nm in makers}
    for scen in scenarios:
        x0 = SCENARIOS[scen]
        for s in range(args.seeds):
            for nm, make in makers.items():
                tuner = make(s)
                t0 = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    res = simulate(
                        plant,
                        ctrl,
                        tuner,
                        steps=args.steps,
                        reference=0.0,
                        noise=gaussian_doubling(NOISE_VAR, T_CHANGE),
                        x0=x0,
                        seed=s,
                    )
                run_time[nm].append(time.perf_counter() - t0)
                m = metrics(res.y, res.u, res.r, res.status, k_change)
                m["y1"] = res.y[:, 0]
                if nm.startswith("S-DeePC"):
                    mode = "grid" if "grid" in nm else "episodes"
                    v0 = sarsa_logs[mode]["visits"]
                    st, ac = tuner.state_history, tuner.action_history
                    m["untried"] = float(np.mean(v0[st[:, 0], st[:, 1], ac] == 0))
                    sarsa_untried.setdefault((scen, nm), []).append(m["untried"])
                runs[scen][nm].append(m)
                lams[scen][nm].append(res.lambda_g)
            y, u = open_loop(plant, x0, args.steps, s)
            m = metrics(y, u, np.zeros_like(y), ["open-loop"] * args.steps, k_change)
            m["y1"] = y[:, 0]
            runs[scen]["open loop (u = 0)"].append(m)
            log(
                f"{scen} seed {s}: "
                + ", ".join(
                    f"{nm.split(',')[0][:14]} {runs[scen][nm][-1]['J_after']:.3g}" for nm in names
                )
            )

    # ---------------------------------------------------------------- report
    print(
        f"\n## paper_lti, Gaussian scenario: {args.steps} steps, data seed {args.data_seed}, "
        f"evaluation seeds 0..{args.seeds - 1} (mean ± 95 % t-interval over seeds)\n"
    )
    for scen in scenarios:
        print(f"\n### scenario `{scen}`: x0 = {SCENARIOS[scen]}, reference 0\n")
        print(
            "| tuner | mean λ_g | J after change | J before change | stage cost after "
            "| RMSE y after | solved | runs drifted (max\\|y\\| > 0.1) |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for nm in names:
            rs = runs[scen][nm]
            cells = []
            for key, f in (
                ("J_after", ".3g"),
                ("J_before", ".3g"),
                ("stage_after", ".3g"),
                ("rmse_after", ".3g"),
            ):
                mu, h = ci95([r[key] for r in rs])
                cells.append(f"{mu:{f}} ± {h:.2g}")
            if nm.startswith("open"):
                lam_txt, solved = "—", "—"
            else:
                lam_txt = f"{np.nanmean(np.concatenate(lams[scen][nm])):.3g}"
                solved = f"{100 * np.mean([r['solved'] for r in rs]):.2f} %"
            drift = f"{sum(r['drifted'] for r in rs)}/{len(rs)}"
            print(f"| {nm} | {lam_txt} | " + " | ".join(cells) + f" | {solved} | {drift} |")
        # paired comparison with the fixed baseline (same noise per seed)
        base = np.array([r["J_after"] for r in runs[scen]["fixed λ_g = 0.03"]])
        print("\nPaired difference of J after the change vs fixed λ_g = 0.03 (negative = better):")
        for nm in names[1:]:
            d = np.array([r["J_after"] for r in runs[scen][nm]]) - base
            mu, h = ci95(d)
            wins = int(np.sum(d < 0))
            print(f"- {nm}: {mu:+.3g} ± {h:.2g} (better on {wins}/{d.size} seeds)")
        hrJ = np.array([r["J_after"] for r in runs[scen]["Hanke-Raus"]])
        print("\nPaired difference of J after the change vs Hanke-Raus (negative = better):")
        for nm in names:
            if nm in ("Hanke-Raus",) or nm.startswith("open"):
                continue
            d = np.array([r["J_after"] for r in runs[scen][nm]]) - hrJ
            mu, h = ci95(d)
            print(f"- {nm}: {mu:+.3g} ± {h:.2g} (better on {int(np.sum(d < 0))}/{d.size} seeds)")

    print("\n### offline stages and run times\n")
    for k, v in timing.items():
        print(f"- {k}: {v:.2f} s")
    print(f"- Hanke-Raus λ_g = {lam_hr:.4g} (y_ref = {HR_REF}, on_l1='ignore')")
    print(
        f"- DeePC-Hunt λ_g = {hunt.lambda_g:.4g}; per-epoch λ_g = "
        + ", ".join(f"{v:.3g}" for v in hunt_info["lambdas"])
    )
    print("  training cost = " + ", ".join(f"{v:.3g}" for v in hunt_info["cost"]))
    print("  validation cost = " + ", ".join(f"{v:.3g}" for v in hunt_info["val"]))
    print(f"  x0-sampler seed used: {hunt_info['seed']}; aborted fits: {hunt_info['failures']}")
    for mode, tr in sarsa_logs.items():
        gl = tr["greedy_tried_lambdas"]
        nt = tr["tried_per_state"]
        print(
            f"- S-DeePC {mode}: {tr['runs']} runs, {tr['decisions']} decisions, ranges "
            f"(U_max, M_max) = ({tr['ranges'][0]:.3g}, {tr['ranges'][1]:.3g}), visited "
            f"{tr['n_visited']} of {101 * 101} states; actions tried per visited state: median "
            f"{np.median(nt):.0f} of 101 (states with an untried action: "
            f"{100 * tr['share_states_untried']:.1f} %); best tried λ_g per visited state: "
            f"median {np.median(gl):.3g}, share <= 0.03 = {np.mean(gl <= 0.03):.2f}"
        )
        if mode == "grid":
            mr = -tr["mean_reward"]
            order = np.argsort(mr)[:5]
            print(
                "  mean window J per held λ_g (training runs), best five: "
                + ", ".join(f"λ={tr['actions'][i]:.3g}: {mr[i]:.3g}" for i in order)
                + f"; λ=0.03: {mr[4]:.3g}"
            )
        else:
            print(
                "  mean window J per episode: " + ", ".join(f"{-v:.3g}" for v in tr["mean_reward"])
            )
    for (scen, nm), v in sarsa_untried.items():
        lam_all = np.concatenate(lams[scen][nm])
        print(
            f"- {scen} / {nm}: {100 * np.mean(v):.1f} % of the decisions took a (state, action) "
            f"pair never tried in training; mean λ_g {np.nanmean(lam_all):.3g} (uniform grid "
            f"mean {np.mean(sarsa_logs['grid']['actions']):.3g}), share λ_g <= 0.03: "
            f"{np.nanmean(lam_all[np.isfinite(lam_all)] <= 0.03):.3f}"
        )
    for nm, ts in run_time.items():
        print(f"- {nm}: {np.mean(ts):.2f} s per {args.steps}-step run")
    print(f"- total wall time {time.perf_counter() - t_all:.0f} s")

    if not args.no_figures:
        os.makedirs(args.figdir, exist_ok=True)
        fig_J(runs, names, scenarios, args.steps, args.figdir)
        fig_lambda(runs, lams, names, args.steps, args.figdir, scen=scenarios[0])
        fig_training(sarsa_logs, hunt_info, args.figdir)


if __name__ == "__main__":
    main()
