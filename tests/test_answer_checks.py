"""Each check that decides whether an answer is "solved", made to fail on its own.

Controller checks: each test crafts a QP answer that is wrong in exactly one respect and
hands it to the controller through ``wrap_backends`` as a backend that claims success,
with the polish and the fallback solver off, so that only ``AnswerChecker.check``
(deepc_casadi/checks.py) decides. The
answers are computed here, independently of the library's solvers and polish: an exact
KKT solve in numpy on the QP data the controller exposes (``DeePC.qp_data``) for a
deliberately changed problem (a moved right-hand side, a moved bound, a row forced
active, ...); that the answer really is wrong is shown independently too (cvxpy reference,
numpy). Then: the polisher, the row screening and the backend guard on their own, and the
argument checks (weights, persistency of excitation, data shape). Written from a mutation
pass over these checks: each test fails when its check is removed or loosened 100-fold.
"""

import numpy as np
import pytest
from faults import WrappedBackend, small_lti_data

from deepc_casadi import DeePC
from deepc_casadi.backends import BackendResult
from deepc_casadi.polish import ActiveSetPolisher

from reference import evaluate_deepc, reference_deepc

U, Y, _ = small_lti_data(T=200, seed=0, noise=0.05)
TI, N = 3, 8
WIN = (U[40:43], Y[40:43])
KW = dict(Q=10.0, R=1.0, lambda_g=0.05, lambda_y=1e3)


class _Crafted(WrappedBackend):
    """A backend that ignores the solver and returns a fixed answer, claiming success."""

    name = "crafted"

    def __init__(self, inner, answer):
        super().__init__(inner)
        self.answer = answer

    def reset(self):
        pass

    def solve(self, *a):
        x, y, w = self.answer
        return BackendResult(x.copy(), y.copy(), w.copy(), True, "solved", 1)


def _controller(**kw):
    args = dict(T_ini=TI, horizon=N, polish="never", fallback_solver=None, codegen=False)
    args.update(KW)
    args.update(kw)
    ctrl = DeePC(U, Y, **args)
    ctrl.reuse_active_set = False
    return ctrl


def _qp(ctrl, y_ref, win=WIN):
    d = ctrl.qp_data(*win, y_ref)
    return (
        d["P"].toarray(),
        d["q"],
        d["A"].toarray(),
        d["b"],
        d["C"].toarray(),
        d["l"],
        d["u"],
    )


def _kkt(P, q, A, b, C, rows, values):
    """Exact KKT point of ``min ½zᵀPz + qᵀz, A z = b, C[rows] z = values`` (numpy):
    ``(z, y, w)`` with ``P z + q + Aᵀy + Cᵀw = 0`` and ``w`` zero off ``rows``."""
    n, ne, k = P.shape[0], A.shape[0], len(rows)
    E = np.vstack([A, C[rows]])
    K = np.block([[P, E.T], [E, np.zeros((ne + k, ne + k))]])
    sol = np.linalg.solve(K, np.concatenate([-q, b, values]))
    z, y = sol[:n], sol[n : n + ne]
    w = np.zeros(C.shape[0])
    w[rows] = sol[n + ne :]
    np.testing.assert_allclose(P @ z + q + A.T @ y + C.T @ w, 0.0, atol=1e-9)
    return z, y, w


def _answer_of(ctrl, answer, y_ref, win=WIN):
    ctrl.wrap_backends(lambda b, k: _Crafted(b, answer) if k == 0 else b)
    return ctrl.solve(*win, y_ref)


def _exact_answer(ctrl, y_ref, win=WIN):
    """The true optimum of the QP (active set from cvxpy, values from the exact KKT solve)."""
    import cvxpy as cp

    P, q, A, b, C, lo, hi = _qp(ctrl, y_ref, win)
    z = cp.Variable(P.shape[0])
    cons = [A @ z == b] if A.shape[0] else []
    fh, fl = np.isfinite(hi), np.isfinite(lo)
    if fh.any():
        cons.append(C[fh] @ z <= hi[fh])
    if fl.any():
        cons.append(C[fl] @ z >= lo[fl])
    Ps = 0.5 * (P + P.T)
    cp.Problem(cp.Minimize(0.5 * cp.quad_form(z, cp.psd_wrap(Ps)) + q @ z), cons).solve(
        solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11
    )
    Cz = C @ z.value
    tol = 1e-6 * (1 + np.abs(np.where(fh, hi, np.where(fl, lo, 0.0))))
    up, dn = fh & (Cz >= hi - tol), fl & (Cz <= lo + tol)
    # refine the guessed active set until the exact KKT point is feasible with right-signed
    # multipliers, i.e. is the optimum of the convex QP (a few steps of a primal-dual
    # active-set method, in case the interior-point point is ambiguous on some row)
    for _ in range(20):
        rows = np.concatenate([np.flatnonzero(up), np.flatnonzero(dn)])
        vals = np.concatenate([hi[up], lo[dn]])
        zz, _, w = _kkt(P, q, A, b, C, rows, vals)
        Czz = C @ zz
        over, under = fh & (Czz > hi + 1e-10), fl & (Czz < lo - 1e-10)
        wrong_up, wrong_dn = up & (w < -1e-10), dn & (w > 1e-10)
        if not (over.any() or under.any() or wrong_up.any() or wrong_dn.any()):
            return (P, q, A, b, C, lo, hi), rows, vals
        up, dn = (up & ~wrong_up) | over, (dn & ~wrong_dn) | under
    raise AssertionError("no verified active set")


