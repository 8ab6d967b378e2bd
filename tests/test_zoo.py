"""The zoo (plants/zoo.py, shared/zoo/SYSTEMS.md): other DeePC projects' systems.

A small version of each case: its windows certified and their costs equal to the
independent cvxpy reference (tests/reference.py), a short closed loop certified at every
step; the hard cases of issue 22 (a plant at rest, tiny past windows, infeasible bounds,
the ill-conditioned rocket) as tests of the right behaviour. A failure found later goes in
as ``xfail(strict=True)`` with the failure measured, so that the fix flips it.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from deepc_casadi import DeePC, simulate
from deepc_casadi.checks import Outcome
from plants import zoo

from reference import (
    COST_AGREEMENT_RTOL,
    _deepc_qp_data,
    block_hankel,
    kkt_certificate,
    reference_deepc,
)

# (m, p, T, T_ini, N) of each case (SYSTEMS.md and the module's own cases)
SHAPES = {
    "pulley": (1, 1, 500, 4, 10),
    "pulley-long": (1, 1, 1000, 4, 100),
    "two-tank": (2, 2, 300, 2, 50),
    "linear-3x3": (3, 3, 67, 4, 10),
    "coupled-masses": (2, 4, 600, 4, 20),
    "oscillating-masses": (1, 4, 200, 4, 8),
    "chain-scale": (2, 6, 1200, 3, 50),
    "rocket-like": (3, 6, 225, 1, 10),
    "unstable-2x2": (2, 2, 300, 3, 15),
    "at-rest": (2, 4, 600, 4, 20),
    "tiny-windows": (2, 4, 600, 4, 20),
    "infeasible-3x3": (3, 3, 67, 4, 10),
}

FAST = ["pulley", "two-tank", "linear-3x3", "oscillating-masses", "unstable-2x2"]
FAST += ["coupled-masses"]
SLOW = ["pulley-long", "chain-scale", "rocket-like"]


def _build(name: str) -> zoo.ZooCase:
    kw = {"T": 50} if name == "pulley" else {}
    if name not in ("at-rest", "tiny-windows", "infeasible-3x3", "rocket-like"):
        kw["steps"] = 12
    return zoo.build(name, **kw)


def _reference(case: zoo.ZooCase, reg: str, window) -> dict:
    Q = np.diag(case.Q) if np.ndim(case.Q) == 1 else case.Q
    return reference_deepc(
        case.u,
        case.y,
        case.T_ini,
        case.horizon,
        *window,
        Q=Q,
        R=case.R,
        lambda_g=case.lambda_g[reg],
        lambda_y=case.lambda_y,
        reg_g=reg,
        reg_y=case.reg_y,
        u_min=case.u_min,
        u_max=case.u_max,
        y_min=case.y_min,
        y_max=case.y_max,
    )


def _certificate(case: zoo.ZooCase, reg: str, window, sol, tol: float = 1e-9) -> dict:
    """The independent KKT certificate of the controller's ``(g, σ)`` (reference.py's data of
    the problem, its own multiplier search) -- for windows whose cvxpy reference cannot
    certify its own answer (tiny windows)."""
    assert reg in ("l1", "l2")
    m, p, Ti, N = case.m, case.p, case.T_ini, case.horizon
    Hu, Hy = block_hankel(case.u, Ti + N), block_hankel(case.y, Ti + N)
    Q = np.diag(case.Q) if np.ndim(case.Q) == 1 else case.Q * np.eye(p)
    FQ = np.kron(np.eye(N), np.linalg.cholesky(Q))
    FR = np.kron(np.eye(N), np.sqrt(case.R) * np.eye(m))
    u_ini, y_ini, y_ref = window
    bound = [None if b is None else np.broadcast_to(b, (c,)).astype(float) for b, c in
             ((case.u_min, m), (case.u_max, m), (case.y_min, p), (case.y_max, p))]  # fmt: skip
    M, b, l1_w, E, e, G, h = _deepc_qp_data(
        Hu[: m * Ti], Hy[: p * Ti], Hu[m * Ti :], Hy[p * Ti :], FQ, FR,
        np.asarray(y_ref, float).reshape(-1), np.zeros(m * N),
        u_ini.reshape(-1), y_ini.reshape(-1), None,
        case.lambda_g[reg], case.lambda_y, reg, case.reg_y, *bound, N,
    )  # fmt: skip
    x = np.concatenate([sol.g, sol.sigma_y.reshape(-1)])
    return kkt_certificate(M, b, l1_w, E, e, G, h, x, tol=tol)


# ------------------------------------------------------------------ the builders
@pytest.mark.parametrize("name", list(zoo.CASES))
def test_cases_have_their_shapes_and_are_seeded(name):
    case = zoo.build(name, seed=3)
    assert (case.m, case.p, case.T, case.T_ini, case.horizon) == SHAPES[name]
    again = zoo.build(name, seed=3)
    np.testing.assert_array_equal(case.u, again.u)
    np.testing.assert_array_equal(case.y, again.y)
    other = zoo.build(name, seed=4)
    assert not np.array_equal(case.u, other.u)
    assert case.reg_g == next(iter(case.lambda_g))
    A, B, C, D = case.plant.matrices
    # the data are the plant's (up to the measurement noise of the case)
    assert case.reference.shape[1] == case.p and case.x0.shape == (A.shape[0],)


def test_pulley_realises_the_peer_transfer_function():
    num = [0.28261, 0.50666]
    den = [1.0, -1.41833, 1.58939, -1.31608, 0.88642]
    u = np.random.default_rng(0).standard_normal((60, 1))
    _, y_tf = scipy.signal.dlsim((num, den, 0.05), u)
    _, y = zoo.pulley_plant().simulate_open_loop(u)
    np.testing.assert_allclose(y, y_tf, rtol=1e-10, atol=1e-10)


def test_coupled_masses_is_the_forward_euler_model():
    plant = zoo.coupled_masses_plant()
    x = np.array([0.3, -0.2, 0.1, 0.4])
    u = np.array([1.5, -0.5])
    x1, v1, x2, v2 = x
    # forces on each mass: own spring and damper, the coupling spring and damper, its drive
    a1 = -2.0 * x1 - 0.3 * v1 - 1.0 * (x1 - x2) - 0.1 * (v1 - v2) + u[0]
    a2 = -2.0 * x2 - 0.3 * v2 - 1.0 * (x2 - x1) - 0.1 * (v2 - v1) + u[1]
    expected = x + 0.05 * np.array([v1, a1, v2, a2])
    xs, y = plant.simulate_open_loop(u[None, :], x0=x)
    np.testing.assert_allclose(xs[1], expected, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(y[0], x)


def test_cases_record_what_the_library_cannot_express():
    assert "du_max" in zoo.build("coupled-masses").unsupported
    for name in ("two-tank", "pulley-long"):
        case = zoo.build(name)
        # the hard past window as an exact ℓ1 penalty
        assert "hard_past_window" in case.unsupported
        assert case.reg_y == "l1" and case.lambda_y >= 1e6
    lin = zoo.build("linear-3x3")
    assert {"no_g_regularizer", "u_ini_slack"} <= set(lin.unsupported)
    assert lin.lambda_g["l2"] <= 1e-6
    assert zoo.build("infeasible-3x3").expect == "infeasible"


def test_stress_cases_stress_what_they_say():
    rocket = zoo.build("rocket-like")
    assert 1e9 <= zoo.hankel_condition(rocket) <= 1e10
    scale = zoo.build("chain-scale")
    assert scale.p >= 6 and scale.T >= 1000 and scale.horizon >= 50
    for name in ("unstable-2x2", "linear-3x3"):
        A = zoo.build(name).plant.matrices[0]
        assert np.abs(np.linalg.eigvals(A)).max() > 1.0
    tiny = zoo.build("tiny-windows")
    sizes = [np.abs(w[1]).max() for w in tiny.windows]
    assert min(sizes) < 1e-8 and max(sizes) <= 1e-4


def test_unknown_case_and_regularizer_are_refused():
    with pytest.raises(ValueError, match="name"):
        zoo.build("nope")
    with pytest.raises(ValueError, match="reg_g"):
        zoo.build("pulley", T=50).deepc_kwargs("projection")


# ------------------------------------------------------------------ certified, exact
def _windows_agree(name: str, reg: str, k: int = 2) -> None:
    case = _build(name)
    ctrl = DeePC(**case.deepc_kwargs(reg))
    for window in zoo.replay_windows(case, k, seed=5):
        sol = ctrl.solve(*window)
        assert sol.status == "solved", (name, reg, sol.status)
        ref = _reference(case, reg, window)
        assert sol.cost == pytest.approx(ref["cost"], rel=COST_AGREEMENT_RTOL, abs=1e-9)


def _closed_loop_certified(name: str, reg: str, steps: int = 8) -> None:
    case = _build(name)
    ctrl = DeePC(**case.deepc_kwargs(reg))
    res = simulate(
        case.plant,
        ctrl,
        steps=steps + case.T_ini,
        reference=case.reference,
        x0=case.x0,
        noise=case.noise,
        seed=2,
    )
    controlled = [s for s in res.status if s != "open-loop"]
    assert controlled and all(s == "solved" for s in controlled), set(controlled)


@pytest.mark.parametrize("reg", ["native", "other"])
@pytest.mark.parametrize("name", FAST)
def test_windows_are_certified_and_match_the_reference(name, reg):
    regs = list(_build(name).lambda_g)
    _windows_agree(name, regs[0] if reg == "native" else regs[1])


@pytest.mark.parametrize("name", FAST)
def test_short_closed_loop_is_certified_at_every_step(name):
    _closed_loop_certified(name, next(iter(_build(name).lambda_g)))


@pytest.mark.slow
@pytest.mark.parametrize("name", SLOW)
def test_large_cases_are_certified_and_match_the_reference(name):
    _windows_agree(name, next(iter(_build(name).lambda_g)), k=1)


# ------------------------------------------------------------------ issue 22: known failures
# measured on this machine (AMD EPYC, proxqp default, fallback daqp), seed 0
# (the ℓ2 and projection cases were certified after the optimality gap's floor check_tol·cost_scale
# and DAQP's tight proximal re-solve landed; the ℓ1 ones, and the tiny ℓ1/ℓ1 windows, since the
# active set of the window's ℓ1 limit, deepc_casadi/tiny.py)


def _at_rest_params():
    for reg in ("l1", "l2", "projection"):
        for off in (0.0, 1e-12, 1e-9):
            yield pytest.param(reg, off, id=f"{reg}-{off:g}")


@pytest.mark.parametrize(("reg", "offset"), list(_at_rest_params()))
def test_a_plant_at_rest_on_its_reference_is_certified(reg, offset):
    case = zoo.build("at-rest", offsets=(offset,))
    ctrl = DeePC(**case.deepc_kwargs(reg))
    window = case.windows[0]
    sol = ctrl.solve(*window)
    assert sol.status == "solved", sol.status
    # the plan stays at rest, to the size of the offset
    assert np.abs(sol.u).max() <= 1e3 * offset + 1e-10
    # g = 0, σ = -y_ini is feasible: the optimum costs at most λ_y reg_y(y_ini) (0 at offset
    # 0, where g = 0 is optimal, J >= 0)
    y_ini = window[1].reshape(-1)
    trivial = case.lambda_y * (np.abs(y_ini).sum() if case.reg_y == "l1" else y_ini @ y_ini)
    assert sol.cost <= trivial + 1e-14
    if offset and reg != "projection":
        assert _certificate(case, reg, window, sol)["ok"]


def test_the_at_rest_closed_loop_is_certified():
    case = zoo.build("at-rest")
    ctrl = DeePC(**case.deepc_kwargs("l2"))
    res = simulate(case.plant, ctrl, steps=12, reference=0.0, x0=np.zeros(4))
    controlled = [s for s in res.status if s != "open-loop"]
    assert all(s == "solved" for s in controlled), set(controlled)


def _tiny_params():
    for k, scale in enumerate((1e-9, 1e-7, 1e-5, 1e-4)):
        yield pytest.param(k, id=f"{scale:g}")


@pytest.mark.parametrize("k", list(_tiny_params()))
def test_a_tiny_past_window_with_l1_l1_is_certified_and_optimal(k):
    case = zoo.build("tiny-windows")
    ctrl = DeePC(**case.deepc_kwargs("l1"))
    window = case.windows[k]
    sol = ctrl.solve(*window)
    assert sol.status == "solved", sol.status
    assert _certificate(case, "l1", window, sol)["ok"]


@pytest.mark.parametrize("reg", ["l2", "l1"])
def test_an_infeasible_window_is_not_reported_solved(reg):
    case = zoo.build("infeasible-3x3")
    window = zoo.replay_windows(case, 1, seed=5)[0]
    with pytest.raises(RuntimeError):  # the reference finds no optimum either
        _reference(case, reg, window)
    sol = DeePC(**case.deepc_kwargs(reg)).solve(*window)
    assert not sol.solved


@pytest.mark.parametrize("reg", ["l2", "l1"])
def test_an_infeasible_window_is_reported_infeasible(reg):
    case = zoo.build("infeasible-3x3")
    window = zoo.replay_windows(case, 1, seed=5)[0]
    sol = DeePC(**case.deepc_kwargs(reg)).solve(*window)
    assert sol.status.startswith("infeasible: "), sol.status
    assert sol.outcome is Outcome.INFEASIBLE and not sol.ok
    # the solver's claim verified at once: no polish of a non-answer, no fallback solver
    assert "fallback_solver" not in sol.info and sol.info["times"]["polish"] == 0.0


@pytest.mark.slow
def test_the_ill_conditioned_rocket_closed_loop_is_certified():
    _closed_loop_certified("rocket-like", "l1", steps=3)


def test_closed_loop_applies_the_policy_to_the_plant():
    """``zoo.closed_loop`` against the plant's own recursion: a policy of a fixed input
    sequence gives the outputs of ``x⁺ = Ax + Bu``, ``y = Cx`` plus the case's noise, and
    each window handed to the policy holds the last ``T_ini`` samples."""
    case = zoo.build("linear-3x3")
    A, B, C, _ = case.plant.matrices
    steps, Ti = 6, case.T_ini
    rng = np.random.default_rng(0)
    u_seq = rng.normal(size=(steps, case.m))
    seen = []

    def policy(k, w):
        seen.append(w)
        return u_seq[k]

    us, ys = zoo.closed_loop(case, steps, policy, seed=4)
    x = np.asarray(case.x0, dtype=float)
    noise_rng = np.random.default_rng(4)
    for t in range(steps + Ti):
        y = C @ x
        if case.noise is not None:
            y = y + case.noise.sample(1, case.p, case.plant.dt, noise_rng)[0]
        np.testing.assert_allclose(ys[t], y, rtol=0, atol=1e-12)
        u = np.zeros(case.m) if t < Ti else u_seq[t - Ti]
        np.testing.assert_array_equal(us[t], u)
        x = A @ x + B @ u
    for k, (u_ini, y_ini, y_ref) in enumerate(seen):
        np.testing.assert_array_equal(u_ini, us[k : k + Ti])
        np.testing.assert_array_equal(y_ini, ys[k : k + Ti])
        np.testing.assert_array_equal(y_ref, case.reference_at(k))
