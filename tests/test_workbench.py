"""Smaller promises of the workbench: a light ``import plants`` and the plans plot."""

from __future__ import annotations

import subprocess
import sys

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
import pytest  # noqa: E402


def test_import_plants_leaves_python_control_and_scipy_unloaded():
    """python-control pulls in scipy.signal (over a second); ``import plants`` must not (the
    check is on the modules loaded, not a clock, so load on the machine cannot decide it)."""
    code = (
        "import sys, plants; "
        "print(sorted(m for m in ('control', 'scipy.signal', 'scipy.linalg') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_lazy_imports_still_work():
    import control

    from plants import from_statespace, paper_lti

    p = from_statespace(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), dt=0.1)
    assert float(p.matrices[0][0, 0]) == pytest.approx(np.exp(-0.1))
    assert paper_lti().nx == 2


@pytest.fixture(scope="module")
def run_with_plans():
    from deepc_casadi import DeePC, simulate
    from deepc_casadi.presets import RECOMMENDED_LTI
    from plants import GaussianNoise, collect_data, paper_lti

    plant = paper_lti()
    u, y = collect_data(plant, T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    ctrl = DeePC(u, y, **RECOMMENDED_LTI)
    sols = {}
    res = simulate(
        plant,
        ctrl,
        steps=40,
        x0=[0.05, 0.0],
        keep_plans=True,
        callback=lambda t, sol: sols.__setitem__(t, sol),
    )
    return res, sols, ctrl


def test_plans_are_recorded_only_when_asked(run_with_plans):
    res, sols, ctrl = run_with_plans
    N = ctrl.horizon
    assert res.y_plan.shape == (40, N, 2) and res.u_plan.shape == (40, N, 2)
    for t in range(40):
        if t in sols and sols[t].status == "solved":
            np.testing.assert_array_equal(res.y_plan[t], sols[t].y)
            np.testing.assert_array_equal(res.u_plan[t], sols[t].u)
        else:
            assert np.all(np.isnan(res.y_plan[t]))
    # the plan's first input is the one applied (no saturation on this plant)
    t = max(sols)
    np.testing.assert_allclose(res.u_plan[t, 0], res.u[t])
    from deepc_casadi import simulate
    from plants import paper_lti

    ctrl.reset()
    plain = simulate(paper_lti(), ctrl, steps=5, x0=[0.05, 0.0])
    assert plain.y_plan is None and plain.u_plan is None
    with pytest.raises(ValueError, match="keep_plans=True"):
        plain.plot(predictions=True)
    with pytest.raises(TypeError, match="keep_plans"):
        simulate(paper_lti(), ctrl, steps=5, keep_plans=1)


def test_predictions_plot_draws_the_plans_at_their_times(run_with_plans):
    import matplotlib.pyplot as plt

    from deepc_casadi.plotting import MAX_PLANS, plan_steps

    res, _, ctrl = run_with_plans
    fig = res.plot(predictions=True)
    ax_y = fig.axes[0]
    steps = plan_steps(res.y_plan)
    assert 0 < len(steps) <= MAX_PLANS
    dt = res.time[1] - res.time[0]
    N = ctrl.horizon
    # every drawn plan of y1: x = its step's times, y = the recorded prediction
    drawn = [ln for ln in ax_y.get_lines() if len(ln.get_xdata()) == N and ln.get_alpha() == 0.45]
    assert len(drawn) == 2 * len(steps)
    first = drawn[0]
    np.testing.assert_allclose(first.get_xdata(), (steps[0] + np.arange(N)) * dt)
    np.testing.assert_allclose(first.get_ydata(), res.y_plan[steps[0], :, 0])
    assert "plans" in [t.get_text() for t in ax_y.get_legend().get_texts()]
    plt.close(fig)
    # without predictions: no plan lines
    fig = res.plot()
    assert not [ln for ln in fig.axes[0].get_lines() if ln.get_alpha() == 0.45]
    plt.close(fig)


def test_plan_steps_spreads_over_the_solved_steps():
    from deepc_casadi.plotting import plan_steps

    y = np.zeros((100, 3, 1))
    y[:10] = np.nan
    s = plan_steps(y, most=10)
    assert s[0] == 10 and s[-1] == 99 and len(s) == 10 and np.all(np.diff(s) > 0)