# ----------------------------------------------------------------------------- equalities
@pytest.mark.parametrize("block", ["u_ini", "y_ini"])
def test_answer_off_the_past_window_by_ten_tolerances_is_not_solved(block):
    """The exact optimum of the QP whose right-hand side ``b`` (the past window) is moved
    by 10·check_tol·max|data| in one entry: stationary, no rows, zero gap; only the
    equality residual (documented bound: check_tol times the larger of the row channel's
    max|data| and the window entry, here at most max|data|) can refuse it. Pins
    ``AnswerChecker``'s equality check (its tolerance and both of its blocks, u_ini and y_ini)."""
    ctrl = _controller(reg_g="l2", reg_y="l2")
    r = np.array([1.0])
    P, q, A, b, C, lo, hi = _qp(ctrl, r)
    assert C.shape[0] == 0  # no rows: nothing else can object
    # the DESIGN layout of b: [vec(u_ini); vec(y_ini)]
    np.testing.assert_array_equal(b, np.concatenate([WIN[0].ravel(), WIN[1].ravel()]))
    atol = 1e-6 * max(np.abs(U).max(), np.abs(Y).max())
    k = 0 if block == "u_ini" else TI  # first entry of the block (m = p = 1)
    b2 = b.copy()
    b2[k] += 10 * atol
    answer = _kkt(P, q, A, b2, C, [], np.zeros(0))
    sol = _answer_of(ctrl, answer, r)
    # independently: the returned g misses the window by the 10·atol put in
    ev = evaluate_deepc(
        U, Y, TI, N, *WIN, r, sol.g, sol.sigma_y.ravel(), reg_g="l2", reg_y="l2", **KW
    )
    miss = np.abs(np.concatenate([ev["eq_u"], ev["eq_y"]])).max()
    assert miss == pytest.approx(10 * atol, rel=1e-3)
    assert not sol.solved
    assert sol.status.startswith("inaccurate: equality residual"), sol.status


# ----------------------------------------------------------------------------- plan bounds
def test_plan_over_its_bound_by_ten_tolerances_is_not_solved():
    """The exact optimum with the active input bound moved out by 10·check_tol·max|data|.
    With wide (inactive) output bounds the QP's own row check is loose (relative to
    1 + max|bound|), so only the plan-bound check at ``check_tol·max|data|`` (documented
    in ``DeePCSolution.u``) refuses it."""
    ctrl = _controller(reg_g="l2", reg_y="l2", u_min=-0.01, u_max=0.01, y_min=-1e3, y_max=1e3)
    r = np.array([1.0])
    (P, q, A, b, C, lo, hi), rows, vals = _exact_answer(ctrl, r)
    assert rows.size >= 1  # the input bound is active
    atol = 1e-6 * max(np.abs(U).max(), np.abs(Y).max())
    out = np.where(vals > 0, vals + 10 * atol, vals - 10 * atol)
    answer = _kkt(P, q, A, b, C, rows, out)
    # independently: the plan of this answer leaves [-0.01, 0.01] by 10·atol
    Uf = np.array([U[j + TI : j + TI + N, 0] for j in range(U.shape[0] - TI - N + 1)]).T
    sol = _answer_of(ctrl, answer, r)
    over = np.max(np.abs(Uf @ sol.g)) - 0.01
    assert over == pytest.approx(10 * atol, rel=1e-3)
    assert not sol.solved
    assert sol.status.startswith("inaccurate: bound violated"), sol.status


# ----------------------------------------------------------------------------- stationarity
def test_answer_ten_tolerances_from_stationary_is_not_solved():
    """Unbounded ℓ2/ℓ2 problem: no rows, so the gap is 0 for any feasible point and the
    stationarity residual is the only optimality check. The exact optimum of the problem
    with q moved by 10·check_tol·(1 + max|q|) in one entry is feasible and exactly
    stationary for that problem, and its plan is off the cvxpy reference; it must be
    refused."""
    ctrl = _controller(reg_g="l2", reg_y="l2")
    r = np.array([1.0])
    P, q, A, b, C, lo, hi = _qp(ctrl, r)
    ref = reference_deepc(U, Y, TI, N, *WIN, r, reg_g="l2", reg_y="l2", **KW)
    best = (-1.0, None)
    for k in range(q.size):  # the entry whose move shifts the plan most (the basis decides)
        q2 = q.copy()
        q2[k] += 10 * 1e-6 * (1 + np.abs(q).max())
        sol = _answer_of(ctrl, _kkt(P, q2, A, b, C, [], np.zeros(0)), r)
        best = max(best, (float(np.abs(sol.u - ref["u"]).max()), sol), key=lambda t: t[0])
    off, sol = best
    assert off > 1e-6  # a different plan
    assert not sol.solved
    assert sol.status.startswith("inaccurate: KKT stationarity"), sol.status


# ----------------------------------------------------------------------------- multiplier signs
def test_slack_pinned_at_zero_is_not_solved():
    """ℓ2/ℓ1 with a small λ_y: the optimum uses the slack. The KKT point with every slack
    row forced to 0 is stationary, feasible and has zero complementarity on the finite
    sides; its multiplier on some slack row points at the missing upper side (s >= 0 has
    no upper bound), which is the one thing that shows it is not optimal."""
    ctrl = _controller(reg_g="l2", reg_y="l1", lambda_y=0.01)
    r = np.array([1.0])
    P, q, A, b, C, lo, hi = _qp(ctrl, r)
    slack_rows = np.flatnonzero(np.isinf(hi))  # the s± >= 0 rows: no upper side
    assert slack_rows.size == 2 * TI
    answer = _kkt(P, q, A, b, C, slack_rows, np.zeros(slack_rows.size))
    assert answer[2][slack_rows].max() > 1e-3  # a multiplier pulling against no bound
    sol = _answer_of(ctrl, answer, r)
    ref = reference_deepc(U, Y, TI, N, *WIN, r, reg_g="l2", reg_y="l1", **{**KW, "lambda_y": 0.01})
    assert sol.cost > ref["cost"] * (1 + 1e-3)  # really suboptimal
    assert not sol.solved
    assert sol.status.startswith("inaccurate: multiplier"), sol.status


def test_plan_pinned_at_a_one_sided_bound_is_not_solved():
    """ℓ2/ℓ2 with ``u_max`` only: the KKT point with an inactive ``u <= u_max`` row forced
    to equality has a negative multiplier on that row, i.e. one that points at the
    missing lower side. Complementarity over the finite sides is 0; only the sign check
    on the unbounded side refuses it."""
    ctrl = _controller(reg_g="l2", reg_y="l2", u_max=0.3)
    r = np.array([-2.0])  # drives the inputs down, away from u_max
    (P, q, A, b, C, lo, hi), rows, vals = _exact_answer(ctrl, r)
    free = np.setdiff1d(np.flatnonzero(np.isfinite(hi)), rows)
    assert free.size
    k = free[0]
    answer = _kkt(P, q, A, b, C, np.append(rows, k), np.append(vals, hi[k]))
    assert answer[2][k] < -1e-3
    sol = _answer_of(ctrl, answer, r)
    ref = reference_deepc(U, Y, TI, N, *WIN, r, reg_g="l2", reg_y="l2", u_max=0.3, **KW)
    assert sol.cost > ref["cost"] * (1 + 1e-3)
    assert not sol.solved
    assert sol.status.startswith("inaccurate: multiplier"), sol.status


