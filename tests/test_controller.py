"""DeePC.solve against independent formulations of DESIGN §4."""

import numpy as np
import pytest
from faults import WrappedBackend

from deepc_casadi import DeePC, DeePCSolution
from deepc_casadi.backends import BackendResult

from reference import mpc_reference, random_data, random_system, reference_deepc, window_from_sim

REGS = [(g, y) for g in ("l1", "l2", "projection") for y in ("l1", "l2")]


def _system(seed, n=3, m=2, p=2, T=120, noise=0.02):
    rng = np.random.default_rng(seed)
    A, B, C, D = random_system(n, m, p, rng)
    u, y = random_data(A, B, C, D, T, rng, u_std=1.0, noise_std=noise)
    return rng, (A, B, C, D), u, y


@pytest.mark.slow
@pytest.mark.parametrize("reg_g,reg_y", REGS)
@pytest.mark.parametrize("bounded", [False, True], ids=["free", "bounds"])
@pytest.mark.parametrize("seed", [0, 1])
def test_matches_cvxpy_reference(reg_g, reg_y, bounded, seed):
    rng, sys_, u, y = _system(seed, m=1 + seed, p=2 - seed)
    p = y.shape[1]
    Ti, N = 3, 6
    kw = dict(
        Q=np.diag(np.linspace(1.0, 3.0, p)),
        R=0.5,
        lambda_g=0.2,
        lambda_y=50.0,
        reg_g=reg_g,
        reg_y=reg_y,
    )
    if bounded:
        kw.update(u_min=-0.4, u_max=0.5, y_min=-1.5 * np.ones(p), y_max=2.0)
    ctrl = DeePC(u, y, T_ini=Ti, horizon=N, **kw)
    for k in range(3):
        u_ini, y_ini = u[20 + 7 * k : 20 + 7 * k + Ti], y[20 + 7 * k : 20 + 7 * k + Ti]
        y_ref = rng.normal(size=p)
        sol = ctrl.solve(u_ini, y_ini, y_ref)
        ref = reference_deepc(u, y, Ti, N, u_ini, y_ini, y_ref, **kw)
        assert sol.status == "solved", sol.info
        assert sol.cost == pytest.approx(ref["cost"], rel=1e-5)
        if bounded:
            assert np.all(sol.u >= -0.4 - 1e-9) and np.all(sol.u <= 0.5 + 1e-9)
        if reg_g == "l2":  # strictly convex in g: the plans are unique
            np.testing.assert_allclose(sol.g, ref["g"], atol=1e-5 * np.abs(ref["g"]).max())
        if reg_g != "l1":
            np.testing.assert_allclose(sol.u, ref["u"], atol=1e-4 * (1 + np.abs(ref["u"]).max()))
            np.testing.assert_allclose(sol.y, ref["y"], atol=1e-4 * (1 + np.abs(ref["y"]).max()))


def test_cost_is_J_at_returned_point(paper_data):
    """cost = J(g, σ) recomputed from the returned trajectories (no ½, constants included)."""
    _, u, y = paper_data
    Q, R = 100.0, 1.0
    ctrl = DeePC(u, y, T_ini=2, horizon=12, Q=Q, R=R, lambda_g=0.03, lambda_y=1e4)
    r = np.array([0.02, -0.01])
    sol = ctrl.solve(u[50:52], y[50:52], r)
    J = Q * np.sum((sol.y - r) ** 2) + R * np.sum(sol.u**2)
    J += 0.03 * np.abs(sol.g).sum() + 1e4 * np.abs(sol.sigma_y).sum()
    assert sol.cost == pytest.approx(J, rel=1e-12)
    np.testing.assert_allclose(ctrl.spec.Up @ sol.g, u[50:52].ravel(), atol=1e-12)
    np.testing.assert_allclose(
        ctrl.spec.Yp @ sol.g, y[50:52].ravel() + sol.sigma_y.ravel(), atol=1e-12
    )


@pytest.mark.parametrize("reg_g", ["l1", "l2", "projection"])
def test_coulson_equivalence_with_model_based_mpc(reg_g):
    """Noise-free LTI data, λ_g → 0, no bounds: DeePC plan = MPC plan from the true model."""
    rng = np.random.default_rng(7)
    n, m, p = 3, 1, 2
    A, B, C, D = random_system(n, m, p, rng)
    u, y = random_data(A, B, C, D, 150, rng)
    Ti, N = 4, 8
    Q, R = np.diag([2.0, 1.0]), 0.3
    lam = {"l1": 1e-7, "l2": 1e-10, "projection": 1e-6}[reg_g]
    ctrl = DeePC(
        u,
        y,
        T_ini=Ti,
        horizon=N,
        Q=Q,
        R=R,
        lambda_g=lam,
        lambda_y=1e6,
        reg_g=reg_g,
        reg_y="l2",
        order=n,
    )
    for _ in range(3):
        u_ini, y_ini, x_t = window_from_sim(A, B, C, D, Ti, rng)
        y_ref = rng.normal(size=p)
        mpc = mpc_reference(A, B, C, D, x_t, N, y_ref, Q, R)
        sol = ctrl.solve(u_ini, y_ini, y_ref)
        assert sol.solved, sol.status
        np.testing.assert_allclose(sol.u, mpc["u"], atol=1e-6)
        np.testing.assert_allclose(sol.y, mpc["y"], atol=1e-6)


class _NearAnswer(WrappedBackend):
    """A primary that answers the optimum ``(x, w)`` moved by a relative 1e-3, with
    multipliers of 1e-6 of the largest on every inactive row (an interior-point answer): near
    the optimum, and no active set to polish."""

    def __init__(self, inner, x, w) -> None:
        super().__init__(inner)
        self.x, self.w = x * (1 + 1e-3), w * (1 + 1e-3)
        self.w[w == 0] = 1e-6 * np.abs(w).max()

    def solve(self, *args):
        return BackendResult(self.x, np.zeros(0), self.w, True, "near")


