"""Command line ``deepc-casadi``: the paper's evaluation and the C export.

Subcommands: ``compare`` (the tuners on one of the paper's scenarios), ``sweep`` (‖u‖ and M
against λ_g), ``sensitivity`` (S-DeePC hyperparameters), ``train`` (S-DeePC offline training),
``demo`` (a short closed loop on the paper's 2×2 system) and ``export`` (a controller as
standalone C). With :mod:`deepc_casadi.experiments` this module is the one place that wires
``deepc_casadi``, ``plants`` and ``tuners`` together.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import __version__

if TYPE_CHECKING:
    from .experiments import RunOptions

__all__ = ["main", "run_demo", "run_export"]


def _table(rows: list[dict], cols: list[tuple[str, str]]) -> str:
    head = [h for _, h in cols]
    body = [[r[k] if isinstance(r[k], str) else f"{r[k]:.4g}" for k, _ in cols] for r in rows]
    w = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    line = "  ".join(h.ljust(w[i]) for i, h in enumerate(head))
    sep = "  ".join("-" * x for x in w)
    return "\n".join(
        [line, sep, *("  ".join(c.ljust(w[i]) for i, c in enumerate(b)) for b in body)]
    )


def _check_seed(seed: object, flag: str = "--seed") -> None:
    # numpy's own message ("expected non-negative integer") names neither option nor value
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"{flag} must be a non-negative integer, got {seed!r}")


def run_demo(
    steps: int = 600,
    out: str | os.PathLike = "deepc_demo",
    solver: str = "proxqp",
    seed: int = 0,
    quiet: bool = False,
) -> list[dict]:
    """Closed loop on ``paper_lti()``: open loop, the paper's settings and the settings that
    work (``docs/closed_loop.md``); prints a table, writes ``demo.png``.

    Scenario: data u ~ N(0, 1e-3), output noise N(0, 1e-6), T = 600; the plant starts at
    x0 = [0.05, 0] and is regulated to 0 under the same noise (dt = 0.01 s).

    Parameters
    ----------
    steps : int
        Closed-loop samples per controller (default 600).
    out : str or PathLike
        Folder of the plot (created if missing; default ``"deepc_demo"``).
    solver : str
        QP solver of the two DeePC controllers (default ``"proxqp"``).
    seed : int
        Seed of the data set; the closed-loop noise uses ``seed + 1``.
    quiet : bool
        Print nothing (no table, no progress bar).

    Returns
    -------
    list of dict
        One row per controller: ``"controller"`` (label), ``"rmse_y"``, ``"max_abs_y"``,
        ``"norm_u"`` (2-norm of the whole input sequence), ``"solve_ms"`` (median solve time
        in ms; NaN for the open loop) and ``"failed"`` (steps not solved).

    Raises
    ------
    ValueError
        For a negative ``seed``, an unknown ``solver`` or an ``out`` that cannot be used as
        a folder (e.g. an existing file), all checked before the folder is created and the
        closed loops run.
    """
    _check_seed(seed)
    from .validation import check_solver_name

    check_solver_name(solver, "--solver")
    # before the closed loops run: a file named like the folder fails here, not at the end
    from .experiments.output import check_out_dir, save_figure

    out = check_out_dir(out)
    import matplotlib

    matplotlib.use("Agg")

    from plants import GaussianNoise, collect_data, paper_lti

    from .presets import PAPER_LTI, RECOMMENDED_LTI

    plant = paper_lti()
    noise = GaussianNoise(1e-6)
    u_d, y_d = collect_data(plant, T=600, variance=1e-3, noise=noise, seed=seed)
    configs = {
        "open loop (u = 0)": None,
        "DeePC, paper settings (N=12, l1, lambda_g=0.03)": PAPER_LTI,
        # docs/closed_loop.md: the consistent (SPC-like) predictor regulates this plant
        "DeePC, projection lambda_g=1e6, R=10": RECOMMENDED_LTI,
    }
    rows, results = [], {}
    for name, kw in configs.items():
        progress = not quiet and sys.stderr.isatty()
        res, solve_ms, failed = _demo_run(plant, noise, u_d, y_d, kw, steps, solver, seed, progress)
        results[name] = res
        rows.append(
            {
                "controller": name,
                "rmse_y": float(np.sqrt(np.mean(res["y"] ** 2))),
                "max_abs_y": float(np.abs(res["y"]).max()),
                "norm_u": float(np.linalg.norm(res["u"])),
                "solve_ms": solve_ms,
                "failed": failed,
            }
        )
    png = save_figure(_demo_figure(results), out / "demo.png")
    if not quiet:
        print(
            _table(
                rows,
                [
                    ("controller", "controller"),
                    ("rmse_y", "RMSE y"),
                    ("max_abs_y", "max |y|"),
                    ("norm_u", "||u||2"),
                    ("solve_ms", "median solve [ms]"),
                    ("failed", "failed steps"),
                ],
            )
        )
        print(f"\nplot written to {png}")
    return rows


def _demo_run(plant, noise, u_d, y_d, kw, steps, solver, seed, progress):
    """One closed loop of the demo from x0 = [0.05, 0]: ``(signals, median solve ms, failed
    steps)``; ``kw`` None is the open loop (u = 0)."""
    from .controller import DeePC
    from .simulate import simulate

    x0 = np.array([0.05, 0.0])
    if kw is None:
        x = np.zeros((steps + 1, 2))
        x[0] = x0
        A = plant.matrices[0]
        for t in range(steps):
            x[t + 1] = A @ x[t]
        v = noise.sample(steps, 2, plant.dt, np.random.default_rng(seed + 1))
        y = x[:-1] + v
        res = {"y": y, "u": np.zeros((steps, 2)), "time": np.arange(steps) * plant.dt}
        return res, float("nan"), 0
    ctrl = DeePC(u_d, y_d, solver=solver, **kw)
    sim = simulate(
        plant,
        ctrl,
        steps=steps,
        reference=[0.0, 0.0],
        noise=noise,
        x0=x0,
        seed=seed + 1,
        progress=progress,
    )
    res = {"y": sim.y, "u": sim.u, "time": sim.time}
    return res, float(np.nanmedian(sim.solve_time) * 1e3), sim.n_failed


def _demo_figure(results: dict):
    """The demo's figure: y1, y2 and u2 of each closed loop."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for name, res in results.items():
        axes[0].plot(res["time"], res["y"][:, 0], label=name)
        axes[1].plot(res["time"], res["y"][:, 1], label=name)
        axes[2].plot(res["time"], res["u"][:, 1], label=name)
    for ax, lab in zip(axes, ["y1", "y2", "u2"], strict=True):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(fontsize=8)
    fig.suptitle("paper_lti: x0 = [0.05, 0], reference 0, output noise N(0, 1e-6)")
    fig.tight_layout()
    return fig