# ----------------------------------------------------------------------------- complementarity
@pytest.mark.parametrize("side", ["upper", "lower"])
def test_active_rows_held_off_their_bound_are_not_solved(side):
    """ℓ2/ℓ2 with input bounds ±0.01 that the optimum reaches (on the lower side for this
    window; on the upper side for the negated window, by the symmetry of the problem). The
    KKT point with the rows active on that side held 1e-4 inside their bound is stationary,
    feasible, and its multipliers keep their signs; only the complementarity (multiplier ×
    slack, the primal forms' optimality gap) shows it is not the optimum. Pins both halves
    of the complementarity sum."""
    sign = -1.0 if side == "upper" else 1.0
    win = (sign * WIN[0], sign * WIN[1])
    r = np.array([sign])
    ctrl = _controller(reg_g="l2", reg_y="l2", u_min=-0.01, u_max=0.01)
    (P, q, A, b, C, lo, hi), rows, vals = _exact_answer(ctrl, r, win)
    moved = vals == hi[rows] if side == "upper" else vals == lo[rows]
    assert moved.any()
    inside = vals - 1e-4 * moved if side == "upper" else vals + 1e-4 * moved
    answer = _kkt(P, q, A, b, C, rows, inside)
    w = answer[2][rows[moved]]
    assert (w > 0).all() if side == "upper" else (w < 0).all()  # signs still right
    Cz = C @ answer[0]
    assert np.all(Cz <= hi) and np.all(Cz >= lo)  # feasible
    sol = _answer_of(ctrl, answer, r, win)
    ref = reference_deepc(
        U, Y, TI, N, *win, r, reg_g="l2", reg_y="l2", u_min=-0.01, u_max=0.01, **KW
    )
    assert (sol.cost - ref["cost"]) / ref["cost"] > 1e-5  # really suboptimal
    assert not sol.solved
    assert sol.status.startswith("inaccurate: optimality gap"), sol.status


# ----------------------------------------------------------------------------- ℓ1 certificate
def test_l1_certificate_point_is_dual_feasible_and_bounds_the_optimum():
    """The ℓ1 certificate takes its dual bound at ``s·ν_f`` (``AnswerChecker.feasible_dual``);
    the bound is rigorous only if that point satisfies every row of the dual. For dual points around
    the optimum that violate rows on either side (the |Mᵀν| <= λ_g rows both ways, the
    |ν₂| <= λ_y and μ >= 0 rows), the point returned must satisfy every row (checked in
    numpy) and its dual value -(½νᵀPν + qᵀν) must not exceed the optimum J* of the cvxpy
    reference (weak duality)."""
    kw = dict(reg_g="l1", reg_y="l1", u_min=-0.5, u_max=0.5, y_min=-5.0, y_max=5.0)
    ctrl = _controller(**kw, polish="always", fallback_solver="daqp")
    r = np.array([1.0])
    assert ctrl.solve(*WIN, r).solved
    x_opt = ctrl._last.x
    P, q, A, b, C, lo, hi = _qp(ctrl, r)
    ref = reference_deepc(U, Y, TI, N, *WIN, r, **kw, **KW)
    rng = np.random.default_rng(1)
    sides = set()
    for k in range(40):
        x = x_opt + rng.normal(size=x_opt.size) * 10.0 ** rng.uniform(-6, 0)
        Cx = C @ x
        rviol = np.maximum(Cx - hi, lo - Cx)
        if rviol.max() <= 0:
            continue
        sides |= {"upper"} if np.any(Cx > hi) else set()
        sides |= {"lower"} if np.any(Cx < lo) else set()
        xf, s = ctrl._checker.feasible_dual(x, Cx, rviol, lo, hi)
        nu = s * xf
        Cn = C @ nu
        slack = 1e-12 * (1 + np.abs(np.where(np.isfinite(hi), hi, 0.0)))
        assert np.all(Cn <= hi + slack) and np.all(Cn >= lo - slack), k
        dual = -(0.5 * nu @ P @ nu + q @ nu)
        assert dual <= ref["cost"] * (1 + 1e-9) + 1e-12, k
    assert sides == {"upper", "lower"}


# ----------------------------------------------------------------------------- polish="auto"
def _perturbed_optimum(ctrl, r, rel=1e-5, seed=0):
    """The exact optimum (verified active set) with x moved by ``rel·(1 + |x|)`` at random
    and the exact multipliers: inaccurate, but its active set is the right one."""
    (P, q, A, b, C, lo, hi), rows, vals = _exact_answer(ctrl, r)
    x, y, w = _kkt(P, q, A, b, C, rows, vals)
    rng = np.random.default_rng(seed)
    return x + rel * (1 + np.abs(x)) * rng.standard_normal(x.size), y, w


BOUNDED = dict(reg_g="l2", reg_y="l2", u_min=-0.01, u_max=0.01)


def test_auto_polish_repairs_an_answer_that_fails_its_checks():
    """``polish="auto"`` with an ℓ2 slack polishes only answers that fail a check (class
    docstring): an answer 1e-5 off the optimum with the right multipliers fails the
    stationarity check, its active-set polish gives the exact optimum, and the step is
    solved with the cvxpy reference's cost and plan."""
    ctrl = _controller(**BOUNDED, polish="auto")
    r = np.array([1.0])
    answer = _perturbed_optimum(ctrl, r)
    sol = _answer_of(ctrl, answer, r)
    ref = reference_deepc(U, Y, TI, N, *WIN, r, **BOUNDED, **KW)
    assert sol.solved, sol.status
    assert sol.info["polished"]
    assert sol.cost == pytest.approx(ref["cost"], rel=1e-8)
    np.testing.assert_allclose(sol.u, ref["u"], atol=1e-8)


# ----------------------------------------------------------------------------- weights
def _two_output_data():
    from reference import random_data, random_system

    rng = np.random.default_rng(7)
    sys_ = random_system(2, 1, 2, rng)
    return random_data(*sys_, 80, rng, noise_std=0.01)


def test_non_symmetric_weight_is_refused():
    """Q = [[1, 10], [0, 1]] is not symmetric, and its symmetric part [[1, 5], [5, 1]]
    (the quadratic form the cost uses) has eigenvalue -4 (numpy, closed form): it must be
    refused, not read through ``eigvalsh``'s lower triangle ([[1, 0], [0, 1]], PSD)."""
    u, y = _two_output_data()
    Q = np.array([[1.0, 10.0], [0.0, 1.0]])
    assert np.linalg.eigvalsh(0.5 * (Q + Q.T)).min() == pytest.approx(-4.0)
    with pytest.raises(ValueError, match="Q must be symmetric"):
        DeePC(u, y, T_ini=2, horizon=4, Q=Q, codegen=False)