def test_an_active_set_fallback_starts_from_the_failed_answer():
    """The third window of the Coulson test (ℓ1, λ_g = 1e-7, λ_y = 1e6): DAQP from a cold
    start stops 2e-4 above the optimum; as the fallback of a primary whose answer was near
    the optimum (proxsuite's AVX-512 path, warm-started) it starts from that answer and
    certifies the plan of a warm-started DAQP."""
    rng = np.random.default_rng(7)
    n, m, p = 3, 1, 2
    A, B, C, D = random_system(n, m, p, rng)
    u, y = random_data(A, B, C, D, 150, rng)
    windows = []
    for _ in range(3):
        u_ini, y_ini, _ = window_from_sim(A, B, C, D, 4, rng)
        windows.append((u_ini, y_ini, rng.normal(size=p)))
    kw = dict(T_ini=4, horizon=8, Q=np.diag([2.0, 1.0]), R=0.3, lambda_g=1e-7, lambda_y=1e6)
    kw.update(reg_g="l1", reg_y="l2", order=n)
    ref = DeePC(u, y, solver="daqp", fallback_solver=None, **kw)
    for w in windows:
        want = ref.solve(*w)
        assert want.solved, want.status
    x_opt, w_opt = ref._last.x, ref._last.w
    cold = DeePC(u, y, solver="daqp", fallback_solver=None, **kw).solve(*windows[2])
    assert not cold.solved  # what the fallback would answer without the start
    ctrl = DeePC(u, y, solver="proxqp", fallback_solver="daqp", **kw)
    ctrl.reuse_active_set = False
    ctrl.wrap_backends(lambda b, k: _NearAnswer(b, x_opt, w_opt) if k == 0 else b)
    sol = ctrl.solve(*windows[2])
    assert sol.solved and sol.info["solver"] == "daqp", sol.status
    assert not sol.info["primary"]["status"] == "solved"
    np.testing.assert_allclose(sol.u, want.u, atol=1e-9)
    assert sol.cost == pytest.approx(want.cost, rel=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("reg_g,reg_y", REGS)
def test_proxqp_and_osqp_agree(paper_data, reg_g, reg_y):
    _, u, y = paper_data
    kw = dict(T_ini=2, horizon=12, reg_g=reg_g, reg_y=reg_y, u_min=-0.05, u_max=0.05)
    cp, co = DeePC(u, y, solver="proxqp", **kw), DeePC(u, y, solver="osqp", **kw)
    cp.reuse_active_set = co.reuse_active_set = False  # every window through the solvers
    r = np.array([0.03, 0.0])
    for k in (10, 200):
        a = cp.solve(u[k : k + 2], y[k : k + 2], r)
        b = co.solve(u[k : k + 2], y[k : k + 2], r)
        assert a.solved and b.solved, (a.status, b.status)
        assert a.cost == pytest.approx(b.cost, rel=1e-6)
        np.testing.assert_allclose(a.u, b.u, atol=1e-6 * 0.05)


def test_other_qpsolvers_name_passes_through(paper_data):
    _, u, y = paper_data
    c1 = DeePC(u, y, reg_g="l2", solver="clarabel")
    c2 = DeePC(u, y, reg_g="l2")
    a = c1.solve(u[:2], y[:2], [0.01, 0])
    b = c2.solve(u[:2], y[:2], [0.01, 0])
    assert a.solved and a.cost == pytest.approx(b.cost, rel=1e-6)


class _LyingBackend(WrappedBackend):
    """Returns the true solution slightly perturbed, and claims success."""

    name = "liar"

    def __init__(self, inner, rel):
        super().__init__(inner)
        self.rel = rel

    def solve(self, *a):
        r = self.inner.solve(*a)
        x = r.x * (1 + self.rel) + self.rel * np.abs(r.x).max()
        # multipliers that say "nothing active": no active-set guess is right
        return BackendResult(x, r.y, np.zeros_like(r.w), True, "solved", r.iterations)


class _NaNBackend(WrappedBackend):
    """Claims success with a non-finite answer (nothing to polish, nothing to certify)."""

    name = "nan"

    def solve(self, *a):
        r = self.inner.solve(*a)
        return BackendResult(np.full_like(r.x, np.nan), r.y, r.w, True, "solved", r.iterations)


@pytest.mark.parametrize("reg_g", ["l1", "l2"])
def test_wrong_answer_reported_as_solved_is_caught(paper_data, reg_g):
    """A perturbed answer claimed as solved: the checks alone (no polish) report it
    inaccurate; with the default polish it is either reported so or, when the polish's
    active-set steps reach the optimum from it, returned as the exact optimum."""
    _, u, y = paper_data
    honest = DeePC(u, y, reg_g=reg_g, reg_y="l1", fallback_solver=None)
    want = honest.solve(u[:2], y[:2], [0.01, 0.0])
    assert want.solved
    for polish in ("never", "always"):
        ctrl = DeePC(u, y, reg_g=reg_g, reg_y="l1", fallback_solver=None, polish=polish)
        ctrl.reuse_active_set = False  # the same window again would not reach the solver
        ctrl._backends[0][0] = _LyingBackend(ctrl._backends[0][0], 1e-3)
        bad = ctrl.solve(u[:2], y[:2], [0.01, 0.0])
        if polish == "never" or not bad.solved:
            assert not bad.solved and bad.status.startswith("inaccurate"), bad.status
        else:
            assert bad.info["polished"]
            np.testing.assert_allclose(bad.u, want.u, rtol=0, atol=1e-9)
            assert bad.cost == pytest.approx(want.cost, rel=1e-9)


@pytest.mark.parametrize(
    "solver,fallback,used", [("proxqp", "daqp", "daqp"), ("daqp", "auto", "proxqp")]
)
def test_fallback_solver_gives_second_opinion(paper_data, solver, fallback, used):
    """A wrong primary answer goes to the fallback; DAQP's default fallback is proxqp (the
    default DAQP would be no second opinion for DAQP itself)."""
    _, u, y = paper_data
    assert DeePC(u, y).fallback_solver == "daqp"
    assert DeePC(u, y, solver="daqp", fallback_solver="daqp").fallback_solver is None
    ref = DeePC(u, y, fallback_solver=None).solve(u[:2], y[:2], [0.01, 0.0])
    ctrl = DeePC(u, y, solver=solver, fallback_solver=fallback)
    assert ctrl.fallback_solver == used
    ctrl.reuse_active_set = False
    ctrl._backends[0][0] = _LyingBackend(ctrl._backends[0][0], 1e-3)
    sol = ctrl.solve(u[:2], y[:2], [0.01, 0.0])
    assert sol.solved and sol.info["fallback_solver"] == used
    assert sol.info["primary"]["status"].startswith("inaccurate")
    assert sol.cost == pytest.approx(ref.cost, rel=1e-6)


@pytest.mark.parametrize("lambda_y", [1e4, 3e4, 1e5])
def test_equality_residual_counts_in_the_primal_gap(lambda_y):
    """A review's noise-free window (3 inputs, 1 output, input bounds), ℓ2 on g, ℓ1 slack:
    DAQP's polished answer kept an equality residual of up to 2e-10 on a degenerate active
    set, λ_y turned it into a cost 1e-6..1.3e-4 above the optimum, and it was certified with
    a gap of 0. A certified answer must now be within check_tol of cvxpy's optimum, and its
    gap must account for the excess."""
    from pathlib import Path

    d = np.load(Path(__file__).parent / "data" / "degenerate_l1_slack.npz")
    u, y = d["u_data"], d["y_data"]
    Ti, N = int(d["T_ini"]), int(d["N"])
    kw = dict(
        Q=float(d["Q"]), R=float(d["R"]), lambda_g=float(d["lambda_g"]), lambda_y=lambda_y,
        reg_g="l2", reg_y="l1", u_min=d["u_min"], u_max=d["u_max"],
    )  # fmt: skip
    ref = reference_deepc(u, y, Ti, N, d["u_ini"], d["y_ini"], d["y_ref"], **kw)
    for fallback in ("auto", None):
        ctrl = DeePC(u, y, T_ini=Ti, horizon=N, solver="daqp", fallback_solver=fallback, **kw)
        sol = ctrl.solve(d["u_ini"], d["y_ini"], d["y_ref"])
        if fallback is None and not sol.solved:
            assert sol.status.startswith("inaccurate: optimality gap"), sol.status
            continue
        assert sol.solved, sol.status
        excess = (sol.cost - ref["cost"]) / ref["cost"]
        assert excess <= ctrl.check_tol + 1e-9
        assert sol.info["gap"] >= 0.5 * excess - 1e-9


def test_solver_failure_is_reported(paper_data):
    _, u, y = paper_data
    ctrl = DeePC(
        u, y, reg_g="l2", solver_options={"max_iter": 1}, polish=False, fallback_solver=None
    )
    sol = ctrl.solve(u[:2], y[:2], [0.01, 0.0], lambda_g=3.0)
    assert not sol.solved and sol.status.startswith(("solver", "inaccurate")), sol.status


def test_infeasible_bounds_not_solved():
    """Noise-free data: outputs cannot stay in a 1e-3 band for 12 steps with |u| <= 1e-6."""
    from plants import collect_data, paper_lti

    u, y = collect_data(paper_lti(), T=300, variance=1e-3, seed=0)
    ctrl = DeePC(u, y, reg_g="l2", y_min=1.0, y_max=1.001, u_min=-1e-6, u_max=1e-6)
    assert ctrl.fallback_solver == "daqp"
    sol = ctrl.solve(u[:2], y[:2], [1.0, 1.0])
    assert not sol.solved
    assert "primary" in sol.info  # the fallback was asked too


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(T_ini=0), "T_ini"),
        (dict(horizon=700), "exceeds the data length"),
        (dict(reg_g="l3"), "reg_g"),
        (dict(reg_y="huber"), "reg_y"),
        (dict(lambda_g=-1.0), "lambda_g"),
        (dict(lambda_y=np.nan), "lambda_y"),
        (dict(Q=np.ones((3, 3))), "Q must be"),
        (dict(R=-1.0), "R must be positive semidefinite"),
        (dict(u_min=1.0, u_max=0.0), "u_min > u_max"),
        (dict(y_min=[0.0, 0.0, 0.0]), "y_min must be"),
        (dict(solver="nosuchsolver"), "unknown solver 'nosuchsolver'; available"),
    ],
)
def test_bad_construction_arguments(paper_data, kwargs, match):
    _, u, y = paper_data
    with pytest.raises((ValueError, TypeError), match=match):
        DeePC(u, y, **kwargs)


