"""``compare --data fixed|online|both``: the online runs are the closed loops of
``simulate(data=online_policy(...))`` (checked against that call, made here), the fixed runs
those without it, and the data mode is a column of runs.csv and results.csv."""

from __future__ import annotations

import csv
import dataclasses
import warnings

import numpy as np
import pytest

from deepc_casadi import simulate
from deepc_casadi.cli import main
from deepc_casadi.experiments import RunOptions, compare, get_scenario
from deepc_casadi.experiments.commands import ONLINE_EVERY, online_policy
from deepc_casadi.experiments.tasks import tuner_seed
from deepc_casadi.presets import RECOMMENDED_LTI


def read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def small():
    """plant_change on 150 data samples, the change at step 150, 260 steps, an ℓ2 controller."""
    sc = get_scenario("plant_change")
    return dataclasses.replace(
        sc,
        name="pc_small",
        data=dict(T=150, variance=1e-3),
        plant_options=dict(sc.plant_options, change_step=150),
        steps=260,
        controller=dict(RECOMMENDED_LTI, reg_g="l2", lambda_g=1.0),
    )


def _direct(sc, data):
    """The fixed tuner's closed loop, built and run here (seed 0, data set 1)."""
    from deepc_casadi.experiments.registry import BUILTIN, TunerContext

    ctrl = sc.make_controller(1)
    tuner = BUILTIN["fixed"].build(TunerContext(sc, ctrl, tuner_seed(0), {}))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(
            sc.make_plant(), ctrl, tuner, steps=sc.steps, reference=sc.reference,
            noise=sc.make_noise(), x0=sc.initial_state(), seed=0,
            control_start=sc.control_start, data=data,
        )  # fmt: skip


def test_data_both_runs_every_tuner_both_ways(small, tmp_path):
    out = tmp_path / "both"
    path = compare(small, ("fixed",), RunOptions(out=str(out), size="quick", data="both"))
    runs = read(out / "runs.csv")
    assert [(r["tuner"], r["data"]) for r in runs] == [("fixed", "fixed"), ("fixed", "online")]
    fixed_run, online_run = runs
    on = _direct(small, online_policy(small, 0))
    off = _direct(small, None)
    # the first update once the run holds T = 150 samples, then every ONLINE_EVERY steps
    made = [e for e in on.data_updates if e.updated]
    assert made and made[0].step == 149
    assert np.all(np.diff([e.step for e in on.data_updates]) == ONLINE_EVERY)
    assert int(online_run["data_updates"]) == len(made) and int(fixed_run["data_updates"]) == 0
    assert int(online_run["data_refused"]) == len(on.data_updates) - len(made)
    rows = read(out / "results.csv")
    for mode, res in (("fixed", off), ("online", on)):
        mine = [r for r in rows if r["data"] == mode]
        assert len(mine) == small.steps
        y = np.array([[float(r["y1"]), float(r["y2"])] for r in mine])
        u = np.array([[float(r["u1"]), float(r["u2"])] for r in mine])
        np.testing.assert_allclose(y, res.y, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(u, res.u, rtol=1e-9, atol=1e-12)
    # the online data change the inputs (the probe from the start, the data from step 150)
    assert not np.allclose(on.u[small.control_start :], off.u[small.control_start :])
    text = path.read_text()
    assert "data `both`" in text and "## Online against fixed data" in text
    section = text.split("## Online against fixed data")[1]
    line = next(ln for ln in section.splitlines() if ln.startswith("| fixed λ_g = 1 |"))
    assert f"| {len(made)} (0) |" in line
    # the paired difference of the tail RMS, by hand from the two rows
    d = float(online_run["tail_rms"]) - float(fixed_run["tail_rms"])
    assert f"{d:+.3g}" in line


def test_data_online_alone_keeps_the_tuner_names(small, tmp_path):
    out = tmp_path / "on"
    path = compare(small, ("fixed",), RunOptions(out=str(out), size="quick", data="online"))
    runs = read(out / "runs.csv")
    assert [(r["tuner"], r["data"]) for r in runs] == [("fixed", "online")]
    assert int(runs[0]["data_updates"]) > 0
    assert "data `online`" in path.read_text()
    assert "## Online against fixed data" not in path.read_text()


def test_default_is_fixed_data(small, tmp_path):
    out = tmp_path / "off"
    compare(small, ("fixed",), RunOptions(out=str(out), size="quick"), plots=False)
    runs = read(out / "runs.csv")
    assert [(r["tuner"], r["data"], r["data_updates"]) for r in runs] == [("fixed", "fixed", "0")]


def test_bad_data_mode_names_the_option(tmp_path, capsys):
    with pytest.raises(ValueError, match="--data must be one of fixed, online, both"):
        RunOptions(data="adaptive")
    with pytest.raises(SystemExit):
        main(["compare", "--data", "adaptive", "--out", str(tmp_path / "x")])
    assert "--data" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_online_policy_defaults_follow_the_scenario():
    sc = get_scenario("plant_change")
    pol = online_policy(sc, 3)
    assert pol.every == ONLINE_EVERY and pol.window is None and pol.min_rank_margin == 0.0
    assert pol.probe == pytest.approx(np.sqrt(1e-3) / 3)
    assert online_policy(sc, 3) == pol and online_policy(sc, 4).seed != pol.seed
    spring = get_scenario("spring_change")
    assert online_policy(spring, 0).probe == pytest.approx(0.7 / np.sqrt(3) / 3)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["plant_change", "spring_change"])
def test_cli_data_online_on_the_change_scenarios(scenario, tmp_path):
    out = tmp_path / scenario
    argv = ["compare", "--scenario", scenario, "--quick", "--quiet", "--tuners", "fixed"]
    steps = ["--steps", "640"] if scenario == "plant_change" else []
    assert main([*argv, *steps, "--data", "online", "--out", str(out)]) == 0
    runs = read(out / "runs.csv")
    assert {r["data"] for r in runs} == {"online"}
    updates = int(runs[0]["data_updates"])
    # plant_change: 600 data samples, updates at steps 599, 609, ..., 639; spring_change's
    # 60 quick steps are fewer than its 400 data samples: no update
    assert updates == (5 if scenario == "plant_change" else 0)
    assert "data `online`" in (out / "summary.md").read_text()
