"""Tests of the `plants` package against independent computations (numpy, scipy, control)."""

import ast
import doctest
import importlib
import pathlib
import sys

import casadi as ca
import control
import numpy as np
import pytest
import scipy.linalg

import plants
from plants import (
    GaussianNoise,
    NoNoise,
    Plant,
    ScheduledNoise,
    UniformNoise,
    collect_data,
    from_matrices,
    from_ode,
    from_statespace,
    gaussian_doubling,
    paper_lti,
    triple_mass_spring,
    uniform_doubling,
)

A_PAPER = np.array([[0.49, 4.0], [-0.066, 1.5]])
B_PAPER = 0.01 * np.eye(2)


def zoh_expm(A, B, dt):
    """Exact ZOH discretisation, written independently of the package."""
    n, m = B.shape
    M = np.block([[A, B], [np.zeros((m, n)), np.zeros((m, m))]])
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n:]


def tms_rhs(x, u, tau=0.01):
    """Triple-mass-spring ODE written out from the equations (CASADI-NOTES "Plants")."""
    c1, c2, c3, c4 = 2.697e-3, 2.66e-3, 3.05e-3, 2.86e-3
    d1, d2, d3 = 6.78e-5, 8.01e-5, 8.82e-5
    th = 2.25e-4
    p1, p2, p3, w1, w2, w3, m1, m2 = (x[i] for i in range(8))
    return ca.vertcat(
        w1,
        w2,
        w3,
        (-c1 * (p1 - m1) - c2 * (p1 - p2) - d1 * w1) / th,
        (-c2 * (p2 - p1) - c3 * (p2 - p3) - d2 * w2) / th,
        (-c3 * (p3 - p2) - c4 * (p3 - m2) - d3 * w3) / th,
        (u[0] - m1) / tau,
        (u[1] - m2) / tau,
    )


# --------------------------------------------------------------------------------------------
# Plant and LTI constructors


def test_paper_lti_step_matches_numpy():
    p = paper_lti()
    assert (p.nx, p.nu, p.ny, p.dt) == (2, 2, 2, 0.01)
    np.testing.assert_array_equal(p.x0, np.zeros(2))
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u = rng.standard_normal(2), rng.standard_normal(2)
        x_next, y = p.step(x, u)
        np.testing.assert_allclose(np.asarray(x_next).ravel(), A_PAPER @ x + B_PAPER @ u, 1e-14)
        np.testing.assert_allclose(np.asarray(y).ravel(), x, rtol=1e-14)
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(A_PAPER)), np.sqrt(0.999))