def test_bad_online_arguments(paper_data):
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l2")
    with pytest.raises(ValueError, match=r"u_ini must have T_ini = 2 rows"):
        ctrl.solve(u[:3], y[:2], [0, 0])
    with pytest.raises(ValueError, match=r"y_ini must have 2 channel"):
        ctrl.solve(u[:2], y[:2, :1], [0, 0])
    bad = y[:2].copy()
    bad[1, 0] = np.inf
    with pytest.raises(ValueError, match="y_ini contains NaN or inf"):
        ctrl.solve(u[:2], bad, [0, 0])
    with pytest.raises(ValueError, match=r"y_ref must have shape \(2,\) or \(horizon=12, 2\)"):
        ctrl.solve(u[:2], y[:2], np.zeros((5, 2)))
    with pytest.raises(ValueError, match="lambda_g must be a finite number > 0"):
        ctrl.solve(u[:2], y[:2], [0, 0], lambda_g=0.0)
    with pytest.raises(ValueError, match="same number of samples"):
        DeePC(u, y[:-1])


@pytest.mark.parametrize("reg_g", ["l1", "l2"])
def test_array_arguments_take_the_short_path_to_the_same_answer(paper_data, monkeypatch, reg_g):
    """float64 arrays of the exact shapes (what simulate passes) skip the general argument
    reading; the parameters and answers equal those from lists read the general way, bit for
    bit, and bad arrays still raise the general path's errors."""
    import deepc_casadi.controller as controller

    _, u, y = paper_data
    calls = []
    check = controller.validation.check_solve_args
    monkeypatch.setattr(
        controller.validation,
        "check_solve_args",
        lambda *a: calls.append(1) or check(*a),
    )
    fast, general = DeePC(u, y, reg_g=reg_g), DeePC(u, y, reg_g=reg_g)
    traj = np.linspace([0.0, 0.0], [0.02, -0.01], 12)
    cases = [(10, np.zeros(2), None), (40, traj, 0.05), (70, np.array([0.01, 0.0]), None)]
    for k, r, lam in cases:
        a = fast.solve(u[k : k + 2], y[k : k + 2], r, lambda_g=lam)
        n_fast = len(calls)
        b = general.solve(u[k : k + 2].tolist(), y[k : k + 2].tolist(), r.tolist(), lambda_g=lam)
        assert n_fast == 0 and len(calls) == 1, "the array arguments took the general path"
        calls.clear()
        np.testing.assert_array_equal(fast._params, general._params)
        assert a.solved and b.solved
        assert a.cost == b.cost and a.lambda_g == b.lambda_g
        np.testing.assert_array_equal(a.u, b.u)
    # a λ_y override goes into the parameters; a u_ref sends the call the general way
    a = fast.solve(u[30:32], y[30:32], np.zeros(2), lambda_y=5e3)
    b = general.solve(u[30:32].tolist(), y[30:32].tolist(), [0.0, 0.0], lambda_y=5e3)
    np.testing.assert_array_equal(fast._params, general._params)
    assert a.cost == b.cost and a.lambda_y == b.lambda_y == 5e3
    calls.clear()
    ur = np.full(2, 0.01)
    a = fast.solve(u[30:32], y[30:32], np.zeros(2), u_ref=ur)
    assert len(calls) == 1, "a u_ref must take the general path"
    b = general.solve(u[30:32].tolist(), y[30:32].tolist(), [0.0, 0.0], u_ref=ur.tolist())
    np.testing.assert_array_equal(fast._params, general._params)
    assert a.cost == b.cost
    bad = y[:2].copy()
    bad[0, 1] = np.nan
    with pytest.raises(ValueError, match="y_ini contains NaN or inf"):
        fast.solve(u[:2], bad, np.zeros(2))
    bad_u = u[:2].copy()
    bad_u[1, 0] = -np.inf
    with pytest.raises(ValueError, match="u_ini contains NaN or inf"):
        fast.solve(bad_u, y[:2], np.zeros(2))
    for lam in (np.inf, np.nan, 0.0):
        with pytest.raises(ValueError, match="lambda_g must be a finite number > 0"):
            fast.solve(u[:2], y[:2], np.zeros(2), lambda_g=lam)
    before = fast._params.copy()
    with pytest.raises(ValueError, match="y_ref contains NaN or inf"):
        fast.solve(u[:2], y[:2], np.array([0.0, np.inf]))
    with pytest.raises(ValueError, match="u_ref contains NaN or inf"):
        fast.solve(u[:2].tolist(), y[:2], [0.0, 0.0], u_ref=[np.nan, 0.0])
    # a rejected call leaves the parameters as they were
    np.testing.assert_array_equal(fast._params, before)
    with pytest.raises(ValueError, match="lambda_g must be a finite number > 0"):
        fast.solve(u[:2], y[:2], np.zeros(2), lambda_g=-1.0)
    with pytest.raises(ValueError, match=r"u_ini must have T_ini = 2 rows"):
        fast.solve(u[:3], y[:2], np.zeros(2))
    # other dtypes are read the general way, to the same answer
    c = fast.solve(u[10:12].astype(np.float32), y[10:12], np.zeros(2))
    d = general.solve(u[10:12].astype(np.float32).tolist(), y[10:12].tolist(), [0.0, 0.0])
    assert c.cost == d.cost


