"""The QP data of the forms against independent numpy constructions."""

import casadi as ca
import numpy as np
import pytest

import deepc_casadi.problem as problem
from deepc_casadi import DeePC
from deepc_casadi.problem import _affine_nonzeros

from reference import reference_deepc


def _full_hessian(ctrl, params, fn=None):
    """The form's Hessian with its parameter-dependent nonzeros filled in from ``fn``
    (default ``data_fn``)."""
    form = ctrl.form
    out = np.asarray((fn or form.data_fn)(params)).ravel()
    P = form.P.copy()
    P.data[form.P_var] = out[form.out_slices["P"]]
    return P.toarray()


@pytest.mark.slow
@pytest.mark.parametrize("affine", [False, True], ids=["symbolic", "affine"])
@pytest.mark.parametrize("reg_g", ["l2", "projection"])
@pytest.mark.parametrize("reg_y", ["l1", "l2"])
def test_reduced_hessian_equals_numpy(paper_data, rng, monkeypatch, reg_g, reg_y, affine):
    """P of g = Vβ written out in numpy: 2(YfV)ᵀQ(YfV) + 2(UfV)ᵀR(UfV) + 2λ_g W (+ 2λ_y I),
    from the SX function and from the evaluated ``d0 + J p`` (forced at every size)."""
    if affine:
        monkeypatch.setattr(problem, "AFFINE_MIN_INSTRUCTIONS", 0)
    _, u, y = paper_data
    Q, R = np.diag([100.0, 30.0]), np.array([[2.0, 0.5], [0.5, 1.0]])
    ctrl = DeePC(u, y, T_ini=2, horizon=6, Q=Q, R=R, reg_g=reg_g, reg_y=reg_y)
    spec, V = ctrl.spec, ctrl.form.extra["V"]
    r, N = V.shape[1], 6
    Qb, Rb = np.kron(np.eye(N), Q), np.kron(np.eye(N), R)
    YfV, UfV = spec.Yf @ V, spec.Uf @ V
    if reg_g == "l2":
        W = np.eye(r)  # ‖Vβ‖² = ‖β‖², V orthonormal
    else:
        # ‖(I - Π)g‖², Π the projector onto the row space of [Up; Yp; Uf]
        Phi = np.linalg.svd(np.vstack([spec.Up, spec.Yp, spec.Uf]), full_matrices=False)[2]
        Phi = Phi[: np.linalg.matrix_rank(np.vstack([spec.Up, spec.Yp, spec.Uf]))]
        W = V.T @ (np.eye(V.shape[0]) - Phi.T @ Phi) @ V
    sl = spec.param_slices()
    for lam_g, lam_y in [(0.3, 1e4), (7.0, 2.5)]:
        prm = rng.normal(size=spec.n_params)
        prm[sl["lambda_g"]], prm[sl["lambda_y"]] = lam_g, lam_y
        P = _full_hessian(ctrl, prm, ctrl.form.eval_fn if affine else None)
        ref = np.zeros_like(P)
        ref[:r, :r] = 2 * YfV.T @ Qb @ YfV + 2 * UfV.T @ Rb @ UfV + 2 * lam_g * W
        if reg_y == "l2":
            ref[r:, r:] = 2 * lam_y * np.eye(P.shape[0] - r)
        np.testing.assert_allclose(P, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_affine_nonzeros_shortcut_only_where_affine(rng):
    """``P(0) + J p`` for affine nonzeros, the symbolic entries where they are not (1/λ)."""
    z, p = ca.MX.sym("z", 3), ca.MX.sym("p", 2)
    W = rng.normal(size=(3, 3))
    W = W @ W.T
    for f, affine in [
        (ca.bilin(ca.DM(W), z, z) + p[0] * ca.dot(z, z) + 3 * p[1] * z[2] ** 2, True),
        (ca.bilin(ca.DM(W), z, z) + p[0] * z[0] ** 2 + z[1] ** 2 / p[1], False),
    ]:
        P_expr = ca.hessian(f, z)[0]
        P_nz = P_expr.nz[:]
        J = ca.jacobian(P_nz, p)
        P_var = np.unique(np.array(J.sparsity().get_triplet()[0], dtype=int))
        out = _affine_nonzeros(J, P_nz, P_var, p, ca.Function("P", [p], [P_nz])(np.zeros(2)))
        fn = ca.Function("out", [p], [out])
        sym = ca.Function("sym", [p], [P_nz[P_var.tolist()]])
        for _ in range(3):
            pv = np.abs(rng.normal(size=2)) + 0.5
            np.testing.assert_allclose(np.array(fn(pv)), np.array(sym(pv)), rtol=1e-13)
        # the shortcut holds no trace of the Hessian's expression graph: a product and a sum
        assert (fn.n_instructions() < sym.n_instructions()) == affine


@pytest.mark.parametrize(
    "reg_g,reg_y,bounds",
    [
        ("projection", "l1", False),
        ("projection", "l2", True),
        ("l2", "l1", True),
        ("l1", "l1", True),
        ("l1", "l2", False),
    ],
)
@pytest.mark.parametrize("forced", [False, True], ids=["default", "forced"])
def test_evaluated_data_equal_the_symbolic_data(
    paper_data, rng, monkeypatch, reg_g, reg_y, bounds, forced
):
    """The function evaluated per step gives the SX function's QP data at random parameters.
    It is ``d0 + J p`` exactly for the affine forms above the size limit (by default the
    projection form's 20 812 instructions, not the ℓ2 form's 8 436) and never for the ℓ1 dual
    with an ℓ2 slack, whose data have ``1/λ_y``."""
    if forced:
        monkeypatch.setattr(problem, "AFFINE_MIN_INSTRUCTIONS", 0)
    _, u, y = paper_data
    kw = dict(u_min=-0.5, u_max=0.4, y_min=-1.0, y_max=2.0) if bounds else {}
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg_g, reg_y=reg_y, codegen=False, **kw)
    form, spec = ctrl.form, ctrl.spec
    affine_data = not (reg_g == "l1" and reg_y == "l2")
    large = form.data_fn.n_instructions() > problem.AFFINE_MIN_INSTRUCTIONS
    assert form.eval_fn.is_a("MXFunction") == (affine_data and large)
    assert (form.eval_fn is form.data_fn) == (not (affine_data and large))
    sl = spec.param_slices()
    for _ in range(3):
        prm = rng.normal(size=spec.n_params)
        prm[sl["lambda_g"]], prm[sl["lambda_y"]] = rng.uniform(0.01, 10.0, size=2)
        want = np.asarray(form.data_fn(prm)).ravel()
        got = np.asarray(form.eval_fn(prm)).ravel()
        fin = np.isfinite(want)  # the free sides of the bounds: ±inf in both
        assert np.array_equal(got[~fin], want[~fin])
        scale = np.abs(want[fin]).max()
        np.testing.assert_allclose(got[fin], want[fin], rtol=1e-12, atol=1e-12 * scale)