def test_slightly_negative_weight_is_refused():
    """A weight whose smallest eigenvalue is -1e-9 (relative to max(1, largest)) is not
    positive semidefinite beyond the documented round-off allowance (1e-10)."""
    with pytest.raises(ValueError, match="R must be positive semidefinite"):
        DeePC(U, Y, T_ini=TI, horizon=N, R=-1e-9, codegen=False)


# ----------------------------------------------------------------------------- guard
class _Misbehaving(WrappedBackend):
    """A backend whose solve raises ``exc`` or returns multipliers of the wrong size."""

    name = "misbehaving"

    def __init__(self, inner, mode):
        super().__init__(inner)
        self.mode = mode

    def solve(self, *a):
        if isinstance(self.mode, BaseException):
            raise self.mode
        r = self.inner.solve(*a)
        if self.mode == "short w":
            r.w = r.w[:-1]
        elif self.mode == "short y":
            r.y = r.y[:-1]
        return r


@pytest.mark.parametrize(
    "mode",
    [ValueError("bad value inside the solver"), ArithmeticError("overflow"), "short w", "short y"],
    ids=["ValueError", "ArithmeticError", "short w", "short y"],
)
@pytest.mark.parametrize("polish", ["always", "never"])
def test_any_solver_exception_or_wrong_sized_answer_is_a_failed_step(mode, polish):
    """Whatever a solver raises (not only RuntimeError) and whichever of x, y, w has the
    wrong size, ``solve`` returns a failed step with the reason instead of raising; with
    the fallback solver the step is answered by it, at the cvxpy reference's cost."""
    kw = dict(reg_g="l2", reg_y="l2", u_min=-0.5, u_max=0.5)  # rows, so w is not empty
    r = np.array([1.0])
    ref = reference_deepc(U, Y, TI, N, *WIN, r, **kw, **KW)
    for fallback in (None, "daqp"):
        ctrl = _controller(**kw, polish=polish, fallback_solver=fallback)
        ctrl.wrap_backends(lambda b, k: _Misbehaving(b, mode) if k == 0 else b)
        sol = ctrl.solve(*WIN, r)
        first = sol.info["primary"]["status"] if fallback else sol.status
        assert first.startswith("solver: "), first
        assert ("raised" if isinstance(mode, BaseException) else "malformed result") in first
        if fallback:
            assert sol.solved and sol.cost == pytest.approx(ref["cost"], rel=1e-6)
        else:
            assert not sol.solved


# ----------------------------------------------------------------------------- polisher


def test_polish_returns_nothing_for_an_unbounded_qp():
    """min ½x₀² + x₁ s.t. x₁ <= 1 is unbounded below (x₁ -> -inf): there is no KKT point,
    and the singular KKT system's regularized solve (x₁ ~ -1e11) is not one. Only the
    stationarity check of the polish sees it (no active row, every row satisfied)."""
    P, q = np.diag([1.0, 0.0]), np.array([0.0, 1.0])
    C, lo, hi = np.array([[0.0, 1.0]]), np.array([-np.inf]), np.array([1.0])
    pol = ActiveSetPolisher(np.zeros((0, 2)), C)
    none = (np.zeros(1, dtype=bool), np.zeros(1, dtype=bool))
    assert pol(P, q, np.zeros(0), lo, hi, None, None, active=none) is None
    assert "stationarity" in pol.last_reason


def test_polish_returns_nothing_for_inconsistent_equalities():
    """x₀ = 1 and x₀ = 2 cannot both hold (no rows of C at all): the least-squares-like
    answer of the regularized KKT solve (x₀ ≈ 1.5) must not be returned."""
    A, b = np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([1.0, 2.0])
    pol = ActiveSetPolisher(A, np.zeros((0, 2)))
    out = pol(np.eye(2), np.zeros(2), b, np.zeros(0), np.zeros(0), np.zeros(2), np.zeros(0))
    assert out is None
    assert "residual" in pol.last_reason


def test_polish_row_violation_tolerance_is_relative_1e_9():
    """The rows' own-bound check at the documented tolerance (1e-9 relative): a violation
    of 3e-8 on a bound of 0.03 (2.9e-8 relative) is refused, one of 3e-13 is accepted."""
    pol = ActiveSetPolisher(np.zeros((0, 2)), np.eye(2))
    lo, hi = np.full(2, -np.inf), np.array([0.03, 1e4])
    none = (np.zeros(2, dtype=bool), np.zeros(2, dtype=bool))
    for over, ok in ((3e-8, False), (3e-13, True)):
        q = np.array([-(0.03 + over), 0.0])  # unconstrained minimizer x0 = 0.03 + over
        out = pol(np.eye(2), q, np.zeros(0), lo, hi, None, None, active=none)
        assert (out is not None) == ok, (over, pol.last_reason)


def test_polish_rejects_a_row_forced_active_at_its_lower_bound():
    """Mirror of the upper-side case of test_polish_rejects_a_wrong_active_set: an inactive
    row forced active at its lower bound gets a multiplier of the wrong sign (positive)."""
    P = np.diag([1.0, 2.0, 1.5])
    q = np.array([0.1, -0.2, 0.3])  # unconstrained optimum -q/diag inside [-1, 1]: no row active
    lo, hi = -np.ones(3), np.ones(3)
    pol = ActiveSetPolisher(np.zeros((0, 3)), np.eye(3))
    dn = np.array([False, True, False])
    out = pol(P, q, np.zeros(0), lo, hi, None, None, active=(np.zeros(3, dtype=bool), dn))
    assert out is None
    assert "multiplier sign" in pol.last_reason


# ----------------------------------------------------------------------------- row screening
def _box_qp(seed=0, n=5, n_in=200):
    """min ½‖x - c‖² s.t. -1 <= a_iᵀx <= 1 (many rows, few active)."""
    import scipy.sparse as sp

    rng = np.random.default_rng(seed)
    Cd = rng.normal(size=(n_in, n))
    Cd /= np.linalg.norm(Cd, axis=1, keepdims=True)
    P = sp.identity(n, format="csc")
    A = sp.csc_matrix((0, n))
    return P, A, sp.csc_matrix(Cd), Cd, -np.ones(n_in), np.ones(n_in), rng