def test_reference_trajectory_and_u_ref(paper_data):
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l2", reg_y="l2", lambda_g=1e-3)
    r = np.linspace([0, 0], [0.05, -0.02], 12)
    ur = np.full((12, 2), 0.01)
    sol = ctrl.solve(u[:2], y[:2], r, u_ref=ur)
    ref = reference_deepc(
        u,
        y,
        2,
        12,
        u[:2],
        y[:2],
        r,
        Q=100.0,
        R=1.0,
        lambda_g=1e-3,
        lambda_y=1e4,
        reg_g="l2",
        reg_y="l2",
        u_ref=ur,
    )
    assert sol.solved and sol.cost == pytest.approx(ref["cost"], rel=1e-5)


def test_make_step_returns_first_input_and_falls_back(paper_data):
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l2", u_min=-0.01, u_max=0.01, fallback_solver=None)
    u0 = ctrl.make_step(u[:2], y[:2], [0.01, 0.0])
    sol = ctrl.last_solution
    assert ctrl.last_step_status == "solved"
    np.testing.assert_array_equal(u0, sol.u[0])
    # a failing solver: the shifted plan, then 0 once the plan is used up
    ctrl.reuse_active_set = False
    ctrl._backends[0][0] = _NaNBackend(ctrl._backends[0][0])
    for k in range(1, 14):
        uk = ctrl.make_step(u[:2], y[:2], [0.01, 0.0])
        assert ctrl.last_step_status.endswith("-> fallback")
        expect = sol.u[k] if k < 12 else np.zeros(2)
        np.testing.assert_array_equal(uk, expect)
    ctrl.reset()
    assert ctrl.last_solution is None


def _windows(u, y, starts, Ti=2):
    return [(u[k : k + Ti], y[k : k + Ti]) for k in starts]


@pytest.mark.slow
@pytest.mark.parametrize("bounded", [False, True], ids=["free", "bounds"])
def test_l1_screening_equals_full_problem_and_reference(paper_data, bounded, monkeypatch):
    """The screened ℓ1 dual (working set of rows, all rows checked) gives the optimum of the
    full problem: same cost as the unscreened solve and as the cvxpy reference."""
    from deepc_casadi.backends import screening

    # the working sets under test: after these independent windows' full solves the wide
    # start (tests/test_screening_wide.py) would solve every row
    monkeypatch.setattr(screening, "WIDE_RETRY", 1)
    _, u, y = paper_data
    kw = dict(T_ini=2, horizon=12, reg_g="l1", reg_y="l1")
    if bounded:
        kw.update(u_min=-0.05, u_max=0.05)
    scr = DeePC(u, y, **kw, fallback_solver=None)
    full = DeePC(u, y, **kw, fallback_solver=None, solver_options={"screening": False})
    scr.reuse_active_set = full.reuse_active_set = False
    be = scr._backends[0][0].inner
    assert type(be).__name__ == "ScreenedBackend"
    n_rows = scr.form.n_in
    used = []
    r = np.array([0.03, -0.01])
    for u_ini, y_ini in _windows(u, y, [10, 11, 12, 40, 41, 300]):
        a, b = scr.solve(u_ini, y_ini, r), full.solve(u_ini, y_ini, r)
        assert a.solved and b.solved, (a.status, b.status)
        used.append(be.last_info["rows"])
        ref = reference_deepc(
            u,
            y,
            2,
            12,
            u_ini,
            y_ini,
            r,
            Q=100.0,
            R=1.0,
            lambda_g=0.03,
            lambda_y=1e4,
            reg_g="l1",
            reg_y="l1",
            **({"u_min": -0.05, "u_max": 0.05} if bounded else {}),
        )
        assert a.cost == pytest.approx(b.cost, rel=1e-8)
        assert a.cost == pytest.approx(ref["cost"], rel=1e-5)
        # the checks are those of the full problem: every row of the dual holds
        Cx = scr._checker.Cd @ scr._last.x
        lo, hi = scr._last.lo, scr._last.hi
        assert np.all(Cx <= hi + 1e-9) and np.all(Cx >= lo - 1e-9)
    # the working set really was smaller than the problem in most steps
    assert sum(n < n_rows for n in used) >= 3, used