def _read_data_csv(path: str, inputs: int) -> np.ndarray:
    """The ``--data`` CSV as a float array; errors name the file and the line as an editor
    numbers it (1-based, header and blank lines counted)."""
    import csv

    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            lines = list(enumerate(csv.reader(f), start=1))
    except OSError as exc:
        raise OSError(f"cannot read --data {path}: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"--data {path}: not a text CSV file ({exc})") from None
    rows: list[tuple[int, list[str]]] = []
    for lineno, cells in lines:
        # '#' starts a comment, as for numpy.loadtxt (np.savetxt's default header is one)
        for k, c in enumerate(cells):
            if "#" in c:
                head = c.split("#", 1)[0]
                cells = cells[:k] + ([head] if head.strip() else [])
                break
        cells = [c.strip() for c in cells]
        if any(cells):
            rows.append((lineno, cells))
    if rows and all(not _is_number(c) for c in rows[0][1]):
        header, rows = rows[0], rows[1:]
    else:
        header = None
    if not rows:
        raise ValueError(f"--data {path}: no data rows (expected one sample per line)")
    width = len(header[1]) if header else len(rows[0][1])
    source = f"the header on line {header[0]}" if header else f"line {rows[0][0]}"
    if width <= inputs:
        raise ValueError(
            f"--data {path}: {width} columns per row ({source}), expected the {inputs} "
            "input columns (--inputs) followed by at least one output column"
        )
    w = np.empty((len(rows), width))
    for i, (lineno, cells) in enumerate(rows):
        if len(cells) != width:
            raise ValueError(
                f"--data {path}, line {lineno}: {len(cells)} columns, expected {width} "
                f"(as {source})"
            )
        for j, c in enumerate(cells):
            v = float(c) if _is_number(c) else None
            if v is None or not np.isfinite(v):
                what = "missing value" if not c else f"{c!r} is not a finite number"
                raise ValueError(
                    f"--data {path}, line {lineno}, column {j + 1}: {what} (expected a "
                    "number in every column; clean or cut the record)"
                )
            w[i, j] = v
    return w


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def run_export(
    out: str | os.PathLike,
    name: str | None = None,
    data: str | None = None,
    inputs: int | None = None,
    preset: str = "recommended",
    seed: int = 0,
    quiet: bool = False,
    solver: str | None = None,
) -> dict:
    """Build a controller and write its QP data as standalone C (:meth:`DeePC.export_c`).

    ``data`` is a CSV file with one sample per row, the ``inputs`` input columns first and
    the outputs after them (a header row, blank lines and ``#`` comments are skipped);
    without it the paper's data set of ``paper_lti()`` is used. ``preset`` is
    ``"recommended"`` (the settings that regulate the paper's plant) or ``"paper"`` (the
    paper's, which drift; :mod:`deepc_casadi.presets`). ``solver`` (``"daqp"``, ``"osqp"``
    or ``"qrqp"``) adds the QP solver: a complete C controller.

    Parameters
    ----------
    out : str or PathLike
        Output folder (created if missing).
    name : str, optional
        Prefix of the C files and symbols (default ``"deepc_qp"``, ``"deepc"`` with a solver).
    data : str, optional
        Path of the CSV data file.
    inputs : int, optional
        Number of input columns of ``data``; required with ``data``.
    preset : {"recommended", "paper"}
        Controller settings (default ``"recommended"``).
    seed : int
        Seed of the default data set (ignored with ``data``).
    quiet : bool
        Print nothing (by default the QP's size and the written files are listed).
    solver : {None, "daqp", "osqp", "qrqp"}
        None writes the QP data only.

    Returns
    -------
    dict of str to Path
        File name -> path of every written file (as :meth:`DeePC.export_c`).

    Raises
    ------
    ValueError
        For an unknown ``preset``, a negative ``seed``, an ``out`` that is an existing file
        (checked before any work), ``data`` without ``inputs >= 1``, a data file with too
        few columns, a row of another length or a missing or non-numeric value (the message
        names the file, the line as an editor numbers it and the column), or an export the
        controller refuses.
    OSError
        If ``data`` cannot be read.
    """
    from .controller import DeePC
    from .presets import PAPER_LTI, RECOMMENDED_LTI

    presets = {"paper": PAPER_LTI, "recommended": RECOMMENDED_LTI}
    if preset not in presets:
        raise ValueError(f"--preset must be one of {sorted(presets)}, got {preset!r}")
    _check_seed(seed)
    if Path(out).exists() and not Path(out).is_dir():
        # export_c checks this too, but only after the data is read and the controller built
        raise ValueError(f"--out {str(out)!r} exists and is not a directory")
    if data is None:
        from plants import GaussianNoise, collect_data, paper_lti

        u, y = collect_data(paper_lti(), T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=seed)
    else:
        if inputs is None or inputs < 1:
            raise ValueError("--inputs M (the number of input columns) is needed with --data")
        w = _read_data_csv(data, inputs)
        u, y = w[:, :inputs], w[:, inputs:]
    ctrl = DeePC(u, y, **presets[preset])
    files = ctrl.export_c(out, name=name, solver=solver)
    if not quiet:
        print(
            f"exported {ctrl.form.kind} QP ({ctrl.form.n} variables, {ctrl.form.n_eq} "
            f"equalities, {ctrl.form.n_in} rows) to {out}:"
        )
        for f in files:
            print(f"  {f}")
    return files


def _experiment_options(args, default_out: str) -> RunOptions:
    from .experiments import RunOptions

    if args.quick and args.full:
        raise ValueError("--quick and --full exclude each other")
    size = "quick" if args.quick else "full" if args.full else "default"
    return RunOptions(
        out=args.out or default_out,
        size=size,
        seeds=getattr(args, "seeds", None),
        steps=getattr(args, "steps", None),
        workers=args.workers,
        dask=args.dask,
        data_seed=args.data_seed,
        data_sets=getattr(args, "data_sets", None),
        data_method=getattr(args, "data_method", None),
        solver=args.solver,
        data=getattr(args, "data", "fixed"),
        progress=not args.quiet and sys.stderr.isatty(),
        command="deepc-casadi " + " ".join(args.argv),
    )


def _add_run_options(
    p: argparse.ArgumentParser, scenario: bool = True, evaluation: bool = True
) -> None:
    if scenario:
        p.add_argument(
            "--scenario",
            default="gaussian",
            help="gaussian (default), uniform or spring (the paper's §4.2-4.3), plant_change "
            "(2×2, A and B stepped at 6 s), spring_change (springs halved at 5 s), or a TOML "
            "file (docs/custom_scenario.md)",
        )
        p.add_argument(
            "--data-method",
            choices=["raw", "low-rank"],
            help="raw data (the scenario's default) or low-rank: the paper's own DeePC, the "
            "data replaced by their rank-(m·L + n) Cadzow approximation",
        )
    if evaluation:
        # not for train: its episodes are set by --samples, it runs no evaluation
        p.add_argument("--seeds", type=int, help="evaluation noise seeds 0..K-1")
        p.add_argument("--steps", type=int, help="closed-loop samples per run")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="send the tasks to this Dask scheduler (--out must be shared with its workers)",
    )
    p.add_argument("--out", help="output folder (default results/<command>_<scenario>)")
    p.add_argument("--data-seed", type=int, default=1, help="seed of the data set (default 1)")
    p.add_argument(
        "--data-sets",
        type=int,
        help="data sets: seeds data-seed .. data-seed + K - 1, each tuner trained and run on "
        "each (default 1; --full 5)",
    )
    p.add_argument("--solver", default="daqp", help="QP solver of the controllers (daqp)")
    size = p.add_mutually_exclusive_group()
    size.add_argument(
        "--quick",
        action="store_true",
        help="size preset 'quick': 1 seed, short runs and trainings, for a check (compare: "
        "about 20 s on 2 cores); without --quick/--full: preset 'default' (2 seeds, ~1 min)",
    )
    size.add_argument(
        "--full",
        action="store_true",
        help="size preset 'full': the paper's training budgets, 5 data sets × 5 seeds "
        "(tens of minutes)",
    )
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")


