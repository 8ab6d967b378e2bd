"""The experiment commands (issue 4): files written, numbers consistent, parallel = serial."""

from __future__ import annotations

import csv
import re
import shutil

import matplotlib.image as mpimg
import numpy as np
import pytest

from deepc_casadi import experiments as ex
from deepc_casadi.cli import main
from deepc_casadi.experiments import output, runner
from deepc_casadi.experiments.metrics import run_metrics, window_objective

TUNERS4 = "fixed,sarsa,hanke,hunt"


def naive_J(y, u, r, n):
    """The window objective by a plain loop (the independent reference)."""
    J = np.full(len(y), np.nan)
    for t in range(n - 1, len(y)):
        w = slice(t - n + 1, t + 1)
        norm_u = np.linalg.norm(u[w].ravel())
        rmse = np.sqrt(np.mean((y[w] - r[w]) ** 2))
        J[t] = abs(norm_u - rmse)
    return J


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def summary_cell(text: str, label_start: str, column: int) -> str:
    for line in text.splitlines():
        if line.startswith(f"| {label_start}"):
            return line.split("|")[column + 1].strip()
    raise AssertionError(f"no summary row for {label_start!r}")


def test_window_objective_matches_a_loop():
    rng = np.random.default_rng(3)
    y, u, r = rng.normal(size=(90, 2)), rng.normal(size=(90, 2)), rng.normal(size=(90, 2))
    for n in (1, 7, 40):
        np.testing.assert_allclose(window_objective(y, u, r, n), naive_J(y, u, r, n), rtol=1e-12)


def test_run_metrics_closed_forms():
    # J = ‖u‖ on a window of constant u = c and perfect tracking: c·sqrt(n)
    n, steps, change = 4, 30, 20
    u = np.ones((steps, 1))
    u[change:] = 2.0
    y = np.zeros((steps, 1))
    m = run_metrics(y, u, y, window=n, change_step=change, settle=("J", 2.5))
    assert m["J_peak_before"] == pytest.approx(1.0 * np.sqrt(n))
    assert m["J_mean_after"] == pytest.approx(2.0 * np.sqrt(n))
    assert m["u_norm"] == pytest.approx(np.sqrt(change + 4.0 * (steps - change)))
    # J = 2 <= 2.5 from the first full window (step n - 1) to the change
    assert m["settling_step"] == n - 1
    # J rises from 1 to a plateau of 4 at step 15 (change at 40): settled there
    Jrise = np.concatenate([np.linspace(1.0, 4.0, 16), np.full(34, 4.0)])
    u3 = np.zeros((50, 1))
    u3[:, 0] = Jrise  # window 1: J = |u|
    m3 = run_metrics(0 * u3, u3, 0 * u3, window=1, change_step=40, settle=("Jrel", 1.1))
    first_within = np.flatnonzero(Jrise >= 4.0 / 1.1)[0]
    assert m3["settling_step"] == first_within
    # y settles: deviation below the tolerance from step 12 on
    y2 = np.ones((steps, 1))
    y2[12:] = 0.01
    m2 = run_metrics(y2, u, 0 * y2, window=n, change_step=None, settle=("y", 0.05))
    assert m2["settling_step"] == 12.0


def test_knee_index_on_an_l_curve():
    x = np.logspace(-4, 2, 61)
    y = 1.0 / (1.0 + x / 1e-2) + 1e-4  # falls from 1 to 1e-4 across x = 1e-2
    k = ex.knee_index(x, y)
    assert 1e-2 <= x[k] <= 1.0


