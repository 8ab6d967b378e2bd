"""plants.changes: the changing plant matches its definition before and after the change."""

import doctest

import numpy as np
import pytest
import scipy.signal

import plants
from plants import (
    ChangingPlant,
    changing_lti,
    paper_lti,
    paper_lti_change,
    triple_mass_spring,
    triple_mass_spring_change,
)
from plants.systems import _triple_mass_spring_ct


def _by_hand(mats_of_k, x0, u):
    """Simulate ``x_{k+1} = A(k) x_k + B(k) u_k``, ``y_k = C x_k + D u_k`` in a loop."""
    x, xs, ys = np.asarray(x0, float), [], []
    for k, uk in enumerate(u):
        A, B, C, D = mats_of_k(k)
        xs.append(x)
        ys.append(C @ x + D @ uk)
        x = A @ x + B @ uk
    return np.array(xs + [x]), np.array(ys)


def test_paper_plant_with_a_stepped_A_matches_the_matrices_typed_by_hand():
    A0 = np.array([[0.49, 4.0], [-0.066, 1.5]])
    A1 = np.array([[0.49, 4.0], [-0.066, 1.51]])
    B0 = 0.01 * np.eye(2)
    p = paper_lti_change(A=A1.tolist(), change_step=7)
    assert isinstance(p, ChangingPlant) and p.matrices is None
    assert (p.nx, p.nu, p.ny, p.dt) == (3, 2, 2, 0.01)
    rng = np.random.default_rng(0)
    u = rng.normal(size=(15, 2))
    x0 = [0.3, -0.2]
    x, y = p.simulate_open_loop(u, x0=p.state(x0))
    xh, yh = _by_hand(lambda k: (A0 if k < 7 else A1, B0, np.eye(2), np.zeros((2, 2))), x0, u)
    np.testing.assert_allclose(x[:, :2], xh, atol=1e-13)
    np.testing.assert_allclose(y, yh, atol=1e-13)
    np.testing.assert_array_equal(x[:, 2], np.arange(16))  # the clock
    # before the change the run is the nominal plant's
    xn, yn = paper_lti().simulate_open_loop(u[:7], x0=x0)
    np.testing.assert_allclose(x[:8, :2], xn, atol=1e-13)
    np.testing.assert_allclose(max(abs(np.linalg.eigvals(A1))), 1.0019, atol=1e-4)


def test_paper_plant_with_a_drifting_B_gain():
    p = paper_lti_change(B_gain=0.5, change_step=4, ramp_steps=4)
    assert [p.weight(k) for k in (3, 4, 5, 6, 8, 20)] == [0.0, 0.0, 0.25, 0.5, 1.0, 1.0]
    u = np.ones((12, 2))
    x, _ = p.simulate_open_loop(u, x0=p.state([0.0, 0.0]))
    A0 = paper_lti().matrices[0]

    def mats(k):
        w = min(max((k - 4) / 4, 0.0), 1.0)
        return A0, 0.01 * (1 - 0.5 * w) * np.eye(2), np.eye(2), np.zeros((2, 2))

    xh, _ = _by_hand(mats, [0.0, 0.0], u)
    np.testing.assert_allclose(x[:, :2], xh, atol=1e-13)
    np.testing.assert_allclose(p.matrices_at(6)[1], 0.0075 * np.eye(2))


def test_triple_mass_spring_spring_change_is_the_zoh_of_the_changed_ode():
    p = triple_mass_spring_change(spring_scale=(1.0, 0.5, 1.0, 1.0), change_step=5)
    assert (p.nx, p.nu, p.ny) == (9, 2, 3) and p.u_max.tolist() == [0.7, 0.7]
    nominal = triple_mass_spring()
    np.testing.assert_allclose(p.nominal.matrices[0], nominal.matrices[0])
    # continuous model by hand: c2 halves in the rows of discs 1 and 2
    c = np.array([2.697, 2.66 * 0.5, 3.05, 2.86]) * 1e-3
    th = 2.25e-4
    Ac, Bc, C = _triple_mass_spring_ct(0.01)
    Ac = Ac.copy()
    Ac[3, [0, 1, 6]] = [-(c[0] + c[1]) / th, c[1] / th, c[0] / th]
    Ac[4, [0, 1, 2]] = [c[1] / th, -(c[1] + c[2]) / th, c[2] / th]
    Ad, Bd, *_ = scipy.signal.cont2discrete((Ac, Bc, C, np.zeros((3, 2))), 0.1, method="zoh")
    np.testing.assert_allclose(p.after[0], Ad, atol=1e-12)
    np.testing.assert_allclose(p.after[1], Bd, atol=1e-12)
    rng = np.random.default_rng(1)
    u = rng.uniform(-0.7, 0.7, size=(12, 2))
    x0 = nominal.x0
    x, y = p.simulate_open_loop(u, x0=p.state())
    A0, B0, C0, D0 = nominal.matrices
    xh, yh = _by_hand(lambda k: (A0, B0, C0, D0) if k < 5 else (Ad, Bd, C0, D0), x0, u)
    np.testing.assert_allclose(x[:, :8], xh, atol=1e-9)
    np.testing.assert_allclose(y, yh, atol=1e-9)