def test_simulate_open_loop_matches_forced_response():
    p = paper_lti(x0=[0.3, -0.2])
    T = 250
    u = np.random.default_rng(1).standard_normal((T, 2))
    x, y = p.simulate_open_loop(u)
    assert x.shape == (T + 1, 2) and y.shape == (T, 2)

    sys = control.ss(A_PAPER, B_PAPER, np.eye(2), np.zeros((2, 2)), 0.01)
    resp = control.forced_response(sys, T=np.arange(T) * 0.01, U=u.T, X0=[0.3, -0.2])
    np.testing.assert_allclose(y, resp.outputs.T, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(x[:T], resp.states.T, rtol=1e-12, atol=1e-12)
    # The last state is one more step of the recursion.
    np.testing.assert_allclose(x[T], A_PAPER @ x[T - 1] + B_PAPER @ u[T - 1], rtol=1e-12)


def test_simulate_open_loop_x0_override_and_feedthrough():
    A, B, C, D = [[0.5]], [[1.0]], [[2.0]], [[3.0]]
    p = from_matrices(A, B, C, D, dt=0.2, x0=[1.0])
    x, y = p.simulate_open_loop(np.array([1.0, 0.0]), x0=[2.0])  # 1-D input for nu == 1
    np.testing.assert_allclose(x.ravel(), [2.0, 2.0, 1.0])
    # y_t = C x_t + D u_t: the output uses the state *before* the update.
    np.testing.assert_allclose(y.ravel(), [2 * 2.0 + 3 * 1.0, 2 * 2.0 + 0.0])
    x_empty, y_empty = p.simulate_open_loop(np.zeros((0, 1)))
    assert x_empty.shape == (1, 1) and y_empty.shape == (0, 1)


def test_from_statespace_continuous_matches_c2d():
    sysc = control.ss([[0.0, 1.0], [-4.0, -0.4]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    for method in ("zoh", "tustin"):
        p = from_statespace(sysc, dt=0.05, method=method)
        sysd = control.c2d(sysc, 0.05, method=method)
        for got, want in zip(p.matrices, (sysd.A, sysd.B, sysd.C, sysd.D), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)
        x, u = np.array([0.2, -1.0]), np.array([0.7])
        x_next, y = p.step(x, u)
        np.testing.assert_allclose(np.asarray(x_next).ravel(), sysd.A @ x + sysd.B @ u, 1e-13)
        np.testing.assert_allclose(np.asarray(y).ravel(), sysd.C @ x + sysd.D @ u, 1e-13)
    assert p.dt == 0.05


def test_from_statespace_discrete_used_as_is():
    sysd = control.ss(A_PAPER, B_PAPER, np.eye(2), np.zeros((2, 2)), 0.01)
    p = from_statespace(sysd)
    assert p.dt == 0.01
    np.testing.assert_array_equal(p.matrices[0], A_PAPER)
    with pytest.raises(ValueError, match="discrete-time with dt=0.01"):
        from_statespace(sysd, dt=0.02)
    with pytest.raises(ValueError, match="continuous-time; pass the sampling time dt"):
        from_statespace(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))
    with pytest.raises(TypeError, match="control.StateSpace"):
        from_statespace(control.tf([1], [1, 1]), dt=0.1)
    with pytest.raises(ValueError, match="method must be one of"):
        from_statespace(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), dt=0.1, method="rk")


# --------------------------------------------------------------------------------------------
# ODE plants


LIN_A = np.array([[0.0, 1.0], [-9.0, -0.6]])
LIN_B = np.array([[0.0], [2.0]])


@pytest.mark.parametrize(
    ("integrator", "substeps", "tol"), [("cvodes", 1, 1e-7), ("rk", 20, 1e-6), ("rk4", 20, 1e-6)]
)
def test_from_ode_linear_matches_exact_zoh(integrator, substeps, tol):
    dt = 0.1
    p = from_ode(
        lambda x, u: ca.mtimes(ca.DM(LIN_A), x) + ca.mtimes(ca.DM(LIN_B), u),
        lambda x, u: ca.vertcat(x[0] + 0.5 * u[0]),
        nx=2,
        nu=1,
        dt=dt,
        x0=[1.0, 0.0],
        integrator=integrator,
        substeps=substeps,
    )
    assert (p.nx, p.nu, p.ny, p.matrices) == (2, 1, 1, None)
    Ad, Bd = zoh_expm(LIN_A, LIN_B, dt)
    u = np.random.default_rng(2).uniform(-1, 1, (40, 1))
    x, y = p.simulate_open_loop(u)
    x_ref = np.zeros((41, 2))
    x_ref[0] = [1.0, 0.0]
    for t in range(40):
        x_ref[t + 1] = Ad @ x_ref[t] + Bd @ u[t]
    np.testing.assert_allclose(x, x_ref, atol=tol)
    np.testing.assert_allclose(y[:, 0], x_ref[:40, 0] + 0.5 * u[:, 0], atol=tol)


def test_from_ode_list_output_h_of_x_and_mx():
    # f returns a python list, h takes only x, symbols are MX.
    p = from_ode(
        lambda x, u: [-2.0 * x[0] + u[0]],
        lambda x: x,
        nx=1,
        nu=1,
        dt=0.5,
        integrator="rk4",
        substeps=50,
        symbolic="MX",
    )
    x_next, y = p.step([1.0], [0.0])
    assert float(x_next) == pytest.approx(np.exp(-1.0), abs=1e-9)
    assert float(y) == 1.0


def test_from_ode_errors():
    f = lambda x, u: -x + u  # noqa: E731
    with pytest.raises(ValueError, match="integrator must be one of"):
        from_ode(f, None, 1, 1, 0.1, integrator="euler")
    with pytest.raises(ValueError, match="f must return 2 entries, got 1"):
        from_ode(lambda x, u: x[0], None, 2, 1, 0.1)
    with pytest.raises(ValueError, match="substeps must be a positive integer"):
        from_ode(f, None, 1, 1, 0.1, integrator="rk4", substeps=0)
    with pytest.raises(ValueError, match="dt must be a positive finite"):
        from_ode(f, None, 1, 1, -0.1)
    with pytest.raises(TypeError, match="h must accept"):
        from_ode(f, lambda a, b, c: a, 1, 1, 0.1)


# --------------------------------------------------------------------------------------------
# Triple-mass-spring


def test_triple_mass_spring_structure_and_eigenvalues():
    p = triple_mass_spring()
    assert (p.nx, p.nu, p.ny, p.dt) == (8, 2, 3, 0.1)
    np.testing.assert_array_equal(p.x0, [10, 10, 10, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(p.u_min, [-0.7, -0.7])
    np.testing.assert_array_equal(p.u_max, [0.7, 0.7])
    A, B, C, D = p.matrices
    np.testing.assert_array_equal(C, np.hstack([np.eye(3), np.zeros((3, 5))]))
    np.testing.assert_array_equal(D, np.zeros((3, 2)))
    mags = np.sort(np.abs(np.linalg.eigvals(A)))
    np.testing.assert_allclose(mags[:2], np.exp(-0.1 / 0.01), rtol=1e-8)
    assert np.all((mags[2:] > 0.982) & (mags[2:] < 0.9832)), mags  # TUNERS.md §7.2
    # Static gain: holding u constant, every angle converges to a weighted mean of the motor
    # angles; with equal motor set-points all angles equal that set-point.
    x_ss = np.linalg.solve(np.eye(8) - A, B @ np.array([0.3, 0.3]))
    np.testing.assert_allclose(x_ss[[0, 1, 2, 6, 7]], 0.3, rtol=1e-9)


def test_triple_mass_spring_zoh_matches_ode_integration():
    p = triple_mass_spring(dt=0.1)
    ode = from_ode(tms_rhs, lambda x: x[:3], nx=8, nu=2, dt=0.1, integrator="cvodes")
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = rng.uniform(-1, 1, 8)
        u = rng.uniform(-0.7, 0.7, 2)
        xa, ya = p.step(x, u)
        xb, yb = ode.step(x, u)
        np.testing.assert_allclose(np.asarray(xa), np.asarray(xb), atol=1e-7)
        np.testing.assert_allclose(np.asarray(ya), np.asarray(yb), atol=1e-12)
    # The ODE-based variant of the package agrees with the matrices too, over a trajectory.
    u = rng.uniform(-0.7, 0.7, (30, 2))
    xa, _ = p.simulate_open_loop(u)
    xb, _ = triple_mass_spring(discrete=False).simulate_open_loop(u)
    np.testing.assert_allclose(xa, xb, atol=1e-7)


def test_triple_mass_spring_other_dt_and_errors():
    p = triple_mass_spring(dt=0.05, tau=0.02)
    # The ODE is linear, so its Jacobians are the continuous (A, B).
    A_c, B_c = _jacobians(lambda x, u: tms_rhs(x, u, tau=0.02), 8, 2)
    Ad, Bd = zoh_expm(A_c, B_c, 0.05)
    np.testing.assert_allclose(p.matrices[0], Ad, atol=1e-12)
    np.testing.assert_allclose(p.matrices[1], Bd, atol=1e-12)
    with pytest.raises(ValueError, match="tau must be a positive"):
        triple_mass_spring(tau=0.0)
    with pytest.raises(ValueError, match="dt must be a positive"):
        triple_mass_spring(dt=np.nan)


def _jacobians(fun, nx, nu):
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    jac = ca.Function("jacobians", [x, u], [ca.jacobian(fun(x, u), x), ca.jacobian(fun(x, u), u)])
    a, b = jac(np.zeros(nx), np.zeros(nu))
    return np.asarray(a), np.asarray(b)


# --------------------------------------------------------------------------------------------
# Noise models

N_STAT = 200_000


def _check_moments(e, mean, var, kurtosis_excess):
    """Sample mean/variance within 5 standard errors of the truth."""
    n = e.shape[0]
    se_mean = np.sqrt(var / n)
    se_var = var * np.sqrt((2.0 + kurtosis_excess) / n)
    assert np.all(np.abs(e.mean(axis=0) - mean) < 5 * se_mean), e.mean(axis=0)
    assert np.all(np.abs(e.var(axis=0) - var) < 5 * se_var), e.var(axis=0)


def test_gaussian_noise_statistics():
    rng = np.random.default_rng(4)
    e = GaussianNoise(1e-6, mean=2e-3).sample(N_STAT, 2, 0.01, rng)
    assert e.shape == (N_STAT, 2)
    _check_moments(e, 2e-3, 1e-6, kurtosis_excess=0.0)
    # Per-channel variances.
    e = GaussianNoise([1e-6, 4e-6]).sample(N_STAT, 2, 0.01, rng)
    _check_moments(e[:, :1], 0.0, 1e-6, 0.0)
    _check_moments(e[:, 1:], 0.0, 4e-6, 0.0)
    np.testing.assert_array_equal(GaussianNoise(0.0, mean=0.5).sample(3, 1, 1.0, rng), 0.5)


def test_uniform_noise_mean_variance_reading():
    theta = 1e-5
    n = UniformNoise(0.0, theta)
    half = np.sqrt(3 * theta)
    assert n.low == pytest.approx(-half) and n.high == pytest.approx(half)
    e = n.sample(N_STAT, 3, 0.01, np.random.default_rng(5))
    _check_moments(e, 0.0, theta, kurtosis_excess=-1.2)
    assert e.min() >= -half and e.max() <= half
    # With 2e5 draws the extremes come within 0.1 % of the support ends.
    assert e.min() < -0.999 * half and e.max() > 0.999 * half
    e = UniformNoise(1.0, 3e-4).sample(N_STAT, 1, 0.01, np.random.default_rng(6))
    assert e.min() >= 1.0 - 0.03 and e.max() <= 1.0 + 0.03
    _check_moments(e, 1.0, 3e-4, -1.2)


def test_no_noise_is_zero_and_leaves_rng_alone():
    rng = np.random.default_rng(7)
    state = rng.bit_generator.state
    np.testing.assert_array_equal(NoNoise().sample(4, 2, 0.1, rng), np.zeros((4, 2)))
    assert rng.bit_generator.state == state


def test_scheduled_noise_switches_at_right_sample():
    sched = ScheduledNoise([(0.0, GaussianNoise(0.0, 1.0)), (6.0, GaussianNoise(0.0, 2.0))])
    rng = np.random.default_rng(0)
    e = sched.sample(1000, 2, 0.01, rng)
    assert np.all(e[:600] == 1.0) and np.all(e[600:] == 2.0)
    e = sched.sample(10, 1, 0.01, rng, t0=595)
    np.testing.assert_array_equal(e.ravel(), [1.0] * 5 + [2.0] * 5)
    # 0.3 / 0.1 = 2.9999999999999996 in floating point: the switch must still be sample 3.
    s2 = ScheduledNoise([(0.3, GaussianNoise(0.0, 1.0))])
    np.testing.assert_array_equal(s2.sample(6, 1, 0.1, rng).ravel(), [0, 0, 0, 1, 1, 1])


def test_gaussian_doubling_statistics_and_chunk_consistency():
    noise = gaussian_doubling()  # N(0, 1e-6), doubled at 6 s
    dt, n = 0.01, 60_000
    e = noise.sample(n, 2, dt, np.random.default_rng(8))
    _check_moments(e[:600], 0.0, 1e-6, 0.0)
    _check_moments(e[600:], 0.0, 2e-6, 0.0)
    # Step-by-step sampling (as in a closed loop) sees exactly the batch noise.
    rng = np.random.default_rng(9)
    batch = noise.sample(1200, 2, dt, rng)
    rng = np.random.default_rng(9)
    steps = np.vstack([noise.sample(1, 2, dt, rng, t0=k) for k in range(1200)])
    np.testing.assert_array_equal(batch, steps)


def test_uniform_doubling():
    noise = uniform_doubling()
    (t_a, a), (t_b, b) = noise.schedule
    assert (t_a, t_b) == (0.0, 15.0)
    assert a.variance == 1e-5 and b.variance == 2e-5 and a.mean == b.mean == 0.0
    e = noise.sample(3000, 1, 0.01, np.random.default_rng(10))
    assert np.abs(e[:1500]).max() <= np.sqrt(3e-5) < np.abs(e[1500:]).max() <= np.sqrt(6e-5)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: GaussianNoise(-1e-6), "variance must be >= 0"),
        (lambda: GaussianNoise(np.inf), "variance must be finite"),
        (lambda: GaussianNoise(np.nan), "variance must be finite"),
        (lambda: UniformNoise(0.0, -1.0), "variance must be >= 0"),
        (lambda: UniformNoise(np.nan, 1.0), "mean must be finite"),
        (lambda: ScheduledNoise([]), "at least one"),
        (
            lambda: ScheduledNoise([(1.0, NoNoise()), (1.0, NoNoise())]),
            "strictly increasing",
        ),
        (lambda: gaussian_doubling(t_change=-1.0), "t_change must be a positive"),
        (lambda: gaussian_doubling(variance=-1.0), "variance must be >= 0"),
    ],
)
def test_noise_bad_parameters(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_noise_bad_sample_arguments():
    rng = np.random.default_rng(0)
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        GaussianNoise(1.0).sample(3, 1, 0.1, 42)
    with pytest.raises(ValueError, match="n_steps must be >= 0"):
        GaussianNoise(1.0).sample(-1, 1, 0.1, rng)
    with pytest.raises(ValueError, match="dt must be a positive"):
        GaussianNoise(1.0).sample(3, 1, 0.0, rng)
    with pytest.raises(ValueError, match="2 channels but ny = 3"):
        GaussianNoise([1.0, 2.0]).sample(3, 3, 0.1, rng)
    with pytest.raises(TypeError, match="sample\\(\\) method"):
        ScheduledNoise([(0.0, 1e-6)])


# --------------------------------------------------------------------------------------------
# Data collection


def test_collect_data_paper_dataset():
    p = paper_lti()
    u, y = collect_data(p, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=11)
    assert u.shape == (600, 2) and y.shape == (600, 2)
    # u ~ N(0, 1e-3): with 1200 samples the variance is within ~20 %.
    assert abs(u.var() / 1e-3 - 1) < 0.2 and abs(u.mean()) < 5 * np.sqrt(1e-3 / 1200)
    _, y_clean = p.simulate_open_loop(u)
    e = y - y_clean
    assert abs(e.var() / 1e-6 - 1) < 0.2


def test_collect_data_seeds_and_independent_streams():
    p = paper_lti()
    kw = {"T": 100, "noise": GaussianNoise(1e-6)}
    u1, y1 = collect_data(p, seed=1, **kw)
    u2, y2 = collect_data(p, seed=1, **kw)
    u3, y3 = collect_data(p, seed=2, **kw)
    np.testing.assert_array_equal(u1, u2)
    np.testing.assert_array_equal(y1, y2)
    assert not np.allclose(u1, u3) and not np.allclose(y1, y3)
    # Another noise model leaves the input untouched.
    u4, y4 = collect_data(p, T=100, noise=NoNoise(), seed=1)
    np.testing.assert_array_equal(u1, u4)
    np.testing.assert_array_equal(y4, p.simulate_open_loop(u4)[1])


def test_collect_data_given_input_and_excitations():
    p = triple_mass_spring()
    u_given = np.full((20, 2), 0.1)
    u, y = collect_data(p, u_given, x0=np.zeros(8))
    np.testing.assert_array_equal(u, u_given)
    np.testing.assert_allclose(y, p.simulate_open_loop(u_given, x0=np.zeros(8))[1])

    u, _ = collect_data(p, T=5000, excitation="prbs", variance=0.04, seed=0)
    np.testing.assert_allclose(np.abs(u), 0.2)
    u, _ = collect_data(p, T=5000, excitation="uniform", variance=0.03, seed=0)
    assert np.abs(u).max() <= 0.3 and np.abs(u).max() > 0.29
    # A large Gaussian excitation is clipped to the actuator limits of +-0.7.
    u, _ = collect_data(p, T=2000, variance=1.0, seed=0)
    assert np.abs(u).max() == 0.7


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({}, ValueError, "either an input sequence u or a data length T"),
        ({"T": 0}, ValueError, "T must be a positive integer"),
        ({"T": 10, "excitation": "sine"}, ValueError, "excitation must be one of"),
        ({"T": 10, "variance": -1.0}, ValueError, "variance must be finite and >= 0"),
        ({"u": np.zeros((10, 3))}, ValueError, r"u must have shape \(T, nu\) = \(T, 2\)"),
        ({"u": np.zeros((10, 2)), "T": 5}, ValueError, "does not match len"),
        ({"u": np.full((3, 2), 0.8)}, ValueError, "above u_max"),
        ({"T": 10, "noise": 1e-6}, TypeError, "sample\\(\\) method"),
        ({"T": 10, "seed": "abc"}, TypeError, "seed must be"),
        ({"T": 10, "x0": np.zeros(3)}, ValueError, r"x0 must have shape \(8,\)"),
    ],
)
def test_collect_data_bad_inputs(kwargs, error, match):
    with pytest.raises(error, match=match):
        collect_data(triple_mass_spring(), **kwargs)
    with pytest.raises(TypeError, match="plants.Plant"):
        collect_data("plant", T=10)


