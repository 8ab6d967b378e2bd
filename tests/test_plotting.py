"""SimulationResult.plot(): what is drawn is the run's data, panels and marks as documented."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from deepc_casadi import SimulationResult, simulate  # noqa: E402
from deepc_casadi.plotting import fallback_intervals  # noqa: E402


def _result(steps=20, dt=0.1, lam=None, status=None, control_start=2) -> SimulationResult:
    """A synthetic run: every array distinct, so a swapped or shifted line shows."""
    rng = np.random.default_rng(3)
    y = rng.normal(size=(steps, 2))
    lam_g = np.full(steps, np.nan)
    lam_g[control_start:] = 0.03 if lam is None else lam[control_start:]
    if status is None:
        status = ["open-loop"] * control_start + ["solved"] * (steps - control_start)
    return SimulationResult(
        time=np.arange(steps) * dt,
        y=y,
        y_true=y - 0.01,
        x=np.zeros((steps + 1, 2)),
        u=rng.normal(size=(steps, 2)),
        r=rng.normal(size=(steps, 2)),
        lambda_g=lam_g,
        solve_time=np.full(steps, 1e-4),
        status=status,
        stage_cost=np.zeros(steps),
        control_start=control_start,
    )


def _lines(ax, prefix):
    return {ln.get_label(): ln for ln in ax.get_lines() if ln.get_label().startswith(prefix)}


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def test_lines_are_the_runs_outputs_references_and_inputs():
    res = _result()
    fig = res.plot()
    ax_y, ax_u = fig.axes
    ys, rs = _lines(ax_y, "$y"), _lines(ax_y, "$r")
    assert sorted(ys) == ["$y_{1}$", "$y_{2}$"] and sorted(rs) == ["$r_{1}$", "$r_{2}$"]
    for i in range(2):
        np.testing.assert_array_equal(ys[f"$y_{{{i + 1}}}$"].get_xdata(), res.time)
        np.testing.assert_array_equal(ys[f"$y_{{{i + 1}}}$"].get_ydata(), res.y[:, i])
        np.testing.assert_array_equal(rs[f"$r_{{{i + 1}}}$"].get_ydata(), res.r[:, i])
        # a reference has its output's colour
        assert rs[f"$r_{{{i + 1}}}$"].get_color() == ys[f"$y_{{{i + 1}}}$"].get_color()
        u_line = _lines(ax_u, "$u")[f"$u_{{{i + 1}}}$"]
        # a zero-order hold: each input held over its sample
        assert u_line.get_drawstyle() == "steps-post"
        np.testing.assert_array_equal(u_line.get_ydata(), res.u[:, i])
    assert ax_u.get_xlabel() == "time [s]"


def test_lambda_g_panel_only_when_a_tuner_moved_it():
    constant = _result()
    fig = constant.plot()
    assert len(fig.axes) == 2 and "0.03" in fig.get_suptitle()
    lam = np.geomspace(1e-3, 1e-1, 20)
    tuned = _result(lam=lam)
    fig = tuned.plot()
    assert len(fig.axes) == 3
    (line,) = _lines(fig.axes[2], r"$\lambda_g$").values()
    np.testing.assert_array_equal(line.get_ydata()[2:], lam[2:])
    assert np.isnan(line.get_ydata()[:2]).all()  # not controlling yet
    assert fig.axes[2].get_yscale() == "log"
    # forced either way
    assert len(tuned.plot(lambda_g=False).axes) == 2
    assert len(constant.plot(lambda_g=True).axes) == 3


def test_fallback_steps_are_shaded_on_every_panel():
    status = ["open-loop"] * 2 + ["solved"] * 18
    for t in (5, 6, 7, 12):
        status[t] = "inaccurate: injected -> fallback"
    res = _result(status=status)
    fig = res.plot()
    dt = 0.1
    expect = [(0.5, 0.8), (1.2, 1.3)]  # steps 5-7 and 12, each held for one sample
    for ax in fig.axes:
        spans = [
            p for p in ax.patches if p.get_facecolor()[:3] == matplotlib.colors.to_rgb("tab:red")
        ]
        got = sorted((p.get_x(), p.get_x() + p.get_width()) for p in spans)
        np.testing.assert_allclose(got, expect, atol=1e-12)
    labels = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert labels.count("fallback input") == 1
    assert f"{res.n_failed} of 18 controlled steps not solved" in fig.get_suptitle()
    assert res.n_failed == 4 and res.time[1] == dt


def test_fallback_intervals_against_a_loop():
    rng = np.random.default_rng(0)
    for _ in range(50):
        f = rng.random(30) < 0.4
        time = np.arange(30) * 0.25
        spans = fallback_intervals(f, time, 0.25)
        covered = np.zeros(30, bool)
        for a, b in spans:
            idx = np.flatnonzero((time >= a - 1e-12) & (time < b - 1e-12))
            assert f[idx].all()
            covered[idx] = True
        np.testing.assert_array_equal(covered, f)
        # maximal runs: no two spans touch
        assert all(b1 < a2 for (_, b1), (a2, _) in zip(spans, spans[1:], strict=False))


def test_given_axes_are_drawn_into_and_checked():
    res = _result()
    fig, axes = plt.subplots(2, 1)
    assert res.plot(axes) is fig
    assert len(_lines(axes[0], "$y")) == 2 and len(_lines(axes[1], "$u")) == 2
    with pytest.raises(ValueError, match="axes must hold 3 matplotlib Axes"):
        res.plot(axes, lambda_g=True)
    assert res.plot(title="").get_suptitle() == ""
    assert res.plot(title="my run").get_suptitle() == "my run"


def test_a_real_run_plots(paper_data):
    from deepc_casadi import DeePC
    from deepc_casadi.presets import RECOMMENDED_LTI

    plant, u, y = paper_data
    res = simulate(plant, DeePC(u, y, **RECOMMENDED_LTI), steps=30, x0=[0.05, 0.0])
    fig = res.plot()
    ax_y = fig.axes[0]
    np.testing.assert_array_equal(_lines(ax_y, "$y")["$y_{1}$"].get_ydata(), res.y[:, 0])
    # the dotted line where the controller started
    vlines = [ln for ln in ax_y.get_lines() if ln.get_linestyle() == ":"]
    assert len(vlines) == 1 and vlines[0].get_xdata()[0] == res.time[res.control_start]
