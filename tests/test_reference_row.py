"""The model-based reference row of ``compare``: MPC with the true model, checked against
the condensed least-squares / cvxpy MPC of tests/reference.py, and shown in the table and
in J.png."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from deepc_casadi.cli import main
from deepc_casadi.experiments import get_scenario
from deepc_casadi.experiments.model_mpc import ModelMPC

from reference import mpc_reference


def _window(plant, Ti, rng, x_scale):
    """T_ini noise-free samples from a random state; returns (u_ini, y_ini, x_t)."""
    A, B, C, D = plant.matrices
    x = rng.normal(scale=x_scale, size=A.shape[0])
    us, ys = [], []
    for _ in range(Ti):
        u = rng.normal(scale=0.05, size=B.shape[1])
        ys.append(C @ x + D @ u)
        us.append(u)
        x = A @ x + B @ u
    return np.array(us), np.array(ys), x


@pytest.mark.parametrize("name, x_scale", [("gaussian", 0.05), ("spring", 2.0)])
def test_model_mpc_plan_equals_the_reference_mpc(name, x_scale):
    """Unbounded (paper's 2×2) and input-bounded (the spring, ±0.7): the state estimated
    from an exact window is the true one, and the plan is the independent reference's."""
    sc = get_scenario(name)
    ctrl = sc.make_controller(1)
    plant = sc.make_plant()
    spec = ctrl.spec
    mpc = ModelMPC(plant.matrices, spec)
    rng = np.random.default_rng(4)
    A, B, C, D = plant.matrices
    for _ in range(3):
        u_ini, y_ini, x_t = _window(plant, spec.T_ini, rng, x_scale)
        np.testing.assert_allclose(mpc.estimate_state(u_ini, y_ini), x_t, atol=1e-8)
        r = rng.normal(scale=0.1, size=(spec.N, spec.p))
        u0 = mpc.make_step(u_ini, y_ini, r)
        assert mpc.last_step_status == "solved"
        bounds = {}
        if np.isfinite(spec.u_max).any():
            bounds = dict(u_min=spec.u_min, u_max=spec.u_max)
        ref = mpc_reference(A, B, C, D, x_t, spec.N, r, spec.Q, spec.R, **bounds)
        np.testing.assert_allclose(mpc.last_solution.u, ref["u"], atol=1e-6)
        np.testing.assert_allclose(u0, ref["u"][0], atol=1e-6)
        np.testing.assert_allclose(mpc.last_solution.y, ref["y"], atol=1e-6)


def test_reference_row_in_the_table_and_the_plot(tmp_path, monkeypatch):
    from deepc_casadi.experiments import plots

    figures = {}
    real = plots.save_figure

    def keep(fig, path):
        figures[path.name] = [
            t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()
        ]
        return real(fig, path)

    monkeypatch.setattr(plots, "save_figure", keep)
    out = tmp_path / "o"
    argv = ["compare", "--tuners", "fixed", "--reference", "mpc", "--quick", "--quiet"]
    assert main([*argv, "--steps", "200", "--seeds", "1", "--out", str(out)]) == 0
    text = (out / "summary.md").read_text()
    assert "| MPC, true model (reference) |" in text
    assert "Distance to the model-based reference" in text
    # not ranked with the tuners: the only tuner is the best
    assert "Lowest mean J: **fixed λ_g = 0.03**" in text
    with open(out / "results.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["tuner"] == "mpc_reference"]
    assert len(rows) == 200 and all(r["status"] in ("open-loop", "solved") for r in rows)
    assert "MPC, true model (reference)" in figures["J.png"]


def test_reference_needs_matrices_and_a_known_name(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["compare", "--reference", "lqr", "--quiet", "--out", str(tmp_path / "x")])
    assert "invalid choice: 'lqr'" in capsys.readouterr().err
    from deepc_casadi.experiments import compare

    with pytest.raises(ValueError, match="--reference must be mpc"):
        compare("gaussian", ("fixed",), reference="lqr")
    assert not (tmp_path / "x").exists()
