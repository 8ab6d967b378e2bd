"""simulate(): timeline, tuner calls, fallbacks — against an independent numpy loop."""

import contextlib
import dataclasses
import re
import warnings

import numpy as np
import pytest

from deepc_casadi import DeePC, Tuner, simulate
from plants import GaussianNoise, collect_data, paper_lti


@pytest.fixture(scope="module")
def sim_setup():
    """The plant, its data and a bounded ℓ2 controller (shared: tests restore what they patch)."""
    plant = paper_lti()
    u, y = collect_data(plant, T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=4)
    ctrl = DeePC(
        u, y, T_ini=2, horizon=12, reg_g="l2", reg_y="l2", lambda_g=1e-2, u_min=-0.5, u_max=0.5
    )
    return plant, u, y, ctrl


@pytest.fixture(scope="module")
def setup(sim_setup):
    plant, _, _, ctrl = sim_setup
    return plant, ctrl


class RecordingTuner:
    def __init__(self):
        self.calls = []

    def reset(self):
        self.calls.clear()

    def propose(self, t, history):
        self.calls.append(("propose", t, history.t))
        assert np.all(np.isfinite(history.y[:t]))
        return 0.01 + 0.001 * (t % 3)

    def observe(self, t, history):
        self.calls.append(("observe", t, history.t))


def test_plant_trajectory_matches_numpy_loop(setup):
    plant, ctrl = setup
    A, B, C, _ = plant.matrices
    res = simulate(
        plant,
        ctrl,
        steps=60,
        reference=[0.01, 0.0],
        noise=GaussianNoise(1e-6),
        x0=[0.02, 0.001],
        seed=3,
        control_start=5,
    )
    x = np.array([0.02, 0.001])
    for t in range(60):
        np.testing.assert_allclose(res.y_true[t], C @ x, atol=1e-15)
        x = A @ x + B @ res.u[t]
    np.testing.assert_allclose(res.x[-1], x, atol=1e-14)
    # noise is additive on the measurement only, and reproducible from the seed
    v = GaussianNoise(1e-6).sample(60, 2, plant.dt, np.random.default_rng(3))
    np.testing.assert_allclose(res.y - res.y_true, v, atol=1e-15)
    assert res.status[:5] == ["open-loop"] * 5 and np.all(res.u[:5] == 0)
    assert all(s == "solved" for s in res.status[5:])
    assert np.all(np.abs(res.u) <= 0.5 + 1e-12)


def test_controller_sees_the_coulson_window(setup):
    plant, ctrl = setup
    seen = []
    orig = ctrl.solve

    def spy(u_ini, y_ini, y_ref, **kw):
        seen.append((np.array(u_ini), np.array(y_ini), np.array(y_ref)))
        return orig(u_ini, y_ini, y_ref, **kw)

    ctrl.solve = spy
    try:
        res = simulate(plant, ctrl, steps=12, reference=lambda t: [t, 0.0], x0=[0.01, 0.0])
    finally:
        del ctrl.solve
    t = 7
    u_ini, y_ini, y_ref = seen[t - 2]
    np.testing.assert_array_equal(u_ini, res.u[t - 2 : t])
    np.testing.assert_array_equal(y_ini, res.y[t - 2 : t])
    np.testing.assert_allclose(y_ref[:, 0], (t + np.arange(12)) * plant.dt)


def test_tuner_call_order_and_lambda_record(setup):
    plant, ctrl = setup
    tuner = RecordingTuner()
    assert isinstance(tuner, Tuner)
    res = simulate(plant, ctrl, tuner, steps=10, reference=[0.0, 0.0], x0=[0.01, 0.0])
    # first controlled step is T_ini = 2; propose sees t samples, observe t + 1
    assert tuner.calls[:4] == [
        ("propose", 2, 2),
        ("observe", 2, 3),
        ("propose", 3, 3),
        ("observe", 3, 4),
    ]
    np.testing.assert_allclose(res.lambda_g[2:], [0.01 + 0.001 * (t % 3) for t in range(2, 10)])
    assert np.all(np.isnan(res.lambda_g[:2]))


@pytest.mark.parametrize(
    "value, shown", [(-1.0, "-1.0"), (None, "None"), ("0.1", "'0.1'"), (True, "True")]
)
def test_bad_tuner_value_is_refused(setup, value, shown):
    """A proposal that is not a finite number > 0 (also None, a numeric string or a bool,
    which used to raise a bare TypeError or be accepted) is refused, naming the step."""
    plant, ctrl = setup

    class Bad(RecordingTuner):
        def propose(self, t, history):
            return value

    with pytest.raises(ValueError, match=f"tuner proposed lambda_g = {re.escape(shown)} at step 2"):
        simulate(plant, ctrl, Bad(), steps=5)


