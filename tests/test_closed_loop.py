"""Closed-loop runs: the paper's settings on paper_lti (2200 steps) and the triple-mass-spring.

Numbers and the choice of scenarios: docs/closed_loop.md (reproduced by
benchmarks/closed_loop_study.py). Nothing here is timing-based.
"""

import numpy as np
import pytest

from deepc_casadi import DeePC, simulate
from deepc_casadi.presets import FIEDLER_SPRING
from plants import GaussianNoise, collect_data, triple_mass_spring

PAPER = dict(T_ini=2, horizon=12, Q=100.0, R=1.0, lambda_g=0.03, reg_g="l1")
RECOMMENDED = dict(T_ini=2, horizon=12, Q=100.0, R=10.0, lambda_g=1e6, reg_g="projection")
OFFSET_X0 = [0.05, 0.0]  # small initial offset, reference 0 (docs/closed_loop.md, "offset")
STEPS = 2200  # the paper's runs: 22 s at dt = 0.01 s
OPEN_LOOP_PEAK = 0.27  # max |y| of the open loop (u = 0) from OFFSET_X0 over 2200 steps


def _fallbacks(res, steps):
    """Every step is accounted for: open loop before the controller starts, then each
    controller call is either "solved" (passed every check of DeePC.solve) or an explicit,
    labelled fallback. Returns the number of fallbacks."""
    assert len(res.status) == steps
    start = res.control_start
    assert all(s == "open-loop" for s in res.status[:start])
    controlled = res.status[start:]
    fallbacks = [s for s in controlled if s != "solved"]
    assert all(s.endswith("-> fallback") for s in fallbacks), set(fallbacks)
    assert res.n_failed == len(fallbacks)
    assert np.all(np.isfinite(res.solve_time[start:]))
    return len(fallbacks)


@pytest.mark.slow
def test_paper_settings_2200_steps_checked_and_bounded(paper_data, record_property):
    """The paper's settings (data u ~ N(0, 1e-3), noise N(0, 1e-6), T = 600, T_ini = 2,
    N = 12, Q = 100, R = 1, λ_g = 0.03, ℓ1) for 2200 steps from a small offset.

    This does *not* regulate: the loop drifts into a spurious equilibrium where the held input
    (≈ (0.13, -0.66)) keeps the plant at its steady state |y1| ≈ 3 while the regularised
    predictor claims y returns to 0 at once (docs/closed_loop.md). What is asserted is what
    the issue asks: every step checked and the outputs bounded. The bound 10 is about twice
    the largest peak measured for four independent data sets (4.6 - 5.5, the first overshoot
    into the drift) — loose, but a diverging loop fails it at once (reg_g="l2",
    λ_g = 1e-2 on the same data reaches |y| ≈ 6000 within 400 steps) — together with "no
    growth": the second half never exceeds the first.
    """
    plant, u, y = paper_data
    ctrl = DeePC(u, y, **PAPER)
    res = simulate(
        plant, ctrl, steps=STEPS, reference=0.0, noise=GaussianNoise(1e-6), x0=OFFSET_X0, seed=2
    )
    n_fb = _fallbacks(res, STEPS)
    record_property("fallbacks", n_fb)
    record_property("max_abs_y", float(np.abs(res.y).max()))
    print(f"paper settings, 2200 steps: {n_fb} fallbacks, max|y| = {np.abs(res.y).max():.3g}")
    assert n_fb <= 0.01 * STEPS  # measured: 0
    assert np.all(np.isfinite(res.y)) and np.all(np.isfinite(res.u))
    assert np.abs(res.y).max() < 10.0
    half = STEPS // 2
    assert np.abs(res.y_true[half:]).max() <= np.abs(res.y_true[:half]).max()
    assert np.abs(res.u).max() < 2.0


def test_recommended_settings_regulate_paper_lti(paper_data, record_property):
    """Same data, same scenario, the settings docs/closed_loop.md recommends (projection
    regulariser λ_g = 1e6, R = 10): the offset is removed and the plant then stays at the
    noise level, far below the open loop (which still rings at ~0.1 after 22 s)."""
    plant, u, y = paper_data
    ctrl = DeePC(u, y, **RECOMMENDED)
    res = simulate(
        plant, ctrl, steps=STEPS, reference=0.0, noise=GaussianNoise(1e-6), x0=OFFSET_X0, seed=2
    )
    n_fb = _fallbacks(res, STEPS)
    record_property("fallbacks", n_fb)
    assert n_fb <= 0.01 * STEPS  # measured: 0
    tail = np.sqrt(np.mean(res.y_true[-500:] ** 2))
    assert tail < 3e-3  # measured 1.0e-3 with output-noise std 1e-3
    assert np.abs(res.y_true[200:]).max() < 0.2 * OPEN_LOOP_PEAK
    assert np.abs(res.y).max() <= 0.06  # the initial 0.05 (+ noise), no overshoot beyond it