def test_affine_evaluator_only_for_affine_data(rng, monkeypatch):
    """``d0 + J p`` for an affine function (equal at random points), the function itself for
    one with a product or a quotient of parameters, however many instructions it has."""
    monkeypatch.setattr(problem, "AFFINE_MIN_INSTRUCTIONS", 0)
    p = ca.SX.sym("p", 20)
    W, c = rng.normal(size=(50, 20)), rng.normal(size=50)
    lin = ca.mtimes(ca.DM(W), p) + ca.DM(c)
    for extra, affine in [(3 * p[0] - p[1], True), (p[0] * p[1], False), (1 / (2 + p[1]), False)]:
        fn = ca.Function("f", [p], [ca.vertcat(lin, extra)])
        got = problem._affine_evaluator(fn)
        assert (got is not fn) == affine and got.is_a("MXFunction") == affine
        for _ in range(3):
            x = rng.normal(size=20)
            want = np.asarray(fn(x)).ravel()
            np.testing.assert_allclose(np.asarray(got(x)).ravel(), want, rtol=1e-13, atol=1e-13)


# per-channel, asymmetric and one-sided bounds (a missing side is ±inf)
BOUNDS = {
    "u_one_sided": dict(u_max=[0.004, np.inf]),
    "u_per_channel": dict(u_min=[-0.02, -0.0015], u_max=[0.0015, 0.02]),
    "y_lower_only": dict(y_min=[-np.inf, -0.004]),
    "y_per_channel": dict(y_min=[-0.05, -0.004], y_max=[0.003, 0.05]),
}