def _cvxpy_box(Cd, lo, hi, c):
    import cvxpy as cp

    x = cp.Variable(c.size)
    cp.Problem(cp.Minimize(0.5 * cp.sum_squares(x - c)), [Cd @ x <= hi, Cd @ x >= lo]).solve(
        solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11
    )
    return x.value


def _screened(working_options=None):
    from deepc_casadi.backends.proxqp import ProxQPBackend
    from deepc_casadi.backends.screening import ScreenedBackend

    P, A, C, Cd, lo, hi, rng = _box_qp()

    def factory(rows):
        return ProxQPBackend(dict(working_options or {}) if rows is not None else {})

    be = ScreenedBackend(factory, np.arange(Cd.shape[0]))
    be.setup(P, np.zeros(P.shape[0]), A, np.zeros(0), C, lo, hi)
    return be, P, Cd, lo, hi, rng


def test_screened_backend_alone_returns_the_full_optimum():
    """The screening on its own (no controller checks behind it): after a first solve, a
    sequence of far-away targets c moves the active rows outside the working set, on both
    sides of the rows. Every answer reported ok must satisfy every row (numpy) and be the
    optimum of the full problem (cvxpy)."""
    be, P, Cd, lo, hi, rng = _screened()
    n = P.shape[0]
    sides, screened = set(), 0
    for k in range(12):
        c = rng.normal(size=n) * 3.0
        res = be.solve(P, False, -c, np.zeros(0), lo, hi)
        assert res.ok, res.status
        Cx = Cd @ res.x
        assert np.all(Cx <= hi + 1e-7) and np.all(Cx >= lo - 1e-7), (k, be.last_info)
        np.testing.assert_allclose(res.x, _cvxpy_box(Cd, lo, hi, c), atol=1e-6)
        screened += "full" not in be.last_info
        sides |= {"upper"} if np.any(Cx > hi - 1e-7) else set()
        sides |= {"lower"} if np.any(Cx < lo + 1e-7) else set()
    assert screened >= 6 and sides == {"upper", "lower"}, (screened, sides)


def test_screened_backend_does_not_return_a_failed_working_set_solve():
    """A working-set solve that fails (proxqp stopped after one iteration) must not be
    returned as the answer: the backend goes on to the full problem (whose solver is not
    limited), and the answer is the full optimum (cvxpy)."""
    be, P, Cd, lo, hi, rng = _screened({"max_iter": 1})
    n = P.shape[0]
    for _ in range(6):
        c = rng.normal(size=n) * 3.0
        res = be.solve(P, False, -c, np.zeros(0), lo, hi)
        assert res.ok, res.status
        np.testing.assert_allclose(res.x, _cvxpy_box(Cd, lo, hi, c), atol=1e-6)


@pytest.mark.parametrize("side", [1.0, -1.0], ids=["upper", "lower"])
def test_screened_backend_adds_a_slightly_violated_dropped_row(side):
    """After a solve deep inside the feasible set, the target c = ±(1 + 1e-6)·a_j for the
    row j farthest from its bounds there (so outside the working set): the working-set
    solution is c itself, which violates row j by 1e-6 on the upper (+) or lower (-)
    side only. The exact optimum is the projection ±a_j (closed form: the rows are unit
    vectors, |a_iᵀa_j| < 1 for i != j); the row must be brought in and the answer must
    be ±a_j, not c."""
    be, P, Cd, lo, hi, rng = _screened()
    c1 = 0.01 * rng.normal(size=P.shape[0])
    assert be.solve(P, False, -c1, np.zeros(0), lo, hi).ok  # the first solve is a full one
    j = int(np.argmin(np.abs(Cd @ c1)))
    others = np.delete(np.abs(Cd @ Cd[j]), j)
    assert others.max() < 1 - 1e-3
    c2 = side * (1 + 1e-6) * Cd[j]
    res = be.solve(P, False, -c2, np.zeros(0), lo, hi)
    assert res.ok and "full" not in be.last_info, be.last_info
    np.testing.assert_allclose(res.x, side * Cd[j], atol=1e-9)


# ----------------------------------------------------------------------------- persistency / data
def test_persistency_one_column_short_is_reported_as_too_short():
    """T = (m+1)·L - 2: the depth-L Hankel matrix has m·L - 1 columns, one too few for
    rank m·L whatever the input; the message says so (too short, rank at most m·L - 1)
    instead of blaming the excitation."""
    from deepc_casadi.hankel import check_persistency

    m, L = 2, 9
    T = (m + 1) * L - 2
    u = np.random.default_rng(0).normal(size=(T, m))
    with pytest.raises(ValueError, match=rf"too short .* rank is at most {m * L - 1}, needed"):
        check_persistency(u, L)


def test_persistency_uses_numpys_default_rank_tolerance():
    """A two-sine input (rank 4 at depth 6) plus a perturbation of ~5e-13: the two extra
    singular values of its Hankel matrix lie between NumPy's default tolerance
    max(shape)·eps·s_max and 100 times it, so by the documented rule (matrix_rank) the
    data are persistently exciting of order 6 and must be accepted."""
    from deepc_casadi.hankel import check_persistency

    from reference import block_hankel

    L, t = 6, np.arange(100.0)
    base = (np.sin(0.3 * t) + np.sin(1.1 * t))[:, None]
    rng = np.random.default_rng(0)
    for scale in (5e-13, 1e-12, 2e-12):
        u = base + scale * rng.standard_normal(base.shape)
        H = block_hankel(u, L)
        s = np.linalg.svd(H, compute_uv=False)
        tol = max(H.shape) * np.finfo(float).eps * s[0]
        if tol < s[-1] < 100 * tol:
            break
    else:
        pytest.fail("no perturbation in the window")
    assert np.linalg.matrix_rank(H) == L
    assert check_persistency(u, L) == L


def test_as_many_samples_as_output_channels_is_accepted():
    """T = p = 40 samples of 40 outputs with one input: enough for T_ini + horizon = 5
    ((m+1)·L - 1 = 9 <= 40), so the record is not "transposed" and the controller builds."""
    rng = np.random.default_rng(0)
    u = rng.normal(size=(40, 1))
    y = np.cumsum(u, axis=0) @ rng.normal(size=(1, 40)) + 0.01 * rng.normal(size=(40, 40))
    ctrl = DeePC(u, y, T_ini=2, horizon=3, reg_g="l2", codegen=False)
    assert ctrl.p == 40 and ctrl.Nc == 40 - 5 + 1