def _report(path: Path, quiet: bool) -> None:
    if not quiet:
        print(path.read_text())
        print(f"files written to {path.parent}")


def _parser() -> argparse.ArgumentParser:
    """The argument parser of ``deepc-casadi`` (tests parse the documented commands)."""
    parser = argparse.ArgumentParser(
        prog="deepc-casadi",
        description="DeePC in CasADi: the S-DeePC paper's evaluation, a demo and the C export.",
    )
    parser.add_argument("--version", action="version", version=f"deepc-casadi {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("compare", help="compare the tuners on one of the paper's scenarios")
    from .experiments.registry import DEFAULT_TUNERS

    builtin = ",".join(DEFAULT_TUNERS)
    c.add_argument(
        "--tuners",
        default=builtin,
        help=f"comma list of {builtin} and installed tuners (default: {builtin})",
    )
    c.add_argument(
        "--tuner",
        action="append",
        default=[],
        metavar="MODULE:FACTORY",
        help="also compare this tuner: a factory returning a Tuner, or a TunerEntry "
        "(repeatable; docs/custom_tuner.md)",
    )
    c.add_argument(
        "--reference",
        choices=["mpc"],
        help="add the model-based reference row: MPC with the true model (same horizon, "
        "weights, bounds and past window)",
    )
    c.add_argument(
        "--data",
        choices=["fixed", "online", "both"],
        default="fixed",
        help="the controllers' data: fixed (default) for the whole run, online (replaced from "
        "the closed loop every 10 steps, with a probe; docs/closed_loop.md §8) or both (every "
        "tuner run both ways, compared in the summary)",
    )
    c.add_argument("--sarsa-samples", type=int, help="S-DeePC training: samples per λ_g value")
    c.add_argument("--hunt-epochs", type=int, help="DeePC-Hunt training epochs")
    _add_run_options(c)
    s = sub.add_parser("sweep", help="||u|| and M against a fixed λ_g (the paper's Fig. 3)")
    s.add_argument("--lambdas", help="comma list of λ_g values (default 1e-3..10, log grid)")
    _add_run_options(s)
    n = sub.add_parser("sensitivity", help="S-DeePC sensitivity to one hyperparameter (§4.1)")
    n.add_argument(
        "--param",
        required=True,
        help="window, epsilon, alpha, gamma (the paper's §4.1), a, b (reward weights), q_init, "
        "min_visits, bins, or train_change (1: training sees the noise change, 0: fixed)",
    )
    n.add_argument("--values", help="comma list of values (default: a grid around the paper's)")
    n.add_argument("--sarsa-samples", type=int, help="training samples per λ_g value")
    _add_run_options(n)
    t = sub.add_parser("train", help="S-DeePC offline training alone; saves the Q-table")
    t.add_argument("--samples", type=int, help="samples per λ_g value (default 60; --full 1000)")
    t.add_argument("--table", help="where to save the table (default <out>/qtable_<scenario>.npz)")
    _add_run_options(t, evaluation=False)
    d = sub.add_parser("demo", help="short closed loop on the paper's 2x2 system")
    d.add_argument("--steps", type=int, default=600, help="closed-loop samples (default 600)")
    d.add_argument("--out", default="deepc_demo", help="output folder for the plot")
    d.add_argument("--solver", default="proxqp", help="QP solver (proxqp, osqp, daqp, ...)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--quiet", action="store_true")
    e = sub.add_parser("export", help="write a controller's QP data as standalone C")
    e.add_argument("--out", default="deepc_c", help="output folder (default deepc_c)")
    e.add_argument(
        "--name", help="C prefix (default deepc_qp; deepc with --solver, giving deepc_step)"
    )
    e.add_argument("--data", help="CSV: inputs then outputs per row (default: paper data)")
    e.add_argument("--inputs", type=int, help="number of input columns in --data")
    e.add_argument(
        "--preset",
        default="recommended",
        help="recommended (default: regulates the paper's plant) or paper (the paper's "
        "settings, which drift: docs/closed_loop.md)",
    )
    e.add_argument("--seed", type=int, default=0, help="seed of the default data set")
    e.add_argument(
        "--solver", help="daqp, osqp or qrqp: a complete C controller (default: QP data only)"
    )
    e.add_argument("--quiet", action="store_true")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``deepc-casadi`` console script.

    Subcommands: ``compare``, ``sweep``, ``sensitivity``, ``train`` (the paper's
    experiments), ``demo`` (:func:`run_demo`) and ``export`` (:func:`run_export`); ``-h``
    lists their options.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 on success, 2 on a ``ValueError`` or ``OSError`` (message printed to
        stderr), 130 when interrupted. argparse itself exits (status 2) on invalid usage.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    args = parser.parse_args(argv)
    args.argv = argv
    try:
        if args.command == "demo":
            if args.steps < 10:
                raise ValueError(f"--steps must be at least 10, got {args.steps}")
            run_demo(args.steps, args.out, args.solver, args.seed, args.quiet)
        elif args.command == "export":
            run_export(
                args.out,
                args.name,
                args.data,
                args.inputs,
                args.preset,
                args.seed,
                args.quiet,
                solver=args.solver,
            )
        else:
            _run_experiment(args)
    except (ValueError, OSError) as exc:
        print(f"deepc-casadi: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # result files are written atomically at the end: nothing half-written is left
        print(
            "deepc-casadi: interrupted; no file was left half-written (each is written "
            "whole, at the end of its step)",
            file=sys.stderr,
        )
        return 130
    return 0


def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{what} must be a comma list of numbers, got {text!r}") from None


def _run_experiment(args) -> None:
    from . import experiments as ex
    from .experiments.commands import parse_tuners

    # unknown scenario or a bad file: one clear line before any work
    if args.scenario.endswith(".toml") or Path(args.scenario).is_file():
        scenario = ex.load_scenario(args.scenario)
    else:
        scenario = ex.get_scenario(args.scenario)
    name = scenario.name
    if args.command == "compare":
        opts = _experiment_options(args, f"results/compare_{name}")
        path = ex.compare(
            scenario,
            tuple(dict.fromkeys(parse_tuners(args.tuners) + tuple(args.tuner))),
            opts,
            sarsa_samples=args.sarsa_samples,
            hunt_epochs=args.hunt_epochs,
            reference=args.reference,
        )
    elif args.command == "sweep":
        opts = _experiment_options(args, f"results/sweep_{name}")
        lambdas = _floats(args.lambdas, "--lambdas") if args.lambdas else None
        path = ex.sweep(scenario, lambdas, opts)
    elif args.command == "sensitivity":
        opts = _experiment_options(args, f"results/sensitivity_{args.param}_{name}")
        values = _floats(args.values, "--values") if args.values else None
        path = ex.sensitivity(args.param, scenario, values, opts, sarsa_samples=args.sarsa_samples)
    else:  # train
        opts = _experiment_options(args, f"results/train_{name}")
        table = ex.train_sarsa(scenario, opts, samples=args.samples, table=args.table)
        if not args.quiet:
            info = (table.with_suffix(".json")).read_text()
            print(f"Q-table written to {table}\n{info}")
        return
    _report(path, args.quiet)


if __name__ == "__main__":
    sys.exit(main())