def _bounds_hold(plan, lo, hi, tol):
    lo = np.broadcast_to(np.asarray(lo, float), plan.shape[1:]) if lo is not None else None
    hi = np.broadcast_to(np.asarray(hi, float), plan.shape[1:]) if hi is not None else None
    ok = True
    if lo is not None:
        ok &= bool(np.all(plan >= lo - tol))
    if hi is not None:
        ok &= bool(np.all(plan <= hi + tol))
    return ok


# (projection is left out: the cvxpy reference itself does not certify those cases)
@pytest.mark.slow
@pytest.mark.parametrize("reg_g,reg_y", [("l1", "l1"), ("l2", "l2"), ("l2", "l1")])
@pytest.mark.parametrize("case", list(BOUNDS))
def test_per_channel_and_one_sided_bounds_against_cvxpy(paper_data, reg_g, reg_y, case):
    """One-sided, per-channel and asymmetric bounds, in every form, tiled over time: the plan must
    satisfy every channel's bound at every step (checked here channel by channel) and reach the
    cvxpy optimum, and at least one bound must be active there (else the case tests nothing)."""
    _, u, y = paper_data
    kw = BOUNDS[case]
    ui, yi, r = u[100:102], y[100:102] + 0.005, np.array([0.02, -0.02])
    common = dict(Q=100.0, R=1.0, lambda_g=0.03, lambda_y=1e3, reg_g=reg_g, reg_y=reg_y)
    ctrl = DeePC(u, y, T_ini=2, horizon=6, fallback_solver=None, **common, **kw)
    sol = ctrl.solve(ui, yi, r)
    assert sol.solved, sol.status
    ref = reference_deepc(u, y, 2, 6, ui, yi, r, **common, **kw)
    assert ref["status"] == "optimal"
    for sig, plan in (("u", sol.u), ("y", sol.y)):
        lo, hi = kw.get(f"{sig}_min"), kw.get(f"{sig}_max")
        assert _bounds_hold(plan, lo, hi, 1e-7), (sig, plan)
    # a bound that binds at the optimum
    binds = False
    for sig in ("u", "y"):
        for side in ("min", "max"):
            b = kw.get(f"{sig}_{side}")
            if b is not None:
                b = np.asarray(b, float)
                fin = np.isfinite(b)
                binds |= bool(np.any(np.abs(ref[sig][:, fin] - b[fin]) < 1e-7))
    assert binds, "no bound is active at the reference optimum"
    assert sol.cost == pytest.approx(ref["cost"], rel=1e-6)
    np.testing.assert_allclose(sol.u, ref["u"], atol=1e-6 * max(1.0, np.abs(ref["u"]).max()))


@pytest.mark.slow
@pytest.mark.parametrize("reg_g", ["l1", "l2"])
def test_small_lambda_y_l1_slack_against_cvxpy(paper_data, reg_g):
    """Both signs of an ℓ1 slack are penalised the same, in both forms: with a small λ_y the ℓ1
    slack is nonzero, in both signs, at the optimum (checked on the cvxpy reference), so the
    slack term matters."""
    _, u, y = paper_data
    ui, yi = u[100:102], y[100:102] + np.array([[0.004, -0.004], [-0.003, 0.005]])
    r = np.array([0.01, -0.01])
    common = dict(Q=100.0, R=1.0, lambda_g=0.03, lambda_y=0.05, reg_g=reg_g, reg_y="l1")
    ref = reference_deepc(u, y, 2, 6, ui, yi, r, **common)
    s = ref["sigma_y"].ravel()
    assert ref["status"] == "optimal" and np.abs(s).max() > 1e-6, s
    ctrl = DeePC(u, y, T_ini=2, horizon=6, fallback_solver=None, **common)
    sol = ctrl.solve(ui, yi, r)
    assert sol.solved, sol.status
    assert sol.cost == pytest.approx(ref["cost"], rel=1e-6)


