"""The QP data of the forms against independent numpy constructions."""

import casadi as ca
import numpy as np
import pytest

import deepc_casadi.problem as problem
from deepc_casadi import DeePC
from deepc_casadi.problem import _affine_nonzeros


def _full_hessian(ctrl, params, fn=None):
    """The form's Hessian with its parameter-dependent nonzeros filled in from ``fn``
    (default ``data_fn``)."""
    form = ctrl.form
    out = np.asarray((fn or form.data_fn)(params)).ravel()
    P = form.P.copy()
    P.data[form.P_var] = out[form.out_slices["P"]]
    return P.toarray()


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