def test_unpolished_answers_count_their_stationarity_residual_in_the_gap():
    """With ``polish="never"`` the primal gap also counts what the stationarity residual can
    still move J by. A review's window (projection, ℓ1 slack with λ_y = 2.6e4, DAQP, after 11
    warm-started steps): the unpolished answer passed the residual check (7e-11 of the
    gradient's scale) with a gap of 4e-9 and was 2.1e-6 above the optimum (cvxpy). A step is
    now either within 1e-6 of the optimum or not "solved"."""
    from pathlib import Path

    d = np.load(Path(__file__).parent / "data" / "unpolished_projection_l1_slack.npz")
    kw = dict(
        Q=[[2.9967371471350726]],
        R=[[0.010986516480412045]],
        lambda_y=26267.617529946852,
        reg_g="projection",
        reg_y="l1",
    )
    ctrl = DeePC(
        d["u"],
        d["y"],
        3,
        4,
        lambda_g=18.95075731881246,
        solver="daqp",
        codegen=False,
        polish="never",
        **kw,
    )
    checked = 0
    for k in range(12):
        lam_g = None if np.isnan(d["lambda_g"][k]) else float(d["lambda_g"][k])
        sol = ctrl.solve(d["u_ini"][k], d["y_ini"][k], d["y_ref"][k], lambda_g=lam_g)
        if not sol.solved:
            continue
        window = (d["u"], d["y"], 3, 4, d["u_ini"][k], d["y_ini"][k], d["y_ref"][k])
        ref = reference_deepc(*window, lambda_g=sol.lambda_g, **kw)
        J = evaluate_deepc(*window, sol.g, lambda_g=sol.lambda_g, **kw)["cost"]
        assert (J - ref["cost"]) / ref["cost"] <= 1e-6, (k, J, ref["cost"])
        checked += 1
    assert checked >= 6  # most steps are certified, and each is compared


@pytest.mark.parametrize("case", ["D", "E"])
@pytest.mark.parametrize("solver", ["osqp", "daqp", "proxqp"])
def test_singular_input_weight_solved_only_at_the_optimum(case, solver):
    """A rank-deficient R leaves the reduced Hessian nearly singular along its null space
    (only λ_g there), so a stationarity residual that passes its check (3e-9 of the gradient's
    scale) can still leave J far above J*. A review's stateful fuzz found such answers
    (polish not verified, raw answer accepted) certified 3.0e-4 (D: projection, ℓ1 slack) and
    7.4e-4 (E: ℓ2, ℓ2 slack) above the optimum (cvxpy). Now a step is solved at the optimum
    or not solved."""
    import json
    from pathlib import Path

    d = json.loads((Path(__file__).parent / "data" / "singular_weight_windows.json").read_text())
    d = d[case]
    kw, c = dict(d["kw"], solver=solver), d["window"]
    u, y = np.array(d["u"]), np.array(d["y"])
    ctrl = DeePC(u, y, codegen=False, **kw)
    args = {k: (None if v is None else np.asarray(v, float)) for k, v in c.items()}
    args["lambda_g"] = c["lambda_g"]
    args["lambda_y"] = c["lambda_y"]
    sol = ctrl.solve(**args)
    if not sol.solved:  # reported, not wrong (the fallback could not certify it either)
        assert sol.status.startswith(("inaccurate", "solver")), sol.status
        return
    N, p, m = ctrl.horizon, ctrl.p, ctrl.m
    yr = np.broadcast_to(np.asarray(c["y_ref"], float).reshape(-1, p), (N, p))
    ur = None if c["u_ref"] is None else np.broadcast_to(np.asarray(c["u_ref"], float), (N, m))
    common = dict(
        Q=np.atleast_2d(kw["Q"]) if np.ndim(kw["Q"]) == 2 else np.diag(kw["Q"]),
        R=np.atleast_2d(kw["R"]) if np.ndim(kw["R"]) == 2 else np.diag(kw["R"]),
        lambda_g=sol.lambda_g,
        lambda_y=sol.lambda_y,
        reg_g=kw["reg_g"],
        reg_y=kw["reg_y"],
        u_ref=ur,
    )
    Ti = ctrl.T_ini
    bounds = {k: kw[k] for k in ("u_min", "u_max", "y_min", "y_max")}
    ref = reference_deepc(u, y, Ti, N, args["u_ini"], args["y_ini"], yr, **bounds, **common)
    assert ref["certified"]
    J = evaluate_deepc(u, y, Ti, N, args["u_ini"], args["y_ini"], yr, sol.g, **common)["cost"]
    assert (J - ref["cost"]) / abs(ref["cost"]) <= 1e-6, (sol.status, sol.info["solver"])


def test_stationarity_term_keeps_an_answer_at_the_optimum():
    """The stationarity part of the primal gap is the exact Lagrangian bound (½ sᵀP⁻¹s on the
    block with curvature, the flat slacks' residual moved into their bound multipliers), not
    the first-order estimate 2Σ|sᵢ||xᵢ|: near the equilibrium (J* ~ 1e-7, a review's window)
    that estimate was 5e-5 of J for a DAQP answer 1.3e-10 above cvxpy's optimum. (DAQP's
    own eta_prox, 1e-6, leaves that residual; the backend's default is tighter.)"""
    from reference import random_data, random_system, window_from_sim

    rng = np.random.default_rng(100)
    n, m, p = int(rng.integers(2, 5)), int(rng.integers(1, 3)), int(rng.integers(1, 3))
    A, B, C, D = random_system(n, m, p, rng)
    u, y = random_data(A, B, C, D, 90, rng, noise_std=0.0)
    Ti, N = n, 8
    for _ in range(2):
        window_from_sim(A, B, C, D, Ti, rng)
    ui, yi, _ = window_from_sim(A, B, C, D, Ti, rng, u_std=1e-4, x0=1e-4 * rng.normal(size=n))
    kw = dict(Q=10.0, R=1.0, reg_g="l2", reg_y="l1", lambda_g=0.1, lambda_y=1e3)
    ref = reference_deepc(u, y, Ti, N, ui, yi, np.zeros((N, p)), **kw)
    ctrl = DeePC(
        u,
        y,
        T_ini=Ti,
        horizon=N,
        solver="daqp",
        solver_options={"eta_prox": 1e-6},
        codegen=False,
        polish="never",
        fallback_solver=None,
        **kw,
    )
    sol = ctrl.solve(ui, yi, np.zeros(p))
    excess = (sol.cost - ref["cost"]) / abs(ref["cost"])
    assert abs(excess) < 1e-8  # the raw answer is at the optimum ...
    assert sol.info["dual_residual"] > 1e-12  # ... with a stationarity residual to account
    assert sol.solved, sol.status  # ... and is certified