def test_fallback_uses_shifted_previous_plan(setup):
    plant, ctrl = setup
    orig = ctrl.solve
    plans = {}

    def flaky(u_ini, y_ini, y_ref, **kw):
        sol = orig(u_ini, y_ini, y_ref, **kw)
        k = len(plans)
        plans[k] = sol.u.copy()
        if k in (3, 4):
            return dataclasses.replace(sol, status="inaccurate: injected")
        return sol

    ctrl.solve = flaky
    try:
        res = simulate(plant, ctrl, steps=12, reference=[0.02, 0.0], x0=[0.01, 0.0])
    finally:
        del ctrl.solve
    # controller call k happens at step t = k + 2
    assert res.status[5] == "inaccurate: injected -> fallback"
    np.testing.assert_allclose(res.u[5], np.clip(plans[2][1], -0.5, 0.5))
    np.testing.assert_allclose(res.u[6], np.clip(plans[2][2], -0.5, 0.5))
    assert res.status[7] == "solved" and res.n_failed == 2


def test_bad_arguments(setup):
    plant, ctrl = setup
    with pytest.raises(ValueError, match="steps must be"):
        simulate(plant, ctrl, steps=0)
    with pytest.raises(ValueError, match="reference must be"):
        simulate(plant, ctrl, steps=5, reference=np.zeros((5, 3)))


def test_plant_limits_saturate_and_are_counted(setup):
    plant, _ = setup
    u, y = collect_data(plant, T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=4)
    free = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", reg_y="l2", lambda_g=1e-2)
    limited = dataclasses.replace(
        plant, u_min=np.array([-0.05, -0.05]), u_max=np.array([0.05, 0.05])
    )
    res = simulate(limited, free, steps=30, reference=[0.02, 0.0], x0=[0.05, 0.0])
    assert np.all(np.abs(res.u) <= 0.05)
    assert res.info["saturated_steps"] > 0
    assert not res.fallback.any()


def test_short_control_start_warns(setup):
    plant, ctrl = setup
    with pytest.warns(UserWarning, match="control_start=1 is shorter than T_ini=2"):
        res = simulate(plant, ctrl, steps=5, control_start=1)
    assert res.control_start == 2


def test_sparse_step_outputs_are_read_densely():
    # x_next with a structural zero in front and y = x[2] (one nonzero of two outputs): a
    # CasADi buffer holds nonzeros only, which shifted the channels before the fix
    import casadi as ca

    from plants import Plant

    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    x_next = ca.vertcat(ca.SX(1, 1), 0.5 * x[1] + u[0], 0.9 * x[1] + 0.2 * x[2])
    y_out = ca.vertcat(ca.SX(1, 1), x[2])
    step = ca.Function("sparse_step", [x, u], [x_next, y_out])
    assert not step.sparsity_out(0).is_dense() and not step.sparsity_out(1).is_dense()
    plant = Plant(step, nx=3, nu=1, ny=2, dt=0.1)
    ud = np.random.default_rng(0).normal(size=(80, 1))
    yd = np.column_stack([np.zeros(80), np.random.default_rng(1).normal(size=80)])
    ctrl = DeePC(ud, yd, T_ini=3, horizon=5, reg_g="l2", reg_y="l2", lambda_g=1.0)
    res = simulate(plant, ctrl, steps=12, x0=[0.0, 1.0, 0.5], control_start=3)
    # the same dynamics written in numpy, driven by the inputs the loop applied
    xk = np.array([0.0, 1.0, 0.5])
    for t in range(12):
        np.testing.assert_allclose(res.y_true[t], [0.0, xk[2]], atol=1e-15)
        xk = np.array([0.0, 0.5 * xk[1] + res.u[t, 0], 0.9 * xk[1] + 0.2 * xk[2]])
        np.testing.assert_allclose(res.x[t + 1], xk, atol=1e-14)


@pytest.mark.parametrize("reference", [None, "0.1"])
def test_reference_of_the_wrong_type_is_a_type_error(setup, reference):
    plant, ctrl = setup
    with pytest.raises(TypeError, match="reference must be a scalar.*got (NoneType|str)"):
        simulate(plant, ctrl, steps=5, reference=reference)