def _spring_data():
    """The spring and 400 samples of uniform excitation in ±0.7 from rest, noise 2.5e-9."""
    plant = triple_mass_spring()
    u, y = collect_data(
        plant,
        T=400,
        excitation="uniform",
        variance=0.7**2 / 3,
        noise=GaussianNoise(2.5e-9),
        x0=np.zeros(plant.nx),
        seed=11,
    )
    return plant, u, y


def test_triple_mass_spring_discs_to_rest_within_input_bounds(record_property):
    """Discs from 10 rad to rest with the motors bounded to |u| <= 0.7 (Fiedler & Lucia's
    T_ini = 4, N = 40, Q = I, R = 0.1 I, ℓ2 λ_g = 1, ℓ2 λ_y = 1e4). Data: 400 samples from rest,
    uniform excitation on [-0.7, 0.7], output noise variance 2.5e-9. Open loop the discs are
    still at 0.5 rad after 15 s; here they are within 0.05 rad from ~7 s on."""
    plant, u, y = _spring_data()
    assert np.abs(u).max() <= 0.7
    ctrl = DeePC(u, y, **FIEDLER_SPRING)  # T_ini=4, N=40, Q=1, R=0.1, l2 λ_g=1, |u| <= 0.7
    steps = 150  # 15 s
    # the paper starts control at t = 0.3 s (3 samples); with T_ini = 4 it can start at 4 only
    with pytest.warns(UserWarning, match="control_start=3 is shorter than T_ini=4"):
        res = simulate(
            plant,
            ctrl,
            steps=steps,
            reference=0.0,
            noise=GaussianNoise(2.5e-9),
            seed=12,
            control_start=3,
        )
    n_fb = _fallbacks(res, steps)
    record_property("fallbacks", n_fb)
    assert n_fb <= 2  # measured: 0
    assert np.allclose(res.y_true[0], 10.0)
    assert np.abs(res.u).max() <= 0.7 + 1e-9
    assert np.abs(res.u).max() > 0.69  # the bounds are active: this is not a trivial run
    # at rest: every disc within 0.05 rad over the last 5 s, and nearly still at the end
    assert np.abs(res.y_true[-50:]).max() < 0.05
    assert np.abs(res.y[-1]).max() < 0.05
    assert np.abs(res.x[-1, 3:6]).max() < 0.05  # disc velocities [rad/s]


@pytest.mark.slow
def test_triple_mass_spring_tiny_lambda_g_answered_by_daqp_itself():
    """At the λ_g Hanke-Raus picks on the spring (5.6e-8, Hessian condition ~2e11) DAQP used
    to fail every step it was called on: its own Cholesky of the Hessian broke down, or, with
    proximal iterations, it ran into its iteration limit after ~130 ms. In the backend's
    factored variables it answers, and the answers are the optimum (cvxpy)."""
    from reference import reference_deepc

    plant, u, y = _spring_data()
    kw = dict(FIEDLER_SPRING, lambda_g=5.56e-8)
    ctrl = DeePC(u, y, **kw, solver="daqp", fallback_solver=None)
    ctrl.reuse_active_set = False  # every step through DAQP
    steps = []
    solve = ctrl.solve

    def recording(u_ini, y_ini, y_ref, **k):
        sol = solve(u_ini, y_ini, y_ref, **k)
        steps.append((np.array(u_ini), np.array(y_ini), sol))
        return sol

    ctrl.solve = recording
    res = simulate(plant, ctrl, steps=24, reference=0.0, noise=GaussianNoise(2.5e-9), seed=12)
    assert len(steps) == 20 and res.n_failed == 0, [s.status for *_, s in steps]
    assert all(s.info["solver"] == "daqp" for *_, s in steps)
    for u_ini, y_ini, sol in steps[::6]:
        ref = reference_deepc(u, y, 4, 40, u_ini, y_ini, np.zeros(3), **_without_horizon(kw))
        assert sol.cost == pytest.approx(ref["cost"], rel=1e-6)


def _without_horizon(kw: dict) -> dict:
    return {k: v for k, v in kw.items() if k not in ("T_ini", "horizon")}