# --------------------------------------------------------------------------------------------
# Validation of Plant / from_matrices


def test_plant_validates_step_signature():
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    good = ca.Function("f", [x, u], [x + u, x[0]])
    Plant(good, nx=2, nu=1, ny=1, dt=0.1)
    with pytest.raises(ValueError, match=r"input 0 \(x\) has shape \(2, 1\), expected \(3, 1\)"):
        Plant(good, nx=3, nu=1, ny=1, dt=0.1)
    with pytest.raises(ValueError, match=r"output 1 \(y\) has shape \(1, 1\), expected \(2, 1\)"):
        Plant(good, nx=2, nu=1, ny=2, dt=0.1)
    with pytest.raises(ValueError, match="2 inputs .* got 2 inputs and 1 outputs"):
        Plant(ca.Function("g", [x, u], [x]), nx=2, nu=1, ny=1, dt=0.1)
    with pytest.raises(TypeError, match="casadi.Function"):
        Plant(lambda x, u: (x, x), nx=2, nu=1, ny=1, dt=0.1)
    with pytest.raises(ValueError, match="dt must be a positive finite"):
        Plant(good, nx=2, nu=1, ny=1, dt=0.0)
    with pytest.raises(ValueError, match=r"x0 must have shape \(2,\)"):
        Plant(good, nx=2, nu=1, ny=1, dt=0.1, x0=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="u_min must be <= u_max"):
        Plant(good, nx=2, nu=1, ny=1, dt=0.1, u_min=1.0, u_max=-1.0)
    with pytest.raises(TypeError, match="nx must be an integer"):
        Plant(good, nx=2.0, nu=1, ny=1, dt=0.1)