def test_screened_backend_with_fewer_rows_than_a_working_set_solves_in_full():
    """A QP with 24 rows, fewer than the smallest working-set size (32): no working set can
    be formed, so every solve is a full one, and its answer is the optimum (cvxpy)."""
    from deepc_casadi.backends.proxqp import ProxQPBackend
    from deepc_casadi.backends.screening import ScreenedBackend

    P, A, C, Cd, lo, hi, rng = _box_qp(seed=1, n=5, n_in=24)
    be = ScreenedBackend(lambda rows: ProxQPBackend({}), np.arange(Cd.shape[0]))
    be.setup(P, np.zeros(5), A, np.zeros(0), C, lo, hi)
    for _ in range(4):
        c = 3.0 * rng.normal(size=5)
        res = be.solve(P, False, -c, np.zeros(0), lo, hi)
        assert res.ok, res.status
        assert "full" in be.last_info, be.last_info
        np.testing.assert_allclose(res.x, _cvxpy_box(Cd, lo, hi, c), atol=1e-6)


def test_screened_backend_judges_a_dropped_row_against_the_violated_side():
    """Rows ``-1e6 <= a_iᵀx <= 1``: a dropped row violated by 1e-6 on its upper side must
    be brought in; its tolerance is scaled by that side's bound (1 + 1), not by the far
    lower one (1 + 1e6, which would let 1e-3 through). The optimum is the projection a_j
    (closed form: unit rows, |a_iᵀa_j| < 1 for i != j)."""
    from deepc_casadi.backends.proxqp import ProxQPBackend
    from deepc_casadi.backends.screening import ScreenedBackend

    P, A, C, Cd, _, hi, rng = _box_qp()
    lo = np.full(hi.size, -1e6)
    be = ScreenedBackend(lambda rows: ProxQPBackend({}), np.arange(Cd.shape[0]))
    be.setup(P, np.zeros(P.shape[0]), A, np.zeros(0), C, lo, hi)
    c1 = 0.01 * rng.normal(size=P.shape[0])
    first = be.solve(P, False, -c1, np.zeros(0), lo, hi)
    assert first.ok
    # every row is about one half-width from its middle (-5e5): without a prediction (margin
    # 0.95) all would be needed; predicted at the first solution (margin 1.02) none is, and
    # the row farthest below its upper bound is left out of the working set
    be.predict(first.x, first.y, first.w)
    j = int(np.argmin(Cd @ c1))
    assert np.delete(Cd @ Cd[j], j).max() < 1 - 1e-3
    c2 = (1 + 1e-6) * Cd[j]
    res = be.solve(P, False, -c2, np.zeros(0), lo, hi)
    assert res.ok and "full" not in be.last_info, be.last_info
    np.testing.assert_allclose(res.x, Cd[j], atol=1e-9)


def test_slack_row_below_zero_by_ten_tolerances_is_not_solved():
    """ℓ2/ℓ1 (λ_y = 1e3): the exact optimum of the QP with one active slack row
    ``s₊ >= 0`` moved to ``s₊ >= -1e-5`` (ten times the row tolerance check_tol·(1 + 0)).
    It is stationary, meets the past window and the plan bounds, and its complementarity
    is tiny, but its slack is 1e-5 below zero, which the QP's λ_y·(s₊ + s₋) counts with the
    wrong sign: its DeePC cost is above the reference optimum by about λ_y·1e-5. Only the
    QP row check refuses it."""
    ctrl = _controller(reg_g="l2", reg_y="l1")
    r = np.array([1.0])
    (P, q, A, b, C, lo, hi), rows, vals = _exact_answer(ctrl, r)
    assert not np.isfinite(hi).any()  # only the slack rows: the row check's scale is 1
    k = int(np.flatnonzero(lo[rows] == 0.0)[0])  # an active slack row
    vals = vals.copy()
    vals[k] = -1e-5
    answer = _kkt(P, q, A, b, C, rows, vals)
    sol = _answer_of(ctrl, answer, r)
    ref = reference_deepc(U, Y, TI, N, *WIN, r, reg_g="l2", reg_y="l1", **KW)
    ev = evaluate_deepc(
        U, Y, TI, N, *WIN, r, sol.g, sol.sigma_y.ravel(), reg_g="l2", reg_y="l1", **KW
    )
    assert ev["cost"] - ref["cost"] > 0.5 * KW["lambda_y"] * 1e-5  # really suboptimal
    assert not sol.solved
    assert sol.status.startswith("inaccurate: QP row violation"), sol.status


def test_equality_residual_within_tolerance_still_counts_in_the_gap():
    """ℓ2/ℓ2, no rows: the exact optimum of the QP with one past-window entry moved by
    0.9·check_tol·max|data of its channel| against its multiplier's sign. Its equality
    residual is below the documented tolerance and it is stationary, but its DeePC cost is
    above the reference optimum by more than check_tol (relative): the gap term
    ``|y·(Az - b)|`` must refuse it."""
    ctrl = _controller(reg_g="l2", reg_y="l2")
    r = np.array([1.0])
    P, q, A, b, C, lo, hi = _qp(ctrl, r)
    assert C.shape[0] == 0
    _, y, _ = _kkt(P, q, A, b, C, [], np.zeros(0))
    k = int(np.argmax(np.abs(y)))
    # b = [vec(u_ini); vec(y_ini)], m = p = 1: the row's channel is u below TI, else y
    atol = 1e-6 * np.abs(U if k < TI else Y).max()
    b2 = b.copy()
    b2[k] -= np.sign(y[k]) * 0.9 * atol  # dJ*/db = -y: this move raises the cost
    sol = _answer_of(ctrl, _kkt(P, q, A, b2, C, [], np.zeros(0)), r)
    ref = reference_deepc(U, Y, TI, N, *WIN, r, reg_g="l2", reg_y="l2", **KW)
    ev = evaluate_deepc(
        U, Y, TI, N, *WIN, r, sol.g, sol.sigma_y.ravel(), reg_g="l2", reg_y="l2", **KW
    )
    assert (ev["cost"] - ref["cost"]) / ref["cost"] > ctrl.check_tol  # really above the optimum
    assert sol.info["eq_residual"] < atol
    assert not sol.solved
    assert sol.status.startswith("inaccurate: optimality gap"), sol.status