def test_zero_tracking_weights_qp_data(paper_data):
    """With Q = R = 0 the linear cost q is a
    structurally zero block; the QP data read back by slices must still be the right ones.
    Checked against the problem written out by hand for the ℓ2/ℓ2 reduced form:
    min λ_g‖β‖² + λ_y‖σ‖², UpV β = u_ini, YpV β - σ = y_ini (q = 0, b = [u_ini; y_ini])."""
    _, u, y = paper_data
    ctrl = DeePC(
        u, y, T_ini=2, horizon=6, Q=0.0, R=0.0, reg_g="l2", reg_y="l2", lambda_g=0.3, lambda_y=40.0
    )
    ui, yi, r = u[100:102], y[100:102], np.array([0.01, -0.01])
    d = ctrl.qp_data(ui, yi, r)
    V = ctrl.form.extra["V"]
    rk = V.shape[1]
    n = rk + 4
    np.testing.assert_array_equal(d["q"], np.zeros(n))
    np.testing.assert_allclose(d["b"], np.concatenate([ui.ravel(), yi.ravel()]), atol=1e-14)
    P = np.zeros((n, n))
    P[:rk, :rk] = 2 * 0.3 * np.eye(rk)
    P[rk:, rk:] = 2 * 40.0 * np.eye(4)
    np.testing.assert_allclose(d["P"].toarray(), P, atol=1e-12)