def test_l1_screening_prediction_is_used_and_exact(paper_data, monkeypatch):
    """With active-set reuse on, the controller hands the screening the KKT point of the
    previous active set (a prediction) and the working set is picked around it; the answers
    equal the unscreened solve, also when the prediction is wrong (another window's point),
    which costs rounds, never correctness."""
    from deepc_casadi.backends import screening

    # the working sets under test, not the wide start after a full solve (its own test)
    monkeypatch.setattr(screening, "WIDE_RETRY", 1)
    _, u, y = paper_data
    kw = dict(reg_g="l1", reg_y="l1", fallback_solver=None)
    scr, full = DeePC(u, y, **kw), DeePC(u, y, **kw, solver_options={"screening": False})
    be = scr._backends[0][0].inner
    assert scr._backends[0][0].uses_prediction
    predicted, scored = [], []
    real_predict, real_closeness = be.predict, be._closeness

    def spy_predict(x, yv, w):
        predicted.append(x.copy())
        real_predict(x, yv, w)

    def spy_closeness(x, lo, hi):
        scored.append(x.copy())
        return real_closeness(x, lo, hi)

    be.predict, be._closeness = spy_predict, spy_closeness
    r = np.array([0.02, -0.01])
    for k in range(100, 108):
        n_pred = len(predicted)
        scored.clear()
        a, b = scr.solve(u[k : k + 2], y[k : k + 2], r), full.solve(u[k : k + 2], y[k : k + 2], r)
        assert a.solved and b.solved, (a.status, b.status)
        assert a.cost == pytest.approx(b.cost, rel=1e-8)
        assert be._hint is None  # a prediction serves one step only
        if len(predicted) > n_pred and "full" not in be.last_info:
            # the first working set was scored at the prediction of this very step
            np.testing.assert_array_equal(scored[0], predicted[-1])
    assert len(predicted) >= 4  # the ℓ1 support moves between windows: most steps miss
    # a wrong but plausible prediction: the solution of the window three steps later
    scr.reuse_active_set = False  # keep the planted prediction: no fresh one this step
    other = DeePC(u, y, **kw, solver="daqp")
    rounds = []
    for k in (200, 201, 202):
        assert other.solve(u[k + 3 : k + 5], y[k + 3 : k + 5], r).solved
        be.predict(other._last.x, np.zeros(0), other._last.w)
        a, b = scr.solve(u[k : k + 2], y[k : k + 2], r), full.solve(u[k : k + 2], y[k : k + 2], r)
        assert a.solved and b.solved, (a.status, b.status)
        assert a.cost == pytest.approx(b.cost, rel=1e-8)
        rounds.append(be.last_info)
    # the wrong prediction was worked through on working sets at least once
    assert any(i["rows"] < scr.form.n_in for i in rounds), rounds


def test_screening_follows_steps_answered_without_it(paper_data):
    """A step answered by the fallback solver (the primary crashed) or by the reused active
    set still becomes the screening's previous solution: the next step starts from a working
    set around it instead of the full problem, and a stale prediction is not carried over."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1")
    be = ctrl._backends[0][0].inner
    r = np.array([0.02, -0.01])
    assert ctrl.solve(u[100:102], y[100:102], r).solved
    real_solve = be.solve

    def crash(*args):
        raise RuntimeError("injected")

    be.solve = crash
    sol = ctrl.solve(u[101:103], y[101:103], r)
    assert sol.solved and sol.info["fallback_solver"] == "daqp"
    assert be._hint is None
    be.solve = real_solve
    np.testing.assert_array_equal(be._prev[0], ctrl._last.x)  # the fallback's solution
    ctrl.reuse_active_set = False
    sol = ctrl.solve(u[102:104], y[102:104], r)
    assert sol.solved
    assert be.last_info.get("full") != "no previous solution", be.last_info
    ref = DeePC(u, y, reg_g="l1", reg_y="l1", solver="daqp")
    assert sol.cost == pytest.approx(ref.solve(u[102:104], y[102:104], r).cost, rel=1e-8)


def test_screening_adds_violated_rows(paper_data):
    """A working set that misses active rows is repaired: the rows violated at the reduced
    solution are added (or the full problem is solved), never returned as they are."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", fallback_solver=None)
    ctrl.reuse_active_set = False
    be = ctrl._backends[0][0].inner
    assert ctrl.solve(u[10:12], y[10:12], [0.0, 0.0]).solved
    # a far-away window and reference: the previous solution predicts the rows badly
    sol = ctrl.solve(u[400:402], y[400:402], [0.05, -0.05])
    ref = DeePC(u, y, reg_g="l1", reg_y="l1", solver="daqp", fallback_solver=None)
    assert sol.solved and sol.cost == pytest.approx(
        ref.solve(u[400:402], y[400:402], [0.05, -0.05]).cost, rel=1e-8
    )
    assert be.last_info["rounds"] >= 2 or be.last_info.get("full"), be.last_info


@pytest.mark.parametrize("rows", [[-4, -3, -2, -1], [2, 3, 4, 5], [5, 1, 3], [0]])
def test_screened_rows_are_the_rows_given(rows):
    """The screening's copy (or view, for a range) of the screenable rows holds exactly the
    rows given, also as negative or unsorted indices."""
    import scipy.sparse as sp

    from deepc_casadi.backends.proxqp import ProxQPBackend
    from deepc_casadi.backends.screening import ScreenedBackend

    C = np.arange(24.0).reshape(6, 4)
    sb = ScreenedBackend(lambda r: ProxQPBackend(), np.array(rows))
    eye = sp.identity(4, format="csc")
    none = sp.csc_matrix((0, 4))
    sb.setup(eye, np.zeros(4), none, np.zeros(0), sp.csc_matrix(C), -np.ones(6), np.ones(6))
    np.testing.assert_array_equal(sb._Cs, C[np.array(rows)])


def test_screening_option_is_validated(paper_data):
    _, u, y = paper_data
    with pytest.raises(TypeError, match="screening"):
        DeePC(u, y, solver_options={"screening": "yes"})