def test_duck_typed_plant_x0(setup):
    plant, ctrl = setup

    class Duck:
        step, nx, nu, ny, dt = plant.step, 2, 2, 2, plant.dt

    duck = Duck()
    duck.x0 = None  # no initial state: zeros, as for Plant
    res = simulate(duck, ctrl, steps=4)
    np.testing.assert_array_equal(res.x[0], [0.0, 0.0])
    duck.x0 = [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match=r"plant.x0 must be a finite vector of length nx = 2"):
        simulate(duck, ctrl, steps=4)


def test_printed_result_counts_steps_and_failures(setup):
    """The repr gives the run's size and outcome, counted here from the arrays."""
    plant, ctrl = setup
    res = simulate(plant, ctrl, steps=15, reference=[0.02, 0.0], x0=[0.01, 0.0])
    text = repr(res)
    controlled = sum(s != "open-loop" for s in res.status)
    assert text.startswith(f"SimulationResult(steps=15, dt={plant.dt:g} s, control_start=2, ")
    assert f"not solved=0 of {controlled} controlled steps" in text and controlled == 13
    assert "y: (15, 2), u: (15, 2)" in text and "[" not in text


class LambdaYTuner(RecordingTuner):
    """Sets its optional lambda_y in propose (a different value at every step)."""

    lambda_y = None

    def propose(self, t, history):
        self.lambda_y = 10.0 * (t + 1)
        return super().propose(t, history)


def test_tuner_lambda_y_attribute_is_used_per_step(setup):
    plant, ctrl = setup
    seen = []
    kw = dict(steps=8, reference=[0.01, 0.0], x0=[0.01, 0.0])
    res = simulate(plant, ctrl, LambdaYTuner(), **kw, callback=lambda t, s: seen.append(s.lambda_y))
    assert seen == [10.0 * (t + 1) for t in range(2, 8)]
    # one step against a direct solve with those weights, on the run's own window
    direct = ctrl.solve(res.u[3:5], res.y[3:5], [0.01, 0.0], lambda_g=0.01 + 0.002, lambda_y=60.0)
    np.testing.assert_allclose(res.u[5], direct.u[0], atol=1e-12)
    # a tuner without the attribute (or with None) keeps the controller's own λ_y
    seen.clear()
    simulate(plant, ctrl, RecordingTuner(), **kw, callback=lambda t, s: seen.append(s.lambda_y))
    assert seen == [ctrl.lambda_y] * 6


@pytest.mark.parametrize(
    "value, shown", [(0.0, "0.0"), (float("nan"), "nan"), ("10", "'10'"), (True, "True")]
)
def test_bad_tuner_lambda_y_is_refused(setup, value, shown):
    plant, ctrl = setup

    class Bad(RecordingTuner):
        lambda_y = value

    with pytest.raises(ValueError, match=f"tuner.lambda_y = {re.escape(shown)} at step 2"):
        simulate(plant, ctrl, Bad(), steps=5)


def test_u_ref_is_time_indexed_like_the_reference(setup):
    """A (K, m) u_ref gives each solve its rows t .. t+N-1 (the last row held past the end), a
    callable is evaluated at t·dt, and stage_cost weighs u - u_ref."""
    plant, ctrl = setup
    N, steps = ctrl.horizon, 10
    seen = []
    orig = ctrl.solve

    def spy(u_ini, y_ini, y_ref, u_ref=None, **kw):
        seen.append(np.array(u_ref))
        return orig(u_ini, y_ini, y_ref, u_ref=u_ref, **kw)

    ur = np.column_stack([0.01 * np.arange(15), -0.02 * np.ones(15)])  # shorter than steps + N
    ctrl.solve = spy
    try:
        res = simulate(plant, ctrl, steps=steps, reference=[0.01, 0.0], u_ref=ur, x0=[0.01, 0.0])
        seen_array = list(seen)
        seen.clear()
        f = lambda time: [time, 0.5]  # noqa: E731
        simulate(plant, ctrl, steps=steps, u_ref=f, x0=[0.01, 0.0])
    finally:
        del ctrl.solve
    held = np.vstack([ur, np.repeat(ur[-1:], steps + N - 15, axis=0)])
    for t in range(2, steps):
        np.testing.assert_array_equal(seen_array[t - 2], held[t : t + N])
        np.testing.assert_allclose(seen[t - 2][:, 0], (t + np.arange(N)) * plant.dt)
        np.testing.assert_array_equal(seen[t - 2][:, 1], 0.5)
    Q, R = ctrl.spec.Q, ctrl.spec.R
    for t in range(steps):
        e, eu = res.y[t] - [0.01, 0.0], res.u[t] - ur[t]
        np.testing.assert_allclose(res.stage_cost[t], e @ Q @ e + eu @ R @ eu, rtol=1e-12)
    with pytest.raises(ValueError, match=r"u_ref must be a scalar, a \(2,\) vector.*\(4, 3\)"):
        simulate(plant, ctrl, steps=5, u_ref=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="u_ref contains NaN or inf"):
        simulate(plant, ctrl, steps=5, u_ref=[np.nan, 0.0])