def test_from_matrices_validation():
    with pytest.raises(ValueError, match="A must be square"):
        from_matrices(np.zeros((2, 3)), np.zeros((2, 1)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="B must have nx = 2 rows"):
        from_matrices(np.eye(2), np.zeros((3, 1)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="C must have nx = 2 columns"):
        from_matrices(np.eye(2), np.zeros((2, 1)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"D must have shape \(ny, nu\) = \(1, 1\)"):
        from_matrices(np.eye(2), np.zeros((2, 1)), np.zeros((1, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="A must be finite"):
        from_matrices([[np.nan]], [[1.0]], [[1.0]])
    with pytest.raises(ValueError, match="u must have shape"):
        paper_lti().simulate_open_loop(np.zeros((5, 3)))
    # Arbitrary names are fine even though CasADi Function names must be identifiers.
    assert from_matrices([[1.0]], [[1.0]], [[1.0]], name="my plant [1]").name == "my plant [1]"


# --------------------------------------------------------------------------------------------
# Package hygiene


def test_docstring_examples_run():
    for mod in ("plant", "constructors", "systems", "noise", "data"):
        module = importlib.import_module(f"plants.{mod}")
        result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
        assert result.failed == 0, f"doctest failures in plants.{mod}"
    assert doctest.testmod(plants).failed == 0


def test_plants_imports_only_allowed_packages():
    allowed_third_party = {"casadi", "numpy", "scipy", "control"}
    root = pathlib.Path(plants.__file__).parent
    for path in root.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                assert top not in {"deepc_casadi", "tuners"}, f"{path.name} imports {name}"
                assert top in allowed_third_party or top in sys.stdlib_module_names, (
                    f"{path.name} imports {name}"
                )


def test_ode_right_side_must_be_an_expression():
    from plants.constructors import _as_column

    assert float(_as_column(3.0, 1, "f")) == 3.0  # a constant is a valid expression
    for bad in ("x", object(), {"a": 1}):
        with pytest.raises(TypeError, match="f must return a casadi expression"):
            _as_column(bad, 1, "f")


@pytest.mark.parametrize("T", [2, 10, 20, 300])
def test_open_loop_works_for_any_plant_name(T):
    """Plant names that are no CasADi Function names (python-control's default "sys[0]",
    "motor 1", "first order") still simulate open loop and collect data, for any T (the
    failure depended on T), and give the same numbers as a plant with a plain name."""
    sysc = control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]])
    assert sysc.name.startswith("sys[")
    named = {
        "statespace": from_statespace(sysc, dt=0.1),
        "motor 1": from_matrices([[0.9]], [[1.0]], [[1.0]], name="motor 1"),
        "first order": from_ode(
            lambda x, u: -x + u,
            lambda x, u: x,
            nx=1,
            nu=1,
            dt=0.1,
            integrator="rk4",
            name="first order",
        ),
    }
    u = np.linspace(-1.0, 1.0, T).reshape(T, 1)
    for label, plant in named.items():
        _, y = plant.simulate_open_loop(u)
        ref = np.zeros((T, 1))
        x = plant.x0.copy()
        for k in range(T):
            x_next, yk = plant.step(x, u[k])
            ref[k] = np.asarray(yk).ravel()
            x = np.asarray(x_next).ravel()
        np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-14, err_msg=label)
        ud, yd = collect_data(plant, T=T, seed=0)
        assert ud.shape == (T, 1) and yd.shape == (T, 1) and np.isfinite(yd).all()


def test_reassigned_step_is_not_run_from_the_cache():
    import casadi as ca

    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    p = Plant(ca.Function("a", [x, u], [0.5 * x + u, x]), nx=1, nu=1, ny=1, dt=1.0)
    p.simulate_open_loop(np.ones(3))  # builds the T = 3 graph
    p.step = ca.Function("b", [x, u], [0.9 * x + u, x])
    _, y = p.simulate_open_loop(np.ones(3))
    np.testing.assert_allclose(y.ravel(), [0.0, 1.0, 1.9])  # 0.9·x + 1, not 0.5·x + 1


@pytest.mark.parametrize(
    "make",
    [
        lambda: GaussianNoise(True),
        lambda: GaussianNoise([True, False]),
        lambda: GaussianNoise([True, 1e-6]),
        lambda: UniformNoise(False, 1e-3),
        lambda: from_ode(lambda x, u: -x + u, None, 1.0, 1, 0.1),
        lambda: from_ode(lambda x, u: -x + u, None, 1, 1, 0.1, integrator="rk4", substeps=2.0),
        lambda: collect_data(paper_lti(), T=2.5),
    ],
)
def test_wrong_types_are_type_errors(make):
    with pytest.raises(TypeError, match="must be"):
        make()


def test_mimo_transfer_function_message_names_slycot_and_the_alternative(monkeypatch):
    """from_statespace(tf) advised control.ss(tf), which for a MIMO transfer function fails
    without slycot (not a dependency); the message now says so and names the way round."""
    G = control.tf([[[1], [0.5]], [[0.2], [2]]], [[[1, 1], [1, 2]], [[1, 0.5], [1, 3]]])
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "slycot" else real_find_spec(n, *a)
    )
    with pytest.raises(TypeError, match=r"slycot, which is not installed.*control\.ss\(A, B, C"):
        from_statespace(G, dt=0.1)
    # a SISO one converts without slycot, as the message for it says
    with pytest.raises(TypeError, match=r"convert transfer functions with control\.ss\(sys\)"):
        from_statespace(control.tf([1], [1, 1]), dt=0.1)
    assert from_statespace(control.ss(control.tf([1], [1, 1])), dt=0.1).nx == 1
