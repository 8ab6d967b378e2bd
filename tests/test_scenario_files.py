"""Scenarios from TOML files: ``compare --scenario file.toml``, and errors that name the key."""

from __future__ import annotations

import csv

import pytest

from deepc_casadi.cli import main
from deepc_casadi.experiments import ScenarioFileError, get_scenario, load_scenario

# the paper's Gaussian scenario written out by hand: the plant by its matrices
PAPER_AS_TOML = """
name = "paper_by_hand"
steps = 100
x0 = [0.0, 0.0]

[plant]
A = [[0.49, 4.0], [-0.066, 1.5]]
B = [[0.01, 0.0], [0.0, 0.01]]
C = [[1.0, 0.0], [0.0, 1.0]]
dt = 0.01

[data]
T = 600
variance = 1e-3
noise = "gaussian"
noise_variance = 1e-6

[noise]
kind = "gaussian"
variance = 1e-6
change_time = 6.0

[controller]
preset = "paper"

[tuners]
hanke_ref = [1.0, 0.5]
"""


def _u(path):
    with open(path, newline="") as fh:
        return [
            (r["tuner"], r["seed"], r["u1"], r["u2"], r["lambda_g"]) for r in csv.DictReader(fh)
        ]


def test_a_toml_scenario_runs_and_equals_the_builtin_one(tmp_path):
    """The paper's scenario rewritten as a TOML file (matrices, data, noise, preset) gives
    the same closed loops, to the bit, as the built-in ``gaussian`` scenario."""
    toml = tmp_path / "paper.toml"
    toml.write_text(PAPER_AS_TOML)
    sc = load_scenario(toml)
    ref = get_scenario("gaussian")
    assert sc.dt == ref.dt and sc.noise == ref.noise and sc.controller == ref.controller
    common = ["--tuners", "fixed,hanke", "--quick", "--quiet", "--steps", "100", "--seeds", "1"]
    assert main(["compare", "--scenario", str(toml), *common, "--out", str(tmp_path / "a")]) == 0
    assert main(["compare", "--scenario", "gaussian", *common, "--out", str(tmp_path / "b")]) == 0
    a, b = _u(tmp_path / "a" / "results.csv"), _u(tmp_path / "b" / "results.csv")
    assert len(a) == 200 and a == b
    assert "scenario `paper_by_hand`" in (tmp_path / "a" / "summary.md").read_text()


def test_plant_from_a_function_reference_and_a_reference_signal(tmp_path, monkeypatch):
    (tmp_path / "myplant.py").write_text(
        "from plants import from_matrices\n"
        "def make():\n"
        "    return from_matrices([[0.9]], [[0.1]], [[1.0]], dt=0.05, name='first_order')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    toml = tmp_path / "fo.toml"
    toml.write_text(
        'steps = 150\nreference = [0.5]\nwindow = 20\n[plant]\nfunction = "myplant:make"\n'
        "[data]\nT = 120\n[controller]\nT_ini = 2\nhorizon = 8\nQ = 10.0\nR = 0.1\n"
        'reg_g = "l2"\nreg_y = "l2"\nlambda_g = 1e-3\n[budgets]\nsarsa = 25\n'
    )
    sc = load_scenario(toml)
    assert sc.name == "fo" and sc.dt == 0.05 and sc.budgets["sarsa"]["quick"] == 25
    out = tmp_path / "o"
    argv = ["compare", "--scenario", str(toml), "--tuners", "fixed", "--quick", "--quiet"]
    assert main([*argv, "--out", str(out)]) == 0
    with open(out / "results.csv", newline="") as fh:
        y = [float(r["y1"]) for r in csv.DictReader(fh)]
    # a tracking controller: the output ends near the reference 0.5
    assert abs(sum(y[-20:]) / 20 - 0.5) < 0.05


@pytest.mark.parametrize(
    "text, key",
    [
        ("steps = 100\n[plant]\nB = [[1.0]]\nC = [[1.0]]\ndt = 0.1\n", "plant.A"),
        ('[plant]\nfunction = "nosuch_mod_q:f"\n', "plant"),
        ("[plant]\nA = [[1.0]]\nB = [[1.0]]\nC = [[1.0]]\ndt = -1\n", "plant.dt"),
        ("colour = 3\n", "colour"),
        (
            "[plant]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\ndt = 0.1\n[noise]\nvar = 1\n",
            "noise.var",
        ),
        (
            "[plant]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\ndt = 0.1\n[noise]\nvariance = -1\n",
            "noise.variance",
        ),
        (
            "[plant]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\ndt = 0.1\n[controller]\nhorizn = 3\n",
            "controller.horizn",
        ),
        (
            "[plant]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\ndt = 0.1\n[budgets]\nsarsa = 0\n",
            "budgets.sarsa",
        ),
        (
            "reference = [1, 2]\n[plant]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\ndt = 0.1\n",
            "reference",
        ),
        ("steps = 10\n[plant]\nA = [[0.5]]\nB = [[1.0]]\nC = [[1.0]]\ndt = 0.1\n", "steps"),
        ("[plant\n", "not valid TOML"),
    ],
)
def test_errors_name_the_key(tmp_path, text, key, capsys):
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    with pytest.raises(ScenarioFileError, match=key.replace(".", r"\.")):
        load_scenario(toml)
    # the command line: one line, no traceback, no output folder
    out = tmp_path / "never"
    assert main(["compare", "--scenario", str(toml), "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert key in err and len(err.strip().splitlines()) == 1 and not out.exists()