def test_u_ref_constant_is_the_controller_u_ref(setup):
    """A constant (m,) u_ref is what make_step receives at every step (here compared with a
    loop written against make_step directly)."""
    plant, ctrl = setup
    A, B, C, _ = plant.matrices
    res = simulate(plant, ctrl, steps=8, u_ref=[0.05, -0.05], x0=[0.01, 0.0])
    x, us, ys = np.array([0.01, 0.0]), [], []
    ctrl.reset()
    for t in range(8):
        if t < 2:
            u_t = np.zeros(2)
        else:
            u_t = ctrl.make_step(
                np.array(us[-2:]), np.array(ys[-2:]), [0.0, 0.0], u_ref=[0.05, -0.05]
            )
        ys.append(C @ x)
        us.append(u_t)
        x = A @ x + B @ u_t
    np.testing.assert_allclose(res.u, us, atol=1e-12)
    e = res.u - [0.05, -0.05]
    yQy = np.einsum("ti,ij,tj->t", res.y, ctrl.spec.Q, res.y)
    np.testing.assert_allclose(res.stage_cost, yQy + np.einsum("ti,ij,tj->t", e, ctrl.spec.R, e))


# mutation pass 3 (backends, simulate, to_function, export, fileio): each test kills a
# mutant that the suite let through


def test_stage_cost_is_measured_tracking_error_plus_input_cost(sim_setup):
    """Kills s06 (stage cost from y_true) and s07 (input term uᵀRu dropped)."""
    plant, _, _, ctrl = sim_setup
    res = simulate(
        plant,
        ctrl,
        steps=15,
        reference=[0.01, 0.0],
        noise=GaussianNoise(1e-4),
        seed=2,
        x0=[0.02, 0.0],
    )
    Q, R = ctrl.spec.Q, ctrl.spec.R
    assert np.abs(res.u).max() > 1e-4 and np.abs(res.y - res.y_true).max() > 1e-4
    expected = [
        (res.y[t] - res.r[t]) @ Q @ (res.y[t] - res.r[t]) + res.u[t] @ R @ res.u[t]
        for t in range(15)
    ]
    np.testing.assert_allclose(res.stage_cost, expected, rtol=1e-12, atol=0)


def test_solve_time_recorded_for_every_controlled_step(sim_setup):
    """Kills s10 (solve_time left NaN): it is the controller's own solve_time per step."""
    plant, _, _, ctrl = sim_setup
    seen = {}
    res = simulate(
        plant, ctrl, steps=8, x0=[0.01, 0.0], callback=lambda t, s: seen.update({t: s.solve_time})
    )
    assert np.all(np.isnan(res.solve_time[:2]))
    np.testing.assert_array_equal(res.solve_time[2:], [seen[t] for t in range(2, 8)])
    assert np.all(res.solve_time[2:] > 0)


@contextlib.contextmanager
def _references_seen(ctrl):
    """The y_ref of every controller call during the block."""
    seen, orig = [], ctrl.solve

    def spy(u_ini, y_ini, y_ref, **kw):
        seen.append(np.array(y_ref))
        return orig(u_ini, y_ini, y_ref, **kw)

    ctrl.solve = spy
    try:
        yield seen
    finally:
        del ctrl.solve


def test_short_reference_array_holds_its_last_row(sim_setup):
    """Kills s11 (a short reference array padded with its first row instead of its last)."""
    plant, _, _, ctrl = sim_setup
    ref = np.array([[0.0, 0.0], [0.01, 0.0], [0.02, -0.01]])
    with _references_seen(ctrl) as seen:
        res = simulate(plant, ctrl, steps=6, reference=ref, x0=[0.01, 0.0])
    np.testing.assert_array_equal(res.r[:3], ref)
    np.testing.assert_array_equal(res.r[3:], np.tile(ref[-1], (3, 1)))
    # the controller's lookahead at step 2 starts at the last given row and holds it
    np.testing.assert_array_equal(seen[0], np.tile(ref[-1], (12, 1)))