@pytest.fixture(scope="module")
def compare_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp")
    argv = [
        "compare",
        "--scenario",
        "gaussian",
        "--tuners",
        TUNERS4,
        "--seeds",
        "2",
        "--steps",
        "700",
        "--sarsa-samples",
        "41",
        "--hunt-epochs",
        "1",
        "--quick",
        "--quiet",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    return out, argv


@pytest.mark.slow
def test_compare_writes_consistent_files(compare_run):
    out, _ = compare_run
    for name in ("results.csv", "runs.csv", "timings.csv", "summary.md"):
        assert (out / name).stat().st_size > 0
    for png in ("J.png", "lambda.png", "outputs.png"):
        img = mpimg.imread(out / png)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    rows = read(out / "results.csv")
    cols = list(rows[0])
    assert cols == [
        "scenario", "data", "tuner", "data_seed", "seed", "step", "time", "lambda_g", "J",
        "y1", "y2", "u1", "u2", "status",
    ]  # fmt: skip
    assert len(rows) == 4 * 2 * 700
    assert {r["tuner"] for r in rows} == set(TUNERS4.split(","))
    summary = (out / "summary.md").read_text()
    for tu, label in (("fixed", "fixed"), ("sarsa", "S-DeePC"), ("hanke", "Hanke")):
        per_seed = []
        for seed in ("0", "1"):
            rr = [r for r in rows if r["tuner"] == tu and r["seed"] == seed]
            y = np.array([[float(r["y1"]), float(r["y2"])] for r in rr])
            u = np.array([[float(r["u1"]), float(r["u2"])] for r in rr])
            J = naive_J(y, u, np.zeros_like(y), 40)
            # the J column is the objective of the written signals
            np.testing.assert_allclose([float(r["J"]) for r in rr], J, rtol=1e-9)
            per_seed.append(np.mean(J[600 + 39 :]))  # windows entirely after the change
        # summary column 3 = mean J after the change, mean over the two seeds
        shown = summary_cell(summary, label, 3).split("±")[0]
        assert float(shown) == pytest.approx(np.mean(per_seed), rel=5e-3)
    runs = read(out / "runs.csv")
    assert len(runs) == 8 and {"J_mean_after", "settling_step", "u_norm"} <= set(runs[0])
    assert all(r["status"] in ("solved", "open-loop") or "fallback" in r["status"] for r in rows)
    for run in runs:  # the counts (from the outcomes) against the written status text
        steps = [r for r in rows if (r["tuner"], r["seed"]) == (run["tuner"], run["seed"])]
        controlled = [r for r in steps if r["status"] != "open-loop"]
        fallbacks = sum(r["status"].endswith(" -> fallback") for r in controlled)
        assert int(float(run["fallbacks"])) == fallbacks
        share = sum(r["status"] == "solved" for r in controlled) / len(controlled)
        assert float(run["solved_share"]) == pytest.approx(share, rel=1e-12)


@pytest.mark.slow
def test_compare_reuses_trained_tuners_and_repeats_exactly(compare_run, tmp_path):
    out, argv = compare_run
    first = (out / "results.csv").read_bytes()
    again = tmp_path / "again"
    shutil.copytree(out / "tuners", again / "tuners")
    argv2 = [a if a != str(out) else str(again) for a in argv]
    # the copy must stand on its own: hide the original folder while it runs
    hidden = out.parent / (out.name + "_hidden")
    (out / "tuners").rename(hidden)
    try:
        assert main(argv2) == 0
    finally:
        hidden.rename(out / "tuners")
    text = (again / "summary.md").read_text()
    assert text.count("loaded from the output folder") == 3
    assert (again / "results.csv").read_bytes() == first


@pytest.mark.slow
def test_workers_and_dask_give_the_serial_results(compare_run, tmp_path):
    # the same command as the serial fixture: four tuners (S-DeePC explores), 700 steps
    out, argv = compare_run
    serial = (out / "results.csv").read_bytes()
    base = [a for a in argv if a != str(out)][:-1]  # without "--out DIR"
    assert base[-1] == "--quiet"
    assert main([*base, "--workers", "2", "--out", str(tmp_path / "par")]) == 0
    assert (tmp_path / "par" / "results.csv").read_bytes() == serial
    import dask.distributed as distributed  # a test dependency: fail, never skip

    # one worker process with two threads: tasks share a process and run at the same time
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True) as cl:
        assert main([*base, "--dask", cl.scheduler_address, "--out", str(tmp_path / "dk")]) == 0
    assert (tmp_path / "dk" / "results.csv").read_bytes() == serial


@pytest.mark.slow
def test_a_run_does_not_depend_on_the_runs_before_it(tmp_path):
    from deepc_casadi.experiments.tasks import _LOCAL, RunTask, TunerSpec, evaluate

    sc = ex.get_scenario("gaussian")  # 2200 steps: the drift amplifies any difference
    first = RunTask(sc, "fixed", TunerSpec("fixed", {"lambda_g": 0.03}), seed=0)
    second = RunTask(sc, "fixed", TunerSpec("fixed", {"lambda_g": 0.03}), seed=1)
    _LOCAL.__dict__.clear()
    alone = evaluate(second)["u"]
    _LOCAL.__dict__.clear()
    evaluate(first)  # same cached controller, reset in between
    np.testing.assert_array_equal(evaluate(second)["u"], alone)


def test_tuner_draws_are_independent_of_the_noise():
    from deepc_casadi.experiments.tasks import tuner_seed

    for seed in range(5):
        a = np.random.default_rng(seed).random(8)
        b = np.random.default_rng(tuner_seed(seed)).random(8)
        assert not np.allclose(a, b)
    assert tuner_seed(2) == tuner_seed(2)


