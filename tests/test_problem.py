"""The QP data of the forms against independent numpy constructions."""

import casadi as ca
import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.problem import _affine_nonzeros


def _full_hessian(ctrl, params):
    """The form's Hessian with its parameter-dependent nonzeros filled in from ``data_fn``."""
    form = ctrl.form
    out = np.asarray(form.data_fn(params)).ravel()
    P = form.P.copy()
    P.data[form.P_var] = out[form.out_slices["P"]]
    return P.toarray()


@pytest.mark.parametrize("reg_g", ["l2", "projection"])
@pytest.mark.parametrize("reg_y", ["l1", "l2"])
def test_reduced_hessian_equals_numpy(paper_data, rng, reg_g, reg_y):
    """P of g = Vβ written out in numpy: 2(YfV)ᵀQ(YfV) + 2(UfV)ᵀR(UfV) + 2λ_g W (+ 2λ_y I)."""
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
        P = _full_hessian(ctrl, prm)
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