def test_open_loop_input_clipped_to_bounds_that_exclude_zero(sim_setup):
    """Kills s13 (open-loop input 0 not clipped onto input bounds that exclude 0)."""
    plant, u, y, _ = sim_setup
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", lambda_g=1e-2, u_min=0.01, u_max=0.5)
    res = simulate(plant, ctrl, steps=5, control_start=4, x0=[0.0, 0.0])
    assert res.status[:4] == ["open-loop"] * 4
    np.testing.assert_array_equal(res.u[:4], np.full((4, 2), 0.01))


def test_a_new_run_forgets_the_previous_runs_plan(sim_setup):
    """Kills s14 (controller not reset): a first failed step of a new run falls back to 0
    clipped to the bounds, not to a plan left over from the previous run."""
    plant, _, _, ctrl = sim_setup
    first = simulate(plant, ctrl, steps=6, reference=[0.02, 0.0], x0=[0.05, 0.0])
    assert np.abs(first.u[5]).max() > 1e-3  # the old run did leave a nonzero plan
    orig = ctrl.solve

    def failing(u_ini, y_ini, y_ref, **kw):
        return dataclasses.replace(orig(u_ini, y_ini, y_ref, **kw), status="inaccurate: injected")

    ctrl.solve = failing
    try:
        res = simulate(plant, ctrl, steps=3, reference=[0.02, 0.0], x0=[0.05, 0.0])
    finally:
        del ctrl.solve
    assert res.status[2] == "inaccurate: injected -> fallback"
    np.testing.assert_array_equal(res.u[2], [0.0, 0.0])


def test_tuner_is_reset_at_the_start_of_every_run(sim_setup):
    """Kills s15 (tuner.reset() not called): a reused tuner starts each run afresh."""
    plant, _, _, ctrl = sim_setup

    class Counting:
        def reset(self):
            self.proposals = []

        def propose(self, t, history):
            self.proposals.append(t)
            return 0.01

        def observe(self, t, history):
            pass

    tuner = Counting()
    tuner.proposals = ["stale"]
    simulate(plant, ctrl, tuner, steps=5, x0=[0.01, 0.0])
    simulate(plant, ctrl, tuner, steps=5, x0=[0.01, 0.0])
    assert tuner.proposals == [2, 3, 4]


def test_time_axis_starts_at_zero(sim_setup):
    """Kills s16 (time axis shifted by one sample): time[t] = t·dt."""
    plant, _, _, ctrl = sim_setup
    res = simulate(plant, ctrl, steps=4, x0=[0.01, 0.0])
    np.testing.assert_array_equal(res.time, [0.0, plant.dt, 2 * plant.dt, 3 * plant.dt])


def test_control_start_equal_to_t_ini_does_not_warn(sim_setup):
    """Kills s18 (the short-control_start warning also raised when control_start == T_ini)."""
    plant, _, _, ctrl = sim_setup
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = simulate(plant, ctrl, steps=4, control_start=2, x0=[0.01, 0.0])
    assert res.control_start == 2 and res.status[2] == "solved"


def test_non_finite_noise_samples_are_refused(sim_setup):
    """Kills s20 (NaN noise accepted): noise of the right shape with a NaN is a ValueError."""
    plant, _, _, ctrl = sim_setup

    class NaNNoise:
        def sample(self, n, ny, dt, rng):
            v = np.zeros((n, ny))
            v[3, 1] = np.nan
            return v

    with pytest.raises(ValueError, match="must return finite values.*with NaN or inf"):
        simulate(plant, ctrl, steps=6, noise=NaNNoise(), x0=[0.01, 0.0])


def test_long_reference_array_is_read_from_its_first_row(sim_setup):
    """Kills s21 (a reference array longer than steps + horizon read one row late)."""
    plant, _, _, ctrl = sim_setup
    ref = np.column_stack([0.001 * np.arange(40), np.zeros(40)])
    with _references_seen(ctrl) as seen:
        res = simulate(plant, ctrl, steps=5, reference=ref, x0=[0.01, 0.0])
    np.testing.assert_array_equal(res.r, ref[:5])
    np.testing.assert_array_equal(seen[0], ref[2:14])  # step 2 looks at rows 2..13