def test_triple_mass_spring_inertia_change_changes_only_the_disc_rows():
    p = triple_mass_spring_change(inertia_scale=(2.0, 1.0, 1.0))
    Ac0, _, _ = _triple_mass_spring_ct(0.01)
    Ac1, _, _ = _triple_mass_spring_ct(0.01, inertia=np.array([4.5e-4, 2.25e-4, 2.25e-4]))
    np.testing.assert_allclose(Ac1[3], Ac0[3] / 2)  # disc 1's row: every term over Θ1
    np.testing.assert_allclose(np.delete(Ac1, 3, 0), np.delete(Ac0, 3, 0))
    assert p.change_step == 300 and not np.allclose(p.after[0], p.nominal.matrices[0])


def test_changing_plant_refuses_bad_arguments():
    with pytest.raises(ValueError, match="give A and/or B"):
        changing_lti(paper_lti(), change_step=3)
    with pytest.raises(ValueError, match="nothing changes"):
        triple_mass_spring_change()
    with pytest.raises(ValueError, match="B must have shape"):
        changing_lti(paper_lti(), B=np.eye(3), change_step=3)
    with pytest.raises(TypeError, match="change_step"):
        paper_lti_change(B_gain=0.5, change_step=6.0)
    with pytest.raises(ValueError, match="ramp_steps"):
        paper_lti_change(B_gain=0.5, ramp_steps=-1)
    with pytest.raises(ValueError, match="LTI"):
        no_model = plants.Plant(step=paper_lti().step, nx=2, nu=2, ny=2, dt=0.01)
        changing_lti(no_model, A=np.eye(2), change_step=1)


def test_docstring_examples_run():
    result = doctest.testmod(plants.changes, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0 and result.attempted > 0


def test_closed_loop_on_the_changing_plant_uses_the_nominal_data():
    from deepc_casadi import DeePC, simulate
    from plants import GaussianNoise, collect_data

    p = paper_lti_change(B_gain=0.5, change_step=20)
    u, y = collect_data(p.nominal, T=200, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
    ctrl = DeePC(
        u, y, T_ini=2, horizon=12, Q=100.0, R=1.0, reg_g="l2", lambda_g=0.03, codegen=False
    )
    res = simulate(p, ctrl, steps=40, x0=p.state([0.05, 0.0]))
    assert res.x.shape == (41, 3)
    np.testing.assert_array_equal(res.x[:, 2], np.arange(41))
    # the run is the hand-stepped plant driven by the applied inputs
    A0 = paper_lti().matrices[0]
    B = lambda k: (0.01 if k < 20 else 0.005) * np.eye(2)  # noqa: E731
    xh, _ = _by_hand(lambda k: (A0, B(k), np.eye(2), np.zeros((2, 2))), [0.05, 0.0], res.u)
    np.testing.assert_allclose(res.x[:, :2], xh, atol=1e-12)


def test_the_plant_change_scenario_is_its_title_by_hand():
    """``--scenario plant_change``: A₂₂ 1.5 → 1.51 and B halved at t = 6 s (step 600);
    its data come from the plant before the change."""
    from deepc_casadi.experiments import get_scenario

    sc = get_scenario("plant_change")
    p = sc.make_plant()
    A0 = np.array([[0.49, 4.0], [-0.066, 1.5]])
    A1 = np.array([[0.49, 4.0], [-0.066, 1.51]])
    assert sc.change_step == 600 and sc.noise_change_step is None
    rng = np.random.default_rng(4)
    u = rng.normal(size=(605, 2))
    x, y = p.simulate_open_loop(u, x0=p.state([0.01, -0.02]))

    def mats(k):
        A, B = (A0, 0.01 * np.eye(2)) if k < 600 else (A1, 0.005 * np.eye(2))
        return A, B, np.eye(2), np.zeros((2, 2))

    xh, yh = _by_hand(mats, [0.01, -0.02], u)
    np.testing.assert_allclose(x[:, :2], xh, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(y, yh, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(sc.make_nominal_plant().matrices[0], A0)
    u_d, y_d = sc.make_data(0)
    _, y_nom = paper_lti().simulate_open_loop(u_d, x0=np.zeros(2))
    assert np.std(y_d - y_nom) < 3e-3  # the nominal plant plus N(0, 1e-6) noise


def test_the_spring_change_scenario_halves_every_spring_at_step_50():
    from deepc_casadi.experiments import get_scenario

    sc = get_scenario("spring_change")
    p = sc.make_plant()
    assert p.change_step == 50 == sc.change_step
    c = np.array([2.697, 2.66, 3.05, 2.86]) * 1e-3 * 0.5
    th = 2.25e-4
    Ac, Bc, C = _triple_mass_spring_ct(0.01)
    Ac = Ac.copy()
    Ac[3, [0, 1, 6]] = [-(c[0] + c[1]) / th, c[1] / th, c[0] / th]
    Ac[4, [0, 1, 2]] = [c[1] / th, -(c[1] + c[2]) / th, c[2] / th]
    Ac[5, [1, 2, 7]] = [c[2] / th, -(c[2] + c[3]) / th, c[3] / th]
    Ad, Bd, *_ = scipy.signal.cont2discrete((Ac, Bc, C, np.zeros((3, 2))), 0.1, method="zoh")
    np.testing.assert_allclose(p.after[0], Ad, atol=1e-12)
    np.testing.assert_allclose(p.after[1], Bd, atol=1e-12)
    np.testing.assert_allclose(p.nominal.matrices[0], triple_mass_spring().matrices[0])