def test_short_run_and_unsettled_seeds_are_reported(tmp_path):
    argv = ["compare", "--tuners", "fixed", "--steps", "100", "--seeds", "2", "--quick"]
    assert main([*argv, "--quiet", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "summary.md").read_text()
    assert "no noise change within the run" in text and "Lowest mean J:" in text
    runs = read(tmp_path / "runs.csv")
    settled = sum(r["settling_step"] != "nan" for r in runs)
    if settled < len(runs):
        assert f"({settled}/{len(runs)} settled)" in text


@pytest.mark.slow
def test_sweep_sensitivity_train(tmp_path):
    base = ["--quick", "--quiet", "--steps", "200", "--seeds", "2"]
    assert main(["sweep", "--lambdas", "0.01,0.1,1,10", *base, "--out", str(tmp_path / "s")]) == 0
    rows = read(tmp_path / "s" / "sweep.csv")
    assert len(rows) == 8
    summary = (tmp_path / "s" / "summary.md").read_text()
    for lam in ("0.01", "0.1", "1", "10"):
        us = [float(r["u_norm"]) for r in rows if float(r["lambda_g"]) == float(lam)]
        line = next(
            ln for ln in summary.splitlines() if re.match(rf"\| {re.escape(lam)}( |\*)", ln)
        )
        assert float(line.split("|")[2]) == pytest.approx(np.mean(us), rel=1e-3)
    assert "knee" in summary and mpimg.imread(tmp_path / "s" / "sweep.png").ndim == 3

    argv = ["sensitivity", "--param", "gamma", "--values", "0.5,0.9", "--sarsa-samples", "41"]
    assert main([*argv, *base, "--out", str(tmp_path / "n")]) == 0
    rows = read(tmp_path / "n" / "sensitivity.csv")
    assert [r["value"] for r in rows] == ["0.5", "0.5", "0.9", "0.9"]
    assert mpimg.imread(tmp_path / "n" / "sensitivity.png").ndim == 3

    from tuners import SarsaTuner

    table = tmp_path / "t" / "q.npz"
    argv = ["train", "--samples", "41", "--table", str(table), "--quick", "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "t")]) == 0
    tuner = SarsaTuner.load(table)
    assert tuner.visits.sum() > 0 and tuner.ranges is not None


@pytest.mark.parametrize(
    "argv, message",
    [
        (["compare", "--scenario", "mars"], "unknown scenario 'mars'"),
        (["compare", "--tuners", "fixed,magic"], "unknown tuner(s) magic"),
        (["compare", "--steps", "10"], "too short"),
        (["compare", "--workers", "0"], "--workers must be a positive integer"),
        (["compare", "--sarsa-samples", "0"], "--sarsa-samples must be a positive integer"),
        (["compare", "--data-seed", "-1"], "--data-seed must be a non-negative integer"),
        (["sweep", "--lambdas", "0.1,0.1,1"], "at least 3 distinct"),
        (["sensitivity", "--param", "beta"], "--param must be one of"),
        (["sweep", "--lambdas", "1,x"], "--lambdas must be a comma list of numbers"),
        (["compare", "--out", "/proc/no/such"], "cannot create the output folder"),
    ],
)
def test_configuration_errors_are_one_line(argv, message, capsys):
    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_interrupted_run_leaves_no_result_file(tmp_path, monkeypatch, capsys):
    def interrupted(fn, tasks, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_tasks", interrupted)
    monkeypatch.setattr(ex.commands, "run_tasks", interrupted)
    out = tmp_path / "cut"
    assert main(["compare", "--tuners", "fixed", "--quick", "--quiet", "--out", str(out)]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == []  # nothing half-written


def test_atomic_write_keeps_the_old_file_when_interrupted(tmp_path, monkeypatch):
    target = tmp_path / "results.csv"
    output.write_csv(target, ["a"], [[1.0]])
    before = target.read_bytes()

    def boom(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(output.os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        output.write_csv(target, ["a"], [[2.0]])
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["results.csv"]  # no temporary left over


@pytest.mark.slow
def test_hunt_training_retries_failed_steps_and_reports_them(monkeypatch):
    """A DeePC-Hunt training whose QPs fail (OSQP stopped after one iteration, no fallback)
    is retried with other seeds and reports the failed steps of the attempt it kept; a
    healthy one stops after the first attempt with none."""
    from deepc_casadi.experiments import SCENARIOS
    from deepc_casadi.experiments import tasks as T

    sc = SCENARIOS["gaussian"]
    ok = T.train(T.TrainTask(sc, "hunt", 2))
    assert ok["attempts"] == 1 and ok["failed_steps"] == 0
    assert ok["training_steps"] == 2 * sc.hunt_steps

    def failing(scenario, data_seed, solver):
        return scenario.make_controller(
            data_seed, solver="osqp", solver_options={"max_iter": 1}, fallback_solver=None
        )

    monkeypatch.setattr(T, "controller_for", failing)
    bad = T.train(T.TrainTask(sc, "hunt", 2))
    assert bad["attempts"] == 5
    assert bad["failed_steps"] == bad["training_steps"] == 2 * sc.hunt_steps


def test_run_ending_just_after_the_noise_change_is_described_as_split(tmp_path):
    """A run that ends less than a window after the noise change (step 600, 620 steps): the
    'before' columns stop at the change, and the summary says so (it used to say 'before' =
    the whole run); the printed mean equals the mean of J over the windows ending before 600,
    computed here from results.csv."""
    argv = ["compare", "--tuners", "fixed", "--steps", "620", "--seeds", "1", "--quick"]
    assert main([*argv, "--quiet", "--out", str(tmp_path)]) == 0
    text = (tmp_path / "summary.md").read_text()
    assert "the whole run" not in text
    assert "windows ending before the noise change at step 600" in text
    assert "there is no 'after'" in text
    J = np.array([float(r["J"]) for r in read(tmp_path / "results.csv")])
    row = next(line for line in text.splitlines() if line.startswith("| fixed"))
    shown = float(row.split("|")[2].split("±")[0])
    assert shown == pytest.approx(np.nanmean(J[:600]), rel=5e-3)