def test_working_sets_start_with_a_smaller_penalty(paper_data):
    """Screened working sets of up to 80 rows reach proxsuite with μ_in = 1e-3, larger ones
    and the full problem with proxsuite's default; a user's ``mu_in`` reaches all, a bad one
    is refused."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l1", reg_y="l1", fallback_solver=None)
    ctrl.reuse_active_set = False
    be = ctrl._backends[0][0].inner
    for k in (10, 11, 12):
        assert ctrl.solve(u[k : k + 2], y[k : k + 2], [0.0, 0.0]).solved
    assert be._by_size, "no working set was solved"
    for rows, small in be._by_size.items():
        expected = 1e-3 if rows <= 80 else 0.1
        assert small._qp.settings.default_mu_in == pytest.approx(expected), rows
    assert be._full._qp.settings.default_mu_in == pytest.approx(0.1)
    mine = DeePC(u, y, reg_g="l1", reg_y="l1", solver_options={"mu_in": 0.05})
    mine.reuse_active_set = False
    for k in (10, 11, 12):
        assert mine.solve(u[k : k + 2], y[k : k + 2], [0.0, 0.0]).solved
    theirs = mine._backends[0][0].inner
    assert theirs._by_size, "no working set was solved"
    for small in [theirs._full, *theirs._by_size.values()]:
        assert small._qp.settings.default_mu_in == pytest.approx(0.05)
    for bad in (0.0, -1e-3, True, "small"):
        with pytest.raises((TypeError, ValueError), match="mu_in"):
            DeePC(u, y, solver_options={"mu_in": bad})


def test_reused_working_set_object_equals_a_fresh_one():
    """``setup_and_solve`` on a reused proxqp object (as the screening does every round)
    gives the iterations and the answer of a fresh object: no proximal parameter of the
    previous solve carries over (with ``mu_in`` given to proxsuite's ``init`` instead of its
    settings, μ_eq and ρ did: 43 iterations against 64 on the second problem)."""
    import scipy.sparse as sp

    from deepc_casadi.backends.proxqp import ProxQPBackend

    rng = np.random.default_rng(0)
    n, n_eq, n_in = 20, 5, 40
    G = rng.normal(size=(n, n))
    P = sp.csc_matrix(G @ G.T + np.eye(n))
    A = sp.csc_matrix(rng.normal(size=(n_eq, n)))
    C = sp.csc_matrix(rng.normal(size=(n_in, n)))
    opts = {"mu_in": 1e-3, "preconditioner": False}
    reused = ProxQPBackend(opts)
    for k in range(4):
        r = np.random.default_rng(k)
        # feasible by construction: x0 satisfies the equalities and lies inside the rows
        x0, q = r.normal(size=n), r.normal(size=n)
        b, cx = A @ x0, C @ x0
        lo, hi = cx - np.abs(r.normal(size=n_in)) - 0.1, cx + np.abs(r.normal(size=n_in)) + 0.1
        a = reused.setup_and_solve(P, q, A, b, C, lo, hi)
        f = ProxQPBackend(opts).setup_and_solve(P, q, A, b, C, lo, hi)
        assert a.ok and f.ok
        assert a.iterations == f.iterations, k
        np.testing.assert_allclose(a.x, f.x, atol=1e-8)


@pytest.mark.parametrize("reg_g,reg_y", [("l1", "l1"), ("l2", "l1"), ("projection", "l2")])
def test_active_set_reuse_equals_solver_path(paper_data, reg_g, reg_y):
    """Steps answered from the previous active set equal the steps solved by the solver."""
    _, u, y = paper_data
    kw = dict(reg_g=reg_g, reg_y=reg_y, u_min=-0.05, u_max=0.05, fallback_solver=None)
    fast, slow = DeePC(u, y, **kw), DeePC(u, y, **kw)
    slow.reuse_active_set = False
    r = np.array([0.02, 0.0])
    reused = 0
    # consecutive windows of one record, each solved twice (the repeat must be reused)
    for u_ini, y_ini in _windows(u, y, [100, 100, 101, 101, 102, 102]):
        a, b = fast.solve(u_ini, y_ini, r), slow.solve(u_ini, y_ini, r)
        assert a.solved and b.solved, (a.status, b.status)
        reused += a.info["solver"] == "reused active set"
        assert b.info["solver"] != "reused active set"
        assert a.cost == pytest.approx(b.cost, rel=1e-9)
        if reg_g != "l1":  # unique plans
            np.testing.assert_allclose(a.u, b.u, atol=1e-9)
    assert reused >= 2


def test_stale_active_set_is_rejected(paper_data):
    """The previous active set is used only when it verifies: after a jump of the reference
    the step goes to the solver and still matches an independent solve."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l2", reg_y="l1", u_min=-0.01, u_max=0.01, fallback_solver=None)
    assert ctrl.solve(u[50:52], y[50:52], [0.0, 0.0]).solved
    sol = ctrl.solve(u[50:52], y[50:52], [0.5, -0.5])  # saturates the inputs
    assert sol.solved and sol.info["solver"] != "reused active set"
    ref = reference_deepc(
        u,
        y,
        2,
        12,
        u[50:52],
        y[50:52],
        np.array([0.5, -0.5]),
        Q=100.0,
        R=1.0,
        lambda_g=0.03,
        lambda_y=1e4,
        reg_g="l2",
        reg_y="l1",
        u_min=-0.01,
        u_max=0.01,
    )
    assert sol.cost == pytest.approx(ref["cost"], rel=1e-5)


def _cycling_daqp(monkeypatch, calls: list):
    """DAQP whose solves with a fixed proximal weight report cycling (exit flag -2), as it
    did on ℓ1 duals of unit-scale data before their variables were scaled; the calls are
    recorded as ``(eps_prox, time_limit, exit flag)``."""
    import functools

    import deepc_casadi.backends.daqp as daqp_backend

    solve = daqp_backend._daqp.solve

    @functools.wraps(solve)
    def cycling(*args, **kw):
        x, fval, flag, info = solve(*args, **kw)
        if kw.get("eps_prox", 0.0) > 0.0:
            flag = -2
        calls.append((kw.get("eps_prox"), kw.get("time_limit"), flag))
        return x, fval, flag, info

    monkeypatch.setattr(daqp_backend._daqp, "solve", cycling)


def _unit_scale_l1(solver, **kw) -> tuple:
    from plants import GaussianNoise, collect_data, from_matrices

    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    plant = from_matrices(A, rng.normal(size=(3, 2)), rng.normal(size=(3, 3)), dt=0.1)
    u, y = collect_data(plant, T=80, variance=1.0, noise=GaussianNoise(1e-6), seed=0)
    return u, y, DeePC(u, y, 2, 5, reg_g="l1", solver=solver, fallback_solver=None, **kw)


def test_daqp_retries_a_cycling_solve_with_its_automatic_proximal_weight(monkeypatch):
    """A DAQP solve that cycles with the fixed proximal weight is retried once with DAQP's
    automatic choice (``eps_prox = -1``); a retry that converges is certified with proxqp's
    cost (on these windows about half of them do; the others end at the iteration limit
    and are reported unsolved)."""
    u, y, ref = _unit_scale_l1("proxqp")
    _, _, ctrl = _unit_scale_l1("daqp")
    calls: list = []
    _cycling_daqp(monkeypatch, calls)
    converged = 0
    for t in range(10, 80, 2):
        calls.clear()
        sol = ctrl.solve(u[t - 2 : t], y[t - 2 : t], np.ones(3))
        assert [(c[0] > 0, c[0] == -1.0, c[2]) for c in calls[:1]] == [(True, False, -2)]
        assert len(calls) == 2 and calls[1][0] == -1.0
        assert "after cycling" in sol.info["solver_status"]
        if calls[1][2] in (1, 2):
            converged += 1
            want = ref.solve(u[t - 2 : t], y[t - 2 : t], np.ones(3))
            assert sol.solved, sol.status
            assert want.solved and sol.cost == pytest.approx(want.cost, rel=1e-8)
        else:
            assert not sol.solved
    assert converged >= 5


