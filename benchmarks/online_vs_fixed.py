"""Online against fixed data on a plant-parameter change (issue 26's demonstration).

The S-DeePC paper's 2x2 plant (plants.changes.paper_lti_change) changes at ``--change``
(``--change-kind B``: B's gain times ``--gain``; ``A``: the unstable A of its docstring).
Both controllers are built on the same ``--T`` samples of the nominal plant (u ~ N(0, 1e-3),
output noise N(0, 1e-6)) with RECOMMENDED_LTI; the online one runs with
``OnlineData(every=--every, probe=--probe)``, the fixed one with the same probing signal and
no updates (so the two differ only in the data). The closed loop tracks ``--ref`` from rest,
output noise N(0, 1e-6). Per seed (data and noise): the RMS tracking error before the change
(the ``--T``.. change window) and over the last ``--tail`` steps, the number of updates made
and refused. A controller "regulates" when its tail RMS is below ``--ok``.

With ``--plot FILE`` it also draws FILE (PNG): one seed's outputs (``--plot-seed``) of both
controllers against the step (the change and the online data's updates marked) and each
seed's RMS over the last steps, fixed against online (docs/closed_loop.md §8).

Run:  python benchmarks/online_vs_fixed.py [--seeds 5] [--steps 1200] [--change 400]
      [--plot docs/figures/online_vs_fixed_B.png]
"""

from __future__ import annotations

import argparse

import numpy as np

from deepc_casadi import DeePC, OnlineData, simulate
from deepc_casadi.presets import RECOMMENDED_LTI
from plants import GaussianNoise, collect_data
from plants.changes import paper_lti_change

UNSTABLE_A = [[0.49, 4.0], [-0.066, 1.51]]


def run(seed: int, args, online: bool) -> dict:
    if args.change_kind == "A":
        plant = paper_lti_change(A=UNSTABLE_A, change_step=args.change)
    else:
        plant = paper_lti_change(B_gain=args.gain, change_step=args.change)
    u, y = collect_data(plant.nominal, T=args.T, noise=GaussianNoise(1e-6), seed=seed)
    ctrl = DeePC(u, y, **RECOMMENDED_LTI)
    every = args.every if online else 10**9
    res = simulate(
        plant,
        ctrl,
        steps=args.steps,
        reference=args.ref,
        noise=GaussianNoise(1e-6),
        seed=100 + seed,
        x0=plant.state(args.x0),
        data=OnlineData(every=every, probe=args.probe, seed=200 + seed),
    )
    e = res.y - res.r
    before = e[args.T : args.change]
    tail = e[-args.tail :]
    ups = res.data_updates
    return dict(
        before=float(np.sqrt(np.mean(before**2))),
        tail=float(np.sqrt(np.mean(tail**2))),
        updates=sum(x.updated for x in ups),
        refused=sum(not x.updated for x in ups),
        failed=res.n_failed,
        y=res.y_true,
        r=res.r,
        update_steps=[x.step for x in ups if x.updated],
    )


def plot(path: str, args, first: dict, rms: dict) -> None:
    """The figure of ``--plot``: one seed's outputs, and the tail RMS per seed."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 6.5), layout="constrained")
    axes = fig.subplots(3, 1, height_ratios=(1, 1, 0.9))
    steps = np.arange(args.steps)
    for k, ax in enumerate(axes[:2]):
        for label in ("fixed", "online"):
            color = "tab:red" if label == "fixed" else "tab:blue"
            ax.plot(steps, first[label]["y"][:, k], color=color, lw=1, label=f"{label} data")
        ax.plot(steps, first["fixed"]["r"][:, k], "k:", lw=1, label="reference")
        ax.axvline(args.change, color="k", lw=1.5, label=f"plant change (step {args.change})")
        for t in first["online"]["update_steps"]:
            ax.axvline(t, color="tab:blue", lw=0.3, alpha=0.3)
        # linear near the regulated level, logarithmic where a run diverges
        lin = max(np.abs(args.x0).max(), 1e-2)
        if max(np.abs(first[lab]["y"][:, k]).max() for lab in ("fixed", "online")) > 20 * lin:
            ax.set_yscale("symlog", linthresh=lin)
        ax.set_ylabel(f"y{k + 1} (noise-free)")
    axes[0].legend(loc="upper left", fontsize=8, ncols=4)
    what = "A → unstable A" if args.change_kind == "A" else f"B × {args.gain:g}"
    axes[0].set_title(
        f"paper_lti, {what} at step {args.change}, seed {args.plot_seed} (thin blue lines: "
        f"updates, every {args.every} steps)",
        fontsize=10,
    )
    axes[1].set_xlabel("step")
    seeds = np.arange(len(rms["fixed"]))
    for off, label, color in ((-0.2, "fixed", "tab:red"), (0.2, "online", "tab:blue")):
        axes[2].bar(seeds + off, rms[label], 0.4, color=color, label=f"{label} data")
    axes[2].axhline(args.ok, color="k", ls="--", lw=1, label=f"regulates: < {args.ok:g}")
    axes[2].set_yscale("log")
    axes[2].set_xticks(seeds, [f"seed {s}" for s in seeds])
    axes[2].set_ylabel(f"RMS of y − r, last {args.tail}")
    axes[2].legend(fontsize=8, loc="upper center", ncols=3)
    fig.savefig(path, dpi=110)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--T", type=int, default=200)
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--change", type=int, default=400)
    ap.add_argument("--change-kind", choices=("A", "B"), default="B")
    ap.add_argument("--gain", type=float, default=0.5)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--probe", type=float, default=0.01)
    ap.add_argument("--ref", type=float, nargs=2, default=[0.05, -0.02])
    ap.add_argument("--x0", type=float, nargs=2, default=[0.0, 0.0])
    ap.add_argument("--tail", type=int, default=200)
    ap.add_argument("--ok", type=float, default=5e-3)
    ap.add_argument("--plot", help="also draw this PNG (docs/closed_loop.md §8)")
    ap.add_argument("--plot-seed", type=int, default=0, help="the seed whose outputs are drawn")
    args = ap.parse_args(argv)
    print(f"change {args.change_kind} at step {args.change}; {vars(args)}")
    print("| seed | data | RMS before | RMS last steps | regulates | updates | refused | failed |")
    print("|---|---|---|---|---|---|---|---|")
    count = {"fixed": 0, "online": 0}
    rms: dict[str, list] = {"fixed": [], "online": []}
    first: dict[str, dict] = {}
    for seed in range(args.seeds):
        for label, online in (("fixed", False), ("online", True)):
            r = run(seed, args, online)
            ok = r["tail"] < args.ok
            count[label] += ok
            rms[label].append(r["tail"])
            if seed == args.plot_seed:
                first[label] = r
            print(
                f"| {seed} | {label} | {r['before']:.2e} | {r['tail']:.2e} | {ok} | "
                f"{r['updates']} | {r['refused']} | {r['failed']} |",
                flush=True,
            )
    print(
        f"regulating after the change: fixed {count['fixed']}/{args.seeds}, "
        f"online {count['online']}/{args.seeds}"
    )
    if args.plot:
        plot(args.plot, args, first, rms)
        print(f"figure written to {args.plot}")


if __name__ == "__main__":
    main()