@pytest.mark.slow
def test_l1_dual_with_a_badly_scaled_output_weight(paper_data):
    """A badly scaled tracking weight, Q = diag(1e7, 1), keeps a (relatively) small weight on output
    2 that must still count; the ℓ1 dual's optimum must be the cvxpy one."""
    _, u, y = paper_data
    ui, yi, r = u[100:102], y[100:102], np.array([0.0, -0.02])
    common = dict(
        Q=np.diag([1e7, 1.0]), R=1e-3, lambda_g=1e-3, lambda_y=1e3, reg_g="l1", reg_y="l1"
    )
    ref = reference_deepc(u, y, 2, 6, ui, yi, r, **common)
    assert ref["status"] == "optimal"
    ctrl = DeePC(u, y, T_ini=2, horizon=6, fallback_solver=None, **common)
    sol = ctrl.solve(ui, yi, r)
    assert sol.solved, sol.status
    assert sol.cost == pytest.approx(ref["cost"], rel=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("reg_g,reg_y", [("l1", "l1"), ("l2", "l2"), ("projection", "l1")])
def test_problem_deepc_cost_equals_the_reference_cost(paper_data, rng, reg_g, reg_y):
    """The public ``problem.deepc_cost`` (the controller has its own cost) against
    ``reference.deepc_cost`` (loops, its own projector)."""
    from deepc_casadi.problem import deepc_cost, row_space_basis

    import reference as refmod

    _, u, y = paper_data
    ctrl = DeePC(
        u,
        y,
        T_ini=2,
        horizon=6,
        Q=np.diag([50.0, 20.0]),
        R=np.diag([1.0, 0.3]),
        reg_g=reg_g,
        reg_y=reg_y,
    )
    spec = ctrl.spec
    g = rng.normal(size=spec.Nc)
    sigma = rng.normal(size=spec.p * spec.T_ini)
    prm = rng.normal(size=spec.n_params)
    sl = spec.param_slices()
    prm[sl["lambda_g"]], prm[sl["lambda_y"]] = 0.7, 3.0
    Phi = np.vstack([spec.Up, spec.Yp, spec.Uf])
    basis = row_space_basis(Phi, spec.rank_rtol) if reg_g == "projection" else None
    got = deepc_cost(spec, g, sigma, prm, phi_basis=basis)
    Pi = refmod.projection_matrix(Phi)[0]
    want = refmod.deepc_cost(
        g,
        sigma,
        spec.Uf,
        spec.Yf,
        prm[sl["y_ref"]].reshape(6, 2),
        prm[sl["u_ref"]].reshape(6, 2),
        spec.Q,
        spec.R,
        0.7,
        3.0,
        reg_g,
        reg_y,
        Pi=Pi,
    )["cost"]
    assert got == pytest.approx(want, rel=1e-10)


def _reference_cost(spec, g, sigma, r, w: dict) -> float:
    """J of DESIGN.md §4 at ``(g, σ)`` by tests/reference.py (horizon 6, 2 outputs, u_ref 0)."""
    import reference as refmod

    Yr, Ur = np.tile(r, (6, 1)), np.zeros((6, 2))
    return refmod.deepc_cost(
        g, sigma, spec.Uf, spec.Yf, Yr, Ur, spec.Q, spec.R,
        w["lambda_g"], w["lambda_y"], w["reg_g"], w["reg_y"],
    )["cost"]  # fmt: skip


def test_l1_dual_recover_against_cvxpy_on_the_qp_data(paper_data):
    """``L1Dual.recover`` on an independent solution: the QP data of the ℓ1 dual
    (``qp_data``) are solved here with cvxpy; ``recover`` must turn its multipliers into a
    ``g`` that meets the past-input window and reaches the reference DeePC optimum."""
    import cvxpy as cp

    from deepc_casadi.problem import L1Dual

    _, u, y = paper_data
    ui, yi, r = u[100:102], y[100:102], np.array([0.01, -0.01])
    common = dict(Q=100.0, R=1.0, lambda_g=0.03, lambda_y=1e3, reg_g="l1", reg_y="l1")
    ctrl = DeePC(u, y, T_ini=2, horizon=6, **common)
    d = ctrl.qp_data(ui, yi, r)
    z = cp.Variable(d["q"].size)
    Cz = d["C"] @ z
    fin_u, fin_l = np.isfinite(d["u"]), np.isfinite(d["l"])
    hi_c = Cz[np.flatnonzero(fin_u)] <= d["u"][fin_u]
    lo_c = Cz[np.flatnonzero(fin_l)] >= d["l"][fin_l]
    prob = cp.Problem(
        cp.Minimize(0.5 * cp.quad_form(z, cp.psd_wrap(d["P"].toarray())) + d["q"] @ z),
        [hi_c, lo_c],
    )
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    w = np.zeros(d["l"].size)
    w[fin_u] += hi_c.dual_value
    w[fin_l] -= lo_c.dual_value
    g, sigma = L1Dual.recover(ctrl.form, ctrl.spec, z.value, np.zeros(0), w, d["params"])
    spec = ctrl.spec
    np.testing.assert_allclose(spec.Up @ g, ui.ravel(), atol=1e-6)
    ref = reference_deepc(u, y, 2, 6, ui, yi, r, **common)
    assert _reference_cost(spec, g, sigma, r, common) == pytest.approx(ref["cost"], rel=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["proxqp", "daqp"])
def test_l1_dual_answers_the_same_problem_in_other_units(solver):
    """Outputs read in units 1000 times larger (y' = y/1000, Q' = 1e6 Q, λ_y' = 1000 λ_y,
    bounds scaled) and inputs 1000 times smaller are the same problem in g: the plans must
    be the original units' plans, certified. Without the dual's variable scaling proxqp and
    DAQP solved 1 of 20 such windows (the multipliers of the y rows 1000 times larger)."""
    import control

    from deepc_casadi import DeePC
    from plants import GaussianNoise, collect_data, from_statespace

    A = np.array([[-1, 0.5, 0], [0, -2, 1], [0.3, 0, -0.5]])
    B = np.array([[1, 0], [0, 1], [0.5, 0.5]])
    C = np.array([[1, 0, 0], [0, 0, 1]])
    plant = from_statespace(control.ss(A, B, C, np.zeros((2, 2))), dt=0.2)
    u, y = collect_data(plant, T=200, variance=0.1, noise=GaussianNoise(1e-4), seed=0)
    kw = dict(T_ini=4, horizon=10, R=0.1, reg_g="l1", lambda_g=0.3, reg_y="l1", solver=solver)
    base = DeePC(u, y, Q=1.0, lambda_y=1e4, u_min=-0.8, u_max=0.8, y_max=2.0, **kw)
    su, sy = np.array([1e3, 1.0]), 1e-3
    other = DeePC(
        u * su,
        y * sy,
        Q=1.0 / sy**2,
        lambda_y=1e4 / sy,
        u_min=-0.8 * su,
        u_max=0.8 * su,
        y_max=2.0 * sy,
        **{**kw, "R": np.diag(0.1 / su**2)},
    )
    for t in (20, 57, 91, 130, 170):
        ref = np.array([0.3, 0.1])
        a = base.solve(u[t - 4 : t], y[t - 4 : t], ref)
        b = other.solve(u[t - 4 : t] * su, y[t - 4 : t] * sy, ref * sy)
        assert a.solved and b.solved, (a.status, b.status)
        assert b.cost == pytest.approx(a.cost, rel=1e-6)
        np.testing.assert_allclose(b.u / su, a.u, atol=1e-6 * np.abs(a.u).max())
        np.testing.assert_allclose(b.y / sy, a.y, atol=1e-6 * np.abs(a.y).max())


def test_scaled_dual_blocks_are_stated_and_the_data_kept_read_only(tmp_path):
    """Where the dual's multipliers are scaled (outputs in units 1000x larger), the exported
    README gives each scaled block's powers of 2, recomputed here from the data rows' norms;
    the controller's data arrays are read-only (a copy is rebuilt from them)."""
    import re

    from deepc_casadi import DeePC
    from plants import GaussianNoise, collect_data, paper_lti

    u, y = collect_data(paper_lti(), T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    ctrl = DeePC(u, y * 1e-3, T_ini=2, horizon=6, Q=1e8, lambda_y=1e7, y_max=1e-3)
    ctrl.export_c(tmp_path)
    readme = (tmp_path / "README.md").read_text()
    spec = ctrl.spec
    want = {
        "nu_yp": np.linalg.norm(spec.Yp, axis=1),
        "mu_y_hi": np.linalg.norm(spec.Yf, axis=1),
    }
    for block, norms in want.items():
        e = sorted({int(np.round(-v)) for v in np.log2(norms) if abs(v) > 3})
        got = re.search(rf"`{block}`: ([-\d, ]+)", readme)
        assert got is not None, readme
        assert [int(v) for v in got.group(1).split(",")] == e and e and min(e) > 3
    assert "`nu_up`:" not in readme  # input rows of ordinary scale keep the plain multipliers
    with pytest.raises(ValueError, match="read-only"):
        ctrl.u_data[0, 0] = 1.0


@pytest.mark.parametrize("reg_y", ["l1", "l2"])
def test_reduced_recover_against_cvxpy_on_the_qp_data(paper_data, reg_y):
    """``ReducedPrimal.recover`` on an independent solution: the reduced form's QP data are
    solved here with cvxpy, for a past window off the data (so the slack is used, with both
    signs); the recovered ``σ`` must be the DeePC slack ``Yp g - y_ini`` and ``(g, σ)`` must
    reach the reference optimum."""
    import cvxpy as cp

    from deepc_casadi.problem import ReducedPrimal

    _, u, y = paper_data
    ui, r = u[100:102], np.array([0.01, -0.01])
    yi = y[100:102] * np.array([[1.0, -1.0], [-1.0, 1.0]])
    common = dict(Q=100.0, R=1.0, lambda_g=1.0, lambda_y=1e-3, reg_g="l2", reg_y=reg_y)
    ctrl = DeePC(u, y, T_ini=2, horizon=6, codegen=False, **common)
    d = ctrl.qp_data(ui, yi, r)
    z = cp.Variable(d["q"].size)
    cons = [d["A"] @ z == d["b"]]
    fin_l = np.isfinite(d["l"])
    if fin_l.any():
        cons.append(d["C"][np.flatnonzero(fin_l)] @ z >= d["l"][fin_l])
    P = d["P"].toarray()
    obj = 0.5 * cp.quad_form(z, cp.psd_wrap(0.5 * (P + P.T))) + d["q"] @ z
    cp.Problem(cp.Minimize(obj), cons).solve(
        solver="CLARABEL", tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11
    )
    zin = np.zeros(d["l"].size)
    g, sigma = ReducedPrimal.recover(ctrl.form, ctrl.spec, z.value, None, zin, d["params"])
    spec = ctrl.spec
    want = spec.Yp @ g - yi.ravel()
    assert np.abs(want).max() > 1e-4 and want.min() < 0 < want.max()  # slack of both signs
    np.testing.assert_allclose(sigma, want, atol=1e-8)
    np.testing.assert_allclose(spec.Up @ g, ui.ravel(), atol=1e-8)
    ref = reference_deepc(u, y, 2, 6, ui, yi, r, **common)
    assert _reference_cost(spec, g, sigma, r, common) == pytest.approx(ref["cost"], rel=1e-6)


def test_row_space_basis_counts_singular_values_above_rtol():
    """``X = U diag(1, 1e-9) Wᵀ`` (U: two columns of a 4 x 4 Hadamard matrix / 2, so the
    rows of X have equal norms and scaling them to unit norm multiplies every singular
    value by the same factor; W random orthonormal): with ``rtol = 1e-10`` the rule
    ``s > rtol·s_max`` gives rank 2 and the basis spans W's two columns (projectors
    compared); with ``rtol = 1e-8`` rank 1. Rows scaled by 1e-6…1e6 (other units) and a
    zero row keep rank 2 and the same row space: the rank is decided on unit-norm rows."""
    rng = np.random.default_rng(0)
    U = 0.5 * np.array([[1.0, 1.0], [1.0, -1.0], [1.0, 1.0], [1.0, -1.0]])
    U[2:, 0] *= -1  # columns of a 4 x 4 Hadamard matrix, orthonormal
    W, _ = np.linalg.qr(rng.normal(size=(7, 2)))
    X = U @ np.diag([1.0, 1e-9]) @ W.T
    V = problem.row_space_basis(X, 1e-10)
    assert V.shape == (7, 2)
    np.testing.assert_allclose(V.T @ V, np.eye(2), atol=1e-12)
    np.testing.assert_allclose(V @ V.T, W @ W.T, atol=1e-6)
    assert problem.row_space_basis(X, 1e-8).shape == (7, 1)
    units = 10.0 ** rng.uniform(-6, 6, size=4)
    Xs = np.vstack([units[:, None] * X, np.zeros((1, 7))])
    Vs = problem.row_space_basis(Xs, 1e-10)
    assert Vs.shape == (7, 2)
    np.testing.assert_allclose(Vs @ Vs.T, W @ W.T, atol=1e-6)


def test_dual_scaling_is_the_nearest_power_of_two_of_the_inverse_row_norm(paper_data):
    """Outputs in units 1000 times smaller: the ℓ1 dual's y-row variables are scaled by the
    power of 2 nearest to the inverse norm of their data row (recomputed here from the
    Hankel blocks), exactly (a power of 2: mantissa 1/2), and the u-row variables of
    ordinary scale are not."""
    _, u, y = paper_data
    ctrl = DeePC(u, y * 1e-3, T_ini=2, horizon=6, Q=1e8, lambda_y=1e7, y_max=1e-3, codegen=False)
    d, sl, spec = ctrl.form.extra["z_scale"], ctrl.form.z_slices, ctrl.spec
    for block, rows in (("nu_yp", spec.Yp), ("mu_y_hi", spec.Yf)):
        e = -np.log2(np.linalg.norm(rows, axis=1))
        assert np.all(np.abs(e) > 3.0)  # far from unit norm: scaled
        np.testing.assert_array_equal(d[sl[block]], 2.0 ** np.round(e))
        mant, _ = np.frexp(d[sl[block]])
        np.testing.assert_array_equal(mant, 0.5)
    e_u = -np.log2(np.linalg.norm(spec.Up, axis=1))
    assert np.all(np.abs(e_u) <= 3.0)
    np.testing.assert_array_equal(d[sl["nu_up"]], 1.0)