def test_daqp_retry_shares_the_time_limits(monkeypatch):
    """The retry after cycling gets what is left of DAQP's own time_limit (and of the
    step's deadline), not a second full one."""
    import deepc_casadi.backends.daqp as daqp_backend

    if not daqp_backend._TIME_LIMIT:
        pytest.skip("this DAQP has no time_limit setting")
    u, y, ctrl = _unit_scale_l1("daqp", solver_options={"time_limit": 10.0})
    calls: list = []
    _cycling_daqp(monkeypatch, calls)
    ctrl.solve(u[8:10], y[8:10], np.ones(3))
    (eps1, lim1, flag1), (eps2, lim2, _) = calls
    assert flag1 == -2 and eps1 > 0 and eps2 == -1.0
    assert lim1 == 10.0 and 0.0 < lim2 < 10.0


def test_weights_as_other_real_numbers(paper_data):
    """Q and R given as Fractions or object arrays of Python numbers are the same weights as
    floats (only complex values, strings, bools and None are refused)."""
    from fractions import Fraction

    _, u, y = paper_data
    ref = DeePC(u, y, Q=100.0, R=np.array([1.0, 0.5]), codegen=False)
    other = DeePC(
        u, y, Q=Fraction(100), R=np.array([1, Fraction(1, 2)], dtype=object), codegen=False
    )
    np.testing.assert_array_equal(other.spec.Q, ref.spec.Q)
    np.testing.assert_array_equal(other.spec.R, ref.spec.R)


@pytest.mark.parametrize("reg_g", ["l2", "projection"])
def test_zero_weights_give_dense_qp_data(reg_g):
    # Q = R = 0 with an l2 slack: q is structurally zero; the QP data must still be read in
    # place (a sparse output shifted b, l, u into q's slots and every solve failed)
    from reference import reference_deepc

    rng = np.random.default_rng(5)
    A = np.array([[0.8, 0.3, 0.0], [0.0, 0.7, 0.2], [0.1, 0.0, 0.5]])
    B, C = rng.normal(size=(3, 2)), rng.normal(size=(2, 3))
    u, x, y = rng.normal(size=(120, 2)), np.zeros(3), []
    for uk in u:
        y.append(C @ x)
        x = A @ x + B @ uk
    y = np.array(y) + 0.01 * rng.normal(size=(120, 2))
    kw = dict(Q=0.0, R=0.0, lambda_g=0.03, lambda_y=1e4, reg_g=reg_g, reg_y="l2")
    ctrl = DeePC(u, y, T_ini=2, horizon=6, **kw)
    assert ctrl.form.data_fn.sparsity_out(0).is_dense()
    d = ctrl.qp_data(u[30:32], y[30:32], [0.5, -0.3])
    np.testing.assert_array_equal(d["q"], 0.0)
    sol = ctrl.solve(u[30:32], y[30:32], [0.5, -0.3])
    assert sol.status == "solved"
    ref = reference_deepc(u, y, 2, 6, u[30:32], y[30:32], np.array([0.5, -0.3]), **kw)
    assert sol.cost == pytest.approx(ref["cost"], rel=1e-5)


def test_osqp_reset_forgets_the_failed_iterate():
    # a failed step is followed by backend.reset(): the next solve must start like a fresh
    # OSQP (no warm start, initial rho), which OSQPBackend's reset used not to do
    import scipy.sparse as sp

    from deepc_casadi.backends.osqp import OSQPBackend

    rng = np.random.default_rng(0)
    n, m = 6, 8
    G = rng.normal(size=(n, n))
    P = sp.csc_matrix(G @ G.T + np.eye(n))
    C = sp.csc_matrix(rng.normal(size=(m, n)))
    A = sp.csc_matrix((0, n))
    q, lo, hi = rng.normal(size=n), -np.ones(m), np.ones(m)

    def fresh():
        be = OSQPBackend({"polishing": False})
        be.setup(P, q, A, np.zeros(0), C, lo, hi)
        return be

    ref = fresh().solve(P, False, q, np.zeros(0), lo, hi)
    used = fresh()
    used.solve(P, False, 10 * q, np.zeros(0), lo / 10, hi / 10)  # another problem first
    used.reset()
    again = used.solve(P, False, q, np.zeros(0), lo, hi)
    assert again.ok and again.iterations == ref.iterations
    np.testing.assert_allclose(again.x, ref.x, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("lam, factor", [(1e-6, 1.5), (3e-7, 3.0)])
def test_l1_gap_bounds_the_true_excess(lam, factor):
    # the answer of a larger λ_g is feasible in g and its ν lies outside |Mᵀν| <= λ_g by
    # (factor - 1)·λ_g, below the absolute row tolerance; the certificate must still bound
    # J(g) - J* (before, it was taken at that infeasible ν and came out ≈ -(factor - 1))
    from plants import GaussianNoise, collect_data, paper_lti

    u, y = collect_data(paper_lti(), T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=3)
    ctrl = DeePC(u, y, T_ini=2, horizon=12, lambda_g=lam, reg_y="l2", solver="daqp")
    ui, yi, r = u[100:102], y[100:102], np.array([0.01, 0.0])
    ref = reference_deepc(u, y, 2, 12, ui, yi, r, lambda_g=lam, reg_y="l2")
    assert ctrl.solve(ui, yi, r, lambda_g=lam * factor).solved
    last = ctrl._last
    d = ctrl.qp_data(ui, yi, r)
    res = BackendResult(last.x, np.zeros(0), last.w, True, "a larger λ_g's answer")
    times = dict.fromkeys(("data", "kkt_reuse", "solver", "polish", "checks"), 0.0)
    att = ctrl._stepper._evaluate(res, d["q"], d["b"], d["l"], d["u"], True, times)
    cost, status, info = att.cost, att.verdict.reason, att.verdict.info
    assert info["row_violation"] == pytest.approx((factor - 1) * lam, rel=1e-6)
    excess = (cost - ref["cost"]) / ref["cost"]
    assert excess > 1e-6  # really suboptimal ...
    # ... and the certificate says so, relative to max(|J|, check_tol·J_data) (problem.md)
    den = max(abs(cost), ctrl.check_tol * ctrl._checker.cost_scale)
    assert info["gap"] >= (cost - ref["cost"]) / den * (1 - 1e-3)
    assert status.startswith("inaccurate: optimality gap")


def test_qpsolvers_backend_says_why_it_found_nothing():
    import scipy.sparse as sp

    from deepc_casadi.backends.generic import QpsolversBackend

    be = QpsolversBackend("clarabel", {})
    P, A = sp.csc_matrix(np.eye(2)), sp.csc_matrix((0, 2))
    C = sp.csc_matrix(np.array([[1.0, 0.0], [1.0, 0.0]]))
    lo, hi = np.array([1.0, -np.inf]), np.array([np.inf, 0.0])  # x0 >= 1 and x0 <= 0
    be.setup(P, np.zeros(2), A, np.zeros(0), C, lo, hi)
    with pytest.warns(UserWarning):
        res = be.solve(P, False, np.zeros(2), np.zeros(0), lo, hi)
    assert not res.ok
    assert "clarabel found no solution" in res.status and "PrimalInfeasible" in res.status


def test_printed_controller_and_solution_say_what_they_are(paper_data):
    """The reprs name the settings and the outcome (not the data arrays), from the values
    given to the constructor and the solution's own fields."""
    import re

    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=3, horizon=7, lambda_g=0.25, reg_g="l2", reg_y="l2", solver="daqp")
    text = repr(ctrl)
    assert text.startswith("DeePC(m=2, p=2, T_ini=3, horizon=7, T=600 samples (Nc=591)")
    assert "reg_g='l2', reg_y='l2', lambda_g=0.25, lambda_y=10000" in text
    assert "solver='daqp', fallback_solver='proxqp'" in text
    n = int(re.search(r"(\d+) variables", text).group(1))
    # the row-space reduction: rank of [Up; Yp; Uf; Yf] (+ the slack), far below Nc
    assert n == ctrl.form.n and n < 100 and "row-space reduction" in text
    assert "[" not in text  # no array printed
    sol = ctrl.solve(u[-3:], y[-3:], [0.01, 0.0])
    text = repr(sol)
    assert text.startswith("DeePCSolution(status='solved', cost=")
    assert float(re.search(r"cost=([^,]+),", text).group(1)) == pytest.approx(sol.cost, rel=1e-5)
    assert "u: (7, 2), y: (7, 2)" in text and "[" not in text
    failed = DeePCSolution(
        sol.u, sol.y, sol.g, sol.sigma_y, float("nan"), "solver: cycling", 1e-3, 0.03, 1e4
    )
    assert "status='solver: cycling', cost=nan" in repr(failed)