def test_window_one_sample_longer_than_the_data_is_reported_as_such():
    """T_ini + horizon = T + 1: the window does not fit the record at all (no Hankel column);
    the message says that it exceeds the data length, not a rank of the Hankel matrix."""
    u = np.random.default_rng(0).normal(size=(10, 1))
    with pytest.raises(ValueError, match=r"T_ini \+ horizon = 5 \+ 6 = 11 exceeds the data length"):
        DeePC(u, u, T_ini=5, horizon=6, codegen=False)


def test_stationarity_residual_inside_its_check_still_counts_in_the_gap():
    """ℓ2/ℓ2, no rows: the exact optimum of the QP with q moved along the flattest direction
    of the Hessian on the null space of A, by a step whose stationarity residual is 2e-7 of
    the gradient's scale (inside the 1e-6 check). Its DeePC cost is above the reference
    optimum by more than check_tol (relative; about ½ε²/λ_min), so the gap's stationarity
    term (½ sᵀP⁻¹s, an upper bound of that excess) must refuse it."""
    import scipy.linalg as sla

    ctrl = _controller(reg_g="l2", reg_y="l2")
    r = np.array([1.0])
    P, q, A, b, C, lo, hi = _qp(ctrl, r)
    z, _, _ = _kkt(P, q, A, b, C, [], np.zeros(0))
    Z = sla.null_space(A)
    _, vecs = np.linalg.eigh(Z.T @ P @ Z)
    d = Z @ vecs[:, 0]
    scale = 1 + max(np.abs(P @ z + q).max(), np.abs(q).max())
    eps = 0.2e-6 * scale / np.abs(d).max()
    sol = _answer_of(ctrl, _kkt(P, q + eps * d, A, b, C, [], np.zeros(0)), r)
    ref = reference_deepc(U, Y, TI, N, *WIN, r, reg_g="l2", reg_y="l2", **KW)
    ev = evaluate_deepc(
        U, Y, TI, N, *WIN, r, sol.g, sol.sigma_y.ravel(), reg_g="l2", reg_y="l2", **KW
    )
    assert (ev["cost"] - ref["cost"]) / ref["cost"] > 1.2e-6  # really above the optimum
    assert sol.info["dual_residual"] < 1e-6
    assert not sol.solved
    assert sol.status.startswith("inaccurate: optimality gap"), sol.status


def test_complex_references_are_refused():
    """A complex reference would be cast to its real part (numpy drops the imaginary part
    with a warning only) and give a plan for another reference: refused, naming it."""
    ctrl = _controller(reg_g="l2", reg_y="l2")
    with pytest.raises(TypeError, match="y_ref must be real"):
        ctrl.solve(*WIN, np.array([1.0 + 0.5j]))
    with pytest.raises(TypeError, match="u_ref must be real"):
        ctrl.solve(*WIN, np.array([1.0]), u_ref=np.array([0.1j]))


@pytest.mark.parametrize("bound", ["u_min", "y_max"])
def test_nan_bound_is_refused(bound):
    """A NaN bound compares false with everything: it would silently be no bound at all."""
    with pytest.raises(ValueError, match=f"{bound} contains NaN"):
        DeePC(U, Y, T_ini=TI, horizon=N, codegen=False, **{bound: np.nan})


@pytest.mark.parametrize("limit", [0.0, -1.0, np.inf])
def test_time_limit_must_be_finite_and_positive(limit):
    with pytest.raises(ValueError, match="time_limit must be a finite number > 0"):
        DeePC(U, Y, T_ini=TI, horizon=N, codegen=False, time_limit=limit)


def test_past_window_of_a_channel_in_small_units_is_met_in_those_units():
    """A second output in units 1e4 times smaller. The exact optimum of the QP whose past
    window is moved by 10·check_tol of that output's scale in one entry, and in a second
    entry (of the input) by the amount that cancels the first in ``y·(Az - b)``: the gap
    cannot see it (first order), stationarity is exact, and only the equality check in the
    channel's own units refuses it (with one tolerance for all channels, check_tol·max|data|
    is 1e4 times too loose for this output)."""
    rng = np.random.default_rng(7)
    Y2 = np.column_stack([Y[:, 0], 1e-4 * rng.normal(size=Y.shape[0])])
    win = (U[40:43], Y2[40:43])
    r = np.array([1.0, 0.0])
    args = dict(T_ini=TI, horizon=N, polish="never", fallback_solver=None, codegen=False)
    ctrl = DeePC(U, Y2, reg_g="l2", reg_y="l2", **{**args, **KW})
    ctrl.reuse_active_set = False
    P, q, A, b, C, lo, hi = _qp(ctrl, r, win)
    assert C.shape[0] == 0
    _, y, _ = _kkt(P, q, A, b, C, [], np.zeros(0))
    tol = ctrl.check_tol
    # b = [vec(u_ini) (TI); vec(y_ini) (TI x 2, time-major)]: the small output's first entry
    k1 = TI + 1
    d1 = 10 * tol * max(np.abs(Y2[:, 1]).max(), abs(b[k1]))
    k2 = int(np.argmax(np.abs(y[:TI])))  # an input entry with a large multiplier
    d2 = -y[k1] * d1 / y[k2]
    assert abs(d2) < 0.1 * tol * np.abs(U).max()  # the input entry stays well inside
    assert d1 < 1e-2 * tol * max(np.abs(U).max(), np.abs(Y2).max())  # the old tolerance
    b2 = b.copy()
    b2[k1] += d1
    b2[k2] += d2
    sol = _answer_of(ctrl, _kkt(P, q, A, b2, C, [], np.zeros(0)), r, win)
    # independently: the plan's g misses the small output's window entry by d1
    ev = evaluate_deepc(
        U, Y2, TI, N, *win, r, sol.g, sol.sigma_y.ravel(), reg_g="l2", reg_y="l2", **KW
    )
    assert np.abs(ev["eq_y"]).max() == pytest.approx(d1, rel=1e-3)
    assert not sol.solved
    assert sol.status.startswith("inaccurate: equality residual"), sol.status
