"""``compare``'s new parts: scenarios with a plant change, data sets, the low-rank data method,
the literature's tuners as registry entries, the metrics of runs.csv, statistics and timings.

Every rule is checked against a computation written out here (matrices typed by hand, a
blow-up threshold crossed on purpose, the normalization's arithmetic, a crossing by hand).
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from deepc_casadi.checks import Outcome
from deepc_casadi.cli import main
from deepc_casadi.experiments import RunOptions, get_scenario
from deepc_casadi.experiments.registry import BUILTIN, TunerContext
from deepc_casadi.experiments.report import full_metrics, training_steps
from deepc_casadi.experiments.training import TRAIN_SEED_OFFSET, score_run


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ----------------------------------------------------------------------------- scenarios
def test_plant_change_scenario_plant_matches_its_definition():
    sc = get_scenario("plant_change")
    plant = sc.make_plant()
    A0 = np.array([[0.49, 4.0], [-0.066, 1.5]])  # plants.paper_lti, typed by hand
    B0 = 0.01 * np.eye(2)
    A1 = np.array([[0.49, 4.0], [-0.066, 1.51]])
    np.testing.assert_allclose(plant.nominal.matrices[0], A0)
    np.testing.assert_allclose(plant.nominal.matrices[1], B0)
    assert plant.change_step == sc.change_step == 600 and sc.change_kind == "plant"
    assert sc.noise_change_step is None
    # one step before and after the change, against x_{k+1} = A x + B u by hand
    x, u = np.array([0.3, -0.2]), np.array([1.0, -2.0])
    for k, (A, B) in ((599, (A0, B0)), (600, (A1, 0.5 * B0))):
        xn, y = plant.step(np.append(x, k), u)
        np.testing.assert_allclose(np.ravel(xn)[:2], A @ x + B @ u, atol=1e-12)
        assert float(np.ravel(xn)[2]) == k + 1
        np.testing.assert_allclose(np.ravel(y), x, atol=1e-12)  # C = I, D = 0
    assert sc.initial_state().tolist() == [0.0, 0.0, 0.0]
    assert sc.nominal_state().tolist() == [0.0, 0.0]
    # the data come from the nominal plant: the same as the unchanged scenario's data
    u1, y1 = sc.make_data(3)
    u2, y2 = get_scenario("gaussian").make_data(3)
    np.testing.assert_array_equal(u1, u2)
    np.testing.assert_array_equal(y1, y2)


def test_spring_change_scenario_plant_halves_the_springs_at_its_step():
    from plants import triple_mass_spring_change

    sc = get_scenario("spring_change")
    plant = sc.make_plant()
    ref = triple_mass_spring_change(spring_scale=(0.5,) * 4, change_step=50)
    np.testing.assert_allclose(plant.after[0], ref.after[0])
    assert sc.change_step == 50 and sc.is_spring and sc.dt == 0.1
    assert plant.nx == 9 and sc.initial_state()[:3].tolist() == [10.0, 10.0, 10.0]


def test_low_rank_data_method_builds_the_papers_controller():
    sc = get_scenario("gaussian").with_data_method("low-rank")
    ctrl = sc.make_controller(0)
    assert ctrl.low_rank is not None and ctrl.low_rank.order == 2
    # rank m·L + n of the paper's step: 2·14 + 2
    assert ctrl.low_rank.rank == 2 * 14 + 2
    assert get_scenario("gaussian").make_controller(0).low_rank is None
    with pytest.raises(ValueError, match="data_method"):
        sc.with_data_method("svd")
    assert RunOptions(data_method="low-rank").scenario("gaussian").data_method == "low-rank"
    with pytest.raises(ValueError, match="--data-method"):
        RunOptions(data_method="cadzow")


def test_data_sets_follow_the_first_seed_and_the_preset():
    assert RunOptions().data_seeds == (1,)
    assert RunOptions(size="full").data_seeds == (1, 2, 3, 4, 5)
    assert RunOptions(size="full", data_seed=0).data_seeds == (0, 1, 2, 3, 4)
    assert RunOptions(data_seed=4, data_sets=2).data_seeds == (4, 5)
    assert RunOptions(size="full").n_seeds == 5
    with pytest.raises(ValueError, match="--data_sets"):
        RunOptions(data_sets=0)


# ----------------------------------------------------------------------------- entries
def _ctx(name="gaussian", info=None, data_seed=0):
    sc = get_scenario(name)
    return TunerContext(sc, sc.make_controller(data_seed), seed=0, info=info or {})


def test_new_registry_entries_build_and_follow_their_rules():
    from tuners import CrossingTuner, DataNormalizedTuner, FixedTuner

    ctx = _ctx()
    nc = ctx.controller.Nc
    assert nc == 600 - 14 + 1
    # normalized: λ = β·Nc with β = 0.03 / Nc(T = 600): the baseline at the paper's length
    tu = BUILTIN["normalized"].build(ctx)
    assert isinstance(tu, DataNormalizedTuner) and tu.propose(0, None) == pytest.approx(0.03)
    # tuned at T = 300 (Nc 287): on 587 columns the same β gives 0.03 · 587 / 287
    tu = BUILTIN["normalized"].build(_ctx(info={"normalize_T": 300}))
    assert tu.propose(0, None) == pytest.approx(0.03 * 587 / 287)
    # best fixed: its trained λ, held constant
    tu = BUILTIN["best_fixed"].build(_ctx(info={"lambda_g": 0.1}))
    assert isinstance(tu, FixedTuner) and tu.propose(5, None) == 0.1
    # crossing: the scenario's noise variance, the 7-value log grid, a decision every 10 steps
    tu = BUILTIN["crossing"].build(ctx)
    assert isinstance(tu, CrossingTuner)
    np.testing.assert_allclose(tu.noise_var, [1e-6, 1e-6])
    np.testing.assert_allclose(np.sort(tu.grid), np.geomspace(1e-3, 10.0, 7))
    assert tu.every == 10


def test_crossing_every_holds_the_decision_between_recomputations(monkeypatch):
    from tuners import CrossingTuner

    ctx = _ctx()
    tu = CrossingTuner(ctx.controller, noise_var=1e-6, grid=[1.0, 0.1, 0.01], every=3)
    calls = []

    def curves(u_ini, y_ini, y_ref):
        calls.append(1)
        # f = num − den = (3, 1, −2) then (−1, −1, −1): a crossing, then none
        if len(calls) == 1:
            return np.array([4.0, 2.0, 1.0]), np.array([1.0, 1.0, 3.0])
        return np.zeros(3), np.ones(3)

    monkeypatch.setattr(tu, "curves", curves)

    class H:
        u = np.zeros((20, 2))
        y = np.zeros((20, 2))
        r = np.zeros((40, 2))

    lams = [tu.propose(t, H) for t in range(2, 9)]
    star = math.exp(math.log(0.1) + (math.log(0.01) - math.log(0.1)) * 1 / 3)  # by hand
    assert lams[:3] == pytest.approx([star] * 3)
    assert lams[3:6] == pytest.approx([1.0] * 3)  # f ≤ 0 everywhere: the largest λ
    assert len(calls) == 3  # decisions at t = 2, 5, 8


def test_best_fixed_training_picks_the_lowest_median_stage_cost(monkeypatch):
    from types import SimpleNamespace

    import deepc_casadi
    from deepc_casadi.experiments import training
    from deepc_casadi.experiments.registry import TrainContext

    sc = get_scenario("spring").with_steps(30)
    ctx = TrainContext(sc, sc.make_controller(1), sc.make_plant(), budget=2, seed=0, path="")
    grid = np.geomspace(1e-3, 10.0, 9)
    # score of (grid index i, training seed j): 10 + |i − 3|, plus 5 for (3, 1); medians of
    # the two seeds: 12.5 at i = 3, 11 at i = 2 and 4 (a tie: the smaller λ), more elsewhere
    calls = []

    def fake_simulate(plant, controller, tuner, **kw):
        lam, seed = float(tuner.propose(0, None)), int(kw["seed"])
        calls.append((lam, seed))
        row = np.array([[lam, seed]], float)
        return SimpleNamespace(y_true=row, u=row, r=0 * row, control_start=0)

    def fake_score(run, scenario):
        lam, seed = run["y_true"][0]
        i, j = int(np.argmin(abs(grid - lam))), int(seed) - TRAIN_SEED_OFFSET
        return 10.0 + abs(i - 3) + (5.0 if (i, j) == (3, 1) else 0.0)

    monkeypatch.setattr(deepc_casadi, "simulate", fake_simulate)
    monkeypatch.setattr(training, "score_run", fake_score)
    info = training.train_best_fixed(ctx)
    assert info["lambda_g"] == pytest.approx(grid[2])
    assert info["medians"][3] == pytest.approx(12.5) and info["medians"][2] == 11.0
    assert len(calls) == info["runs"] == 18
    assert {s for _, s in calls} == {TRAIN_SEED_OFFSET, TRAIN_SEED_OFFSET + 1}  # held out


# ----------------------------------------------------------------------------- metrics
def _run(y_true, u, lam, control_start=0):
    steps = len(y_true)
    return dict(
        y=np.asarray(y_true, float),
        y_true=np.asarray(y_true, float),
        u=np.asarray(u, float),
        r=np.zeros_like(np.asarray(y_true, float)),
        lambda_g=np.asarray(lam, float),
        status=["solved"] * steps,
        outcome=[Outcome.SOLVED] * steps,
        control_start=control_start,
    )


def test_full_metrics_by_hand():
    from dataclasses import replace

    sc = replace(get_scenario("gaussian"), window=2, noise=("gaussian", 1e-6, None), blowup=1.0)
    y = np.zeros((20, 2))
    y[-1, 0] = 0.5
    u = np.zeros((20, 2))
    u[10, 1] = 2.0
    lam = np.r_[np.full(10, 0.1), np.full(10, 0.2)]
    m = full_metrics(_run(y, u, lam), sc.with_steps(20))
    assert m["stage_cost"] == pytest.approx(100 * 0.25 + 1 * 4.0)  # Q = 100, R = 1
    assert m["tail_rms"] == pytest.approx(math.sqrt(0.25 / 4))  # last 2 samples, 2 channels
    assert m["du2"] == pytest.approx(8.0)  # 0 -> 2 -> 0
    assert m["switch_rate"] == pytest.approx(1 / 19)
    assert m["blowup"] == 0.0 and math.isnan(m["resettle_steps"])
    y[-1, 0] = 1.5
    assert full_metrics(_run(y, u, lam), sc.with_steps(20))["blowup"] == 1.0
    y[-1, 0] = np.nan
    assert full_metrics(_run(y, u, lam), sc.with_steps(20))["blowup"] == 1.0
    assert score_run(_run(np.full((3, 2), np.inf), np.zeros((3, 2)), [1, 1, 1]), sc) == math.inf


def test_training_steps_per_tuner():
    sc = get_scenario("gaussian")
    assert training_steps("sarsa", {"budget": 10}, sc) == 10 * 101
    assert training_steps("hunt", {"training_steps": 80, "starts": [{}, {}]}, sc) == 160
    assert training_steps("best_fixed", {"runs": 4}, sc) == 4 * 2200
    assert training_steps("hanke", {}, sc) == 0


# ----------------------------------------------------------------------------- the command
@pytest.mark.slow
def test_compare_plant_change_quick_writes_every_file(tmp_path):
    out = tmp_path / "pc"
    argv = ["compare", "--scenario", "plant_change", "--quick", "--quiet", "--workers", "2"]
    assert main([*argv, "--data-sets", "2", "--out", str(out)]) == 0
    for name in ("results.csv", "runs.csv", "timings.csv", "summary.md"):
        assert (out / name).stat().st_size > 0
    for png in ("J.png", "lambda.png", "outputs.png"):
        assert (out / png).stat().st_size > 1000
    runs = read(out / "runs.csv")
    tuners = {"fixed", "sarsa", "hanke", "hunt", "best_fixed", "normalized", "crossing"}
    assert {r["tuner"] for r in runs} == tuners
    assert {r["data_seed"] for r in runs} == {"1", "2"} and len(runs) == 2 * len(tuners)
    need = {"stage_cost", "tail_rms", "du2", "switch_rate", "resettle_steps", "blowup"}
    assert need <= set(runs[0])
    fixed = [r for r in runs if r["tuner"] == "fixed"]
    assert all(float(r["switch_rate"]) == 0.0 for r in fixed)
    text = (out / "summary.md").read_text()
    assert "Paired Wilcoxon signed-rank tests" in text and "Holm p" in text
    assert "| best_fixed − fixed |" in text and "Clopper-Pearson" in text
    assert "## Time per phase" in text and "| training | sarsa |" in text
    import json

    metas = [json.loads(f.read_text()) for f in (out / "tuners").glob("*.json")]
    assert sorted(m["data_seed"] for m in metas if m["kind"] == "sarsa") == [1, 2]
    phases = {r["phase"] for r in read(out / "timings.csv")}
    assert {"evaluation", "training:sarsa", "training:hunt", "training:best_fixed"} <= phases


def test_scenario_file_reads_data_method_and_blowup(tmp_path):
    from deepc_casadi.experiments import ScenarioFileError, load_scenario

    text = (
        'name = "di"\nsteps = 300\ndata_method = "low-rank"\nblowup = 2.5\n[plant]\n'
        "A = [[1.0, 0.1], [0.0, 1.0]]\nB = [[0.005], [0.1]]\nC = [[1.0, 0.0]]\ndt = 0.1\n"
        "[controller]\nT_ini = 4\nhorizon = 10\n"
    )
    path = tmp_path / "s.toml"
    path.write_text(text)
    sc = load_scenario(path)
    assert (sc.data_method, sc.blowup) == ("low-rank", 2.5)
    path.write_text(text.replace('"low-rank"', '"svd"'))
    with pytest.raises(ScenarioFileError, match="data_method"):
        load_scenario(path)


# ----------------------------------------------------------------------------- speed paths
def test_constant_hooks_equal_the_built_tuners_proposals():
    # compare shares runs between tuners whose `constant` is equal: it must be what the
    # tuner proposes (the normalization's arithmetic against a real controller's Nc)
    for name, info in [
        ("fixed", {}),
        ("fixed", {"lambda_g": 0.2}),
        ("normalized", {}),
        ("normalized", {"normalize_T": 300}),
        ("hanke", {"lambda_g": 0.144}),
        ("hunt", {"lambda_g": 0.0271}),
        ("best_fixed", {"lambda_g": 0.1}),
    ]:
        ctx = _ctx(info=info)
        e = BUILTIN[name]
        assert e.constant(ctx.scenario, info) == e.build(ctx).propose(3, None), (name, info)
    assert BUILTIN["sarsa"].constant is None and BUILTIN["crossing"].constant is None
    assert BUILTIN["hanke"].constant(get_scenario("gaussian"), {}) is None  # not trained yet


def test_shared_runs_equal_the_runs_made_alone(tmp_path):
    base = ["compare", "--scenario", "plant_change", "--quiet", "--steps", "100", "--seeds", "2"]
    assert main([*base, "--tuners", "fixed,normalized", "--out", str(tmp_path / "both")]) == 0
    assert main([*base, "--tuners", "normalized", "--out", str(tmp_path / "alone")]) == 0
    both, alone = read(tmp_path / "both" / "runs.csv"), read(tmp_path / "alone" / "runs.csv")

    def rows(rs, tuner):
        return [{k: v for k, v in r.items() if k != "tuner"} for r in rs if r["tuner"] == tuner]

    assert rows(both, "normalized") == rows(alone, "normalized") == rows(both, "fixed")
    steps_both = [r for r in read(tmp_path / "both" / "results.csv") if r["tuner"] == "normalized"]
    steps_alone = read(tmp_path / "alone" / "results.csv")
    assert steps_both == steps_alone
    phases = [(r["phase"], r["tuner"]) for r in read(tmp_path / "both" / "timings.csv")]
    assert phases.count(("shared:fixed", "normalized")) == 2
    assert phases.count(("evaluation", "normalized")) == 0
    assert phases.count(("evaluation", "fixed")) == 2


_ORDER: list = []


def _record(x):
    _ORDER.append(x)
    return 10 * x


def test_run_with_a_cost_starts_the_longest_first_and_keeps_the_order():
    _ORDER.clear()
    opts = RunOptions(workers=1)
    assert opts.run(_record, [1, 5, 2, 4], "t", cost=lambda x: x) == [10, 50, 20, 40]
    assert _ORDER == [5, 4, 2, 1]


def test_train_change_0_trains_under_the_first_noise_and_grid_runs_are_reused(
    monkeypatch, tmp_path
):
    from deepc_casadi.experiments.registry import TrainContext
    from deepc_casadi.experiments.training import train_sarsa
    from plants import GaussianNoise, ScheduledNoise
    from tuners import SarsaTuner

    sc = get_scenario("gaussian")
    assert isinstance(sc.make_noise(), ScheduledNoise)
    fixed = sc.make_noise(change=False)
    assert isinstance(fixed, GaussianNoise) and fixed.variance == 1e-6
    seen = []

    def fake_collect(self, plant, ctrl, **kw):
        seen.append(kw["noise"])
        return [np.array([[0.1, 0.01, j]] * 3, float) for j in range(self.actions.size)]

    monkeypatch.setattr(SarsaTuner, "collect_grid", fake_collect)
    ctrl = _ctx().controller
    for i, (opts, kind) in enumerate(
        [({"train_change": 1}, ScheduledNoise), ({"train_change": 0}, GaussianNoise)]
    ):
        path = str(tmp_path / f"t{i}")
        info = train_sarsa(TrainContext(sc, ctrl, sc.make_plant(), 50, 1, path, opts))
        assert isinstance(seen[-1], kind) and not info["grid_runs_reused"]
    assert len(seen) == 2
    # another reward on the same simulations: read from the folder, not simulated again
    path = str(tmp_path / "t2")
    info = train_sarsa(TrainContext(sc, ctrl, sc.make_plant(), 50, 1, path, {"b": 40.0}))
    assert info["grid_runs_reused"] and len(seen) == 2
    assert SarsaTuner.load(info["path"]).b == 40.0


def test_sensitivity_over_data_sets_simulates_the_grid_once_per_data_set(tmp_path):
    import json

    from deepc_casadi.experiments import sensitivity

    opts = RunOptions(out=str(tmp_path), size="quick", steps=120, seeds=1, data_sets=2)
    path = sensitivity("b", values=[1.0, 40.0], opts=opts, sarsa_samples=41, plots=False)
    rows = read(tmp_path / "sensitivity.csv")
    assert [(r["value"], r["data_seed"]) for r in rows] == [
        ("1.0", "1"),
        ("1.0", "2"),
        ("40.0", "1"),
        ("40.0", "2"),
    ]
    assert {"stage_cost", "tail_rms", "blowup", "lambda_median"} <= set(rows[0])
    # four tables, two data sets: the grid simulations ran twice, the second value reused them
    assert len(list((tmp_path / "tuners").glob("grid_*.npz"))) == 2
    metas = [json.loads(f.read_text()) for f in (tmp_path / "tuners").glob("sarsa_*.json")]
    assert sorted(m["grid_runs_reused"] for m in metas) == [False, False, True, True]
    text = path.read_text()
    assert "| 1 (paper) |" in text and "Paired Wilcoxon" in text
    with pytest.raises(ValueError, match="integers"):
        sensitivity("bins", values=[10.5], opts=opts)
    with pytest.raises(ValueError, match="0 or 1"):
        sensitivity("train_change", values=[2], opts=opts)