def test_controller_pickles_and_copies_as_its_settings(paper_data):
    """pickle and copy.deepcopy rebuild the controller from its settings (with the values
    changed on the instance): the copy answers a window exactly as a controller built
    directly with those settings, and changing the caller's arrays afterwards changes
    nothing."""
    import copy
    import pickle

    _, u, y = paper_data
    u_mine = u.copy()
    ctrl = DeePC(u_mine, y, T_ini=2, horizon=8, reg_g="l2", u_max=0.5, solver="daqp")
    ctrl.lambda_g, ctrl.check_tol, ctrl.reuse_active_set = 0.2, 1e-7, False
    u_mine[:] = 0.0  # the caller reuses its array
    want = DeePC(u, y, T_ini=2, horizon=8, reg_g="l2", u_max=0.5, solver="daqp", lambda_g=0.2)
    w = want.solve(u[-2:], y[-2:], [0.01, 0.0])
    for clone in (pickle.loads(pickle.dumps(ctrl)), copy.deepcopy(ctrl)):
        assert clone.lambda_g == 0.2 and clone.check_tol == 1e-7
        assert clone.reuse_active_set is False and clone.solver == "daqp"
        np.testing.assert_array_equal(clone.u_data, u)
        sol = clone.solve(u[-2:], y[-2:], [0.01, 0.0])
        assert sol.solved and sol.lambda_g == 0.2
        np.testing.assert_allclose(sol.u, w.u, rtol=0, atol=1e-12)


def test_weights_set_on_the_instance_are_checked(paper_data):
    """ctrl.lambda_g / ctrl.lambda_y = value is checked like the constructor argument (a
    negative λ_g made the ℓ2 form report "solved" for a problem outside λ_g > 0)."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=8, reg_g="l2", reg_y="l2")
    for name in ("lambda_g", "lambda_y"):
        for bad in (-1.0, 0.0, float("nan"), "0.1", True):
            with pytest.raises((TypeError, ValueError), match=name):
                setattr(ctrl, name, bad)
    ctrl.lambda_g, ctrl.lambda_y = 0.5, 20.0
    sol = ctrl.solve(u[-2:], y[-2:], [0.01, 0.0])
    assert sol.solved and (sol.lambda_g, sol.lambda_y) == (0.5, 20.0)


def test_daqp_answer_short_of_its_optimum_is_polished():
    """A review's window: DAQP's proximal-point answer (stationarity residual 3e-7) carried a
    row too many in its active set; both polish guesses failed on a multiplier sign and the
    answer, certified by its gap (5.7e-7), was kept with a plan 1.9e-4 from the unique
    optimum. The polish's active-set steps now reach the optimum: the plan equals proxqp's
    polished one (cvxpy/Clarabel agree with it to 1.6e-10)."""
    import control

    from plants import GaussianNoise, collect_data, from_statespace

    A = np.array([[-1, 0.5, 0], [0, -2, 1], [0.3, 0, -0.5]])
    B = np.array([[1, 0], [0, 1], [0.5, 0.5]])
    C = np.array([[1, 0, 0], [0, 0, 1]])
    plant = from_statespace(control.ss(A, B, C, np.zeros((2, 2))), dt=0.2)
    u, y = collect_data(plant, T=300, variance=0.1, noise=GaussianNoise(1e-4), seed=0)
    s, t = 0.1, 186
    kw = dict(
        T_ini=4, horizon=12, R=0.1, reg_g="l1", lambda_g=0.3, reg_y="l2", u_min=-0.8, u_max=0.8
    )
    args = (u[t - 4 : t], y[t - 4 : t] * s, [0.3 * s, 0.1 * s])
    sol = DeePC(u, y * s, Q=1 / s**2, lambda_y=1e4 / s**2, solver="daqp", **kw).solve(*args)
    ref = DeePC(u, y * s, Q=1 / s**2, lambda_y=1e4 / s**2, solver="proxqp", **kw).solve(*args)
    assert sol.solved and ref.solved and ref.info["polished"]
    assert sol.info["polished"], sol.info
    np.testing.assert_allclose(sol.u, ref.u, rtol=0, atol=1e-8)
