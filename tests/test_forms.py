"""The QP-form interface, proved by a form written here: a plain ℓ2 primal without the
row-space reduction (``z = [g; σ]``), registered from this test. The controller, its checks,
its sensitivities and ``to_function`` use it through the interface only; its answers are
compared with tests/reference.py's independent cvxpy solution."""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.checks import lagrangian_gap
from deepc_casadi.forms import FORMS, QPForm, ReducedPrimal, form_for, register
from deepc_casadi.problem import ProblemSpec, QPData, qp_data, sym_params

from reference import reference_deepc


class FullL2Primal(QPForm):
    """``min_g,σ`` of the DeePC problem with ``reg_g = "l2"`` and an ℓ2 slack, as written."""

    kind = "full_l2"
    label = "full ℓ2 primal"
    reg_g = ("l2",)
    description = "Full primal: z = [g; σ], every Hankel column a variable."

    def build(self, spec: ProblemSpec) -> QPData:
        if spec.reg_y != "l2":
            raise ValueError("this toy form takes reg_y='l2' only")
        p, par = sym_params(spec)
        Nc, ns = spec.Nc, spec.p * spec.T_ini
        g, sig = ca.MX.sym("g", Nc), ca.MX.sym("sigma", ns)
        z = ca.vertcat(g, sig)
        self.z_slices = {"g": slice(0, Nc), "sigma": slice(Nc, Nc + ns)}
        Qb = np.kron(np.eye(spec.N), spec.Q)
        Rb = np.kron(np.eye(spec.N), spec.R)
        ey = ca.mtimes(ca.DM(spec.Yf), g) - par["y_ref"]
        eu = ca.mtimes(ca.DM(spec.Uf), g) - par["u_ref"]
        f = (
            ca.bilin(ca.DM(Qb), ey, ey)
            + ca.bilin(ca.DM(Rb), eu, eu)
            + par["lambda_g"] * ca.dot(g, g)
            + par["lambda_y"] * ca.dot(sig, sig)
        )
        eq = ca.vertcat(
            ca.mtimes(ca.DM(spec.Up), g) - par["u_ini"],
            ca.mtimes(ca.DM(spec.Yp), g) - sig - par["y_ini"],
        )
        u_lo, u_hi, _, _ = spec.stacked_bounds()
        ineq = ca.mtimes(ca.DM(spec.Uf), g)
        return qp_data(spec, z, p, f, eq, ineq, ca.DM(u_lo), ca.DM(u_hi))

    def recover(self, x, w, params, sl):
        g = x[self.z_slices["g"]]
        return self.M @ g, g, x[self.z_slices["sigma"]]

    def optimality_gap(self, checker, point):
        return lagrangian_gap(checker, point)

    def g_sensitivity(self, dx, dw):
        return dx[self.z_slices["g"]]

    def g_symbolic(self, x, lam_rows):
        return x[self.z_slices["g"]]

    def plan_matrix(self):
        M = np.zeros((self.spec.Uf.shape[0], self.n))
        M[:, self.z_slices["g"]] = self.spec.Uf
        return M, "z"


@pytest.fixture
def full_l2():
    register(FullL2Primal, replace=True)
    yield FullL2Primal
    register(ReducedPrimal, replace=True)
    assert form_for("l2") is ReducedPrimal


def test_a_form_written_outside_the_package_solves_through_the_interface(paper_data, full_l2):
    _, u, y = paper_data
    u, y = u[:150], y[:150]  # Nc = 143 variables (no reduction), CasADi's VM: a quick build
    common = dict(Q=100.0, R=1.0, lambda_g=0.5, lambda_y=1e3, reg_g="l2", reg_y="l2")
    ctrl = DeePC(u, y, T_ini=2, horizon=6, u_min=-0.05, u_max=0.05, codegen=False, **common)
    assert isinstance(ctrl.form, FullL2Primal) and ctrl.form.n == ctrl.Nc + 4
    assert "full ℓ2 primal" in repr(ctrl)
    for k in (40, 90, 140):
        ui, yi, r = u[k - 2 : k], y[k - 2 : k], np.array([0.02, -0.01])
        ref = reference_deepc(u, y, 2, 6, ui, yi, r, u_min=-0.05, u_max=0.05, **common)
        sol = ctrl.solve(ui, yi, r)
        assert sol.ok and sol.solved, sol.status
        assert sol.cost == pytest.approx(ref["cost"], rel=1e-7)
        np.testing.assert_allclose(sol.u, ref["u"], atol=1e-7)
        np.testing.assert_allclose(sol.g, ref["g"], atol=1e-6 * np.abs(ref["g"]).max())
    # the same problem through the library's own reduced form
    FORMS["l2"] = ReducedPrimal
    red = DeePC(u, y, T_ini=2, horizon=6, u_min=-0.05, u_max=0.05, codegen=False, **common)
    want = red.solve(ui, yi, r)
    np.testing.assert_allclose(sol.u, want.u, atol=1e-8)
    # the sensitivity map and to_function ask the form too
    S, S_red = ctrl.sensitivity(), red.sensitivity()
    np.testing.assert_allclose(S["u"], S_red["u"], atol=1e-6 * np.abs(S_red["u"]).max())
    M, reads = ctrl.form.plan_matrix()
    assert reads == "z"
    z = np.concatenate([sol.g, sol.sigma_y.ravel()])
    np.testing.assert_allclose(M @ z, sol.u.ravel(), atol=1e-8)
    fn = ctrl.to_function("qpoases")
    plan = np.asarray(fn(ui, yi, r, common["lambda_g"])[0])
    np.testing.assert_allclose(plan, want.u, atol=1e-7)


def test_the_registry_refuses_what_it_cannot_use():
    with pytest.raises(TypeError, match="subclass of QPForm"):
        register(object)
    with pytest.raises(ValueError, match="already solved by ReducedPrimal"):
        register(FullL2Primal)
    with pytest.raises(ValueError, match="reg_g must be one of"):
        form_for("l3")


@pytest.mark.parametrize("reg_g", ["l1", "l2"])
def test_the_library_forms_give_the_exports_plan_matrix(paper_data, reg_g):
    """``form.plan_matrix()`` (what the C export multiplies) maps a solution to the solved
    plan, and the README paragraph it names is the form's own."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=6, reg_g=reg_g, codegen=False)
    M, reads = ctrl.form.plan_matrix()
    assert reads == ("w" if reg_g == "l1" else "z")
    sol = ctrl.solve(u[100:102], y[100:102], [0.01, 0.0])
    v = ctrl._last.x if reads == "z" else ctrl._last.w[: M.shape[1]]
    np.testing.assert_allclose(M @ v, sol.u.ravel(), atol=1e-9)
    assert ctrl.form.export_macros() == {"FORM_REDUCED": int(reg_g != "l1")}


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("make") is None, reason="needs make and gcc")
def test_a_form_written_outside_the_package_exports_a_c_controller(paper_data, full_l2, tmp_path):
    """``export_c`` asks the form too: the toy form's C step (DAQP) gives ``solve``'s plan,
    and the README states the form's description (it names no template of its own)."""
    _, u, y = paper_data
    u, y = u[:150], y[:150]
    common = dict(Q=100.0, R=1.0, lambda_g=0.5, lambda_y=1e3, reg_g="l2", reg_y="l2")
    ctrl = DeePC(u, y, T_ini=2, horizon=6, u_min=-0.05, u_max=0.05, codegen=False, **common)
    assert isinstance(ctrl.form, FullL2Primal)
    ctrl.export_c(tmp_path, solver="daqp")
    assert FullL2Primal.description in (tmp_path / "README.md").read_text()
    build = subprocess.run(["make"], cwd=tmp_path, capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-3000:]
    for k, r in ((40, [0.02, -0.01]), (90, [0.2, 0.1])):
        ini = (u[k - 2 : k], y[k - 2 : k])
        sol = ctrl.solve(*ini, r)
        params = ctrl.qp_data(*ini, r)["params"]
        run = subprocess.run(
            ["./prog", *map(repr, np.asarray(params, float).tolist())],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=60,
        )
        out = {ln.split()[0]: np.array(ln.split()[1:], float) for ln in run.stdout.splitlines()}
        assert sol.solved and int(out["status"][0]) == 0, run.stdout[-500:]
        np.testing.assert_allclose(out["u_plan"].reshape(6, 2), sol.u, atol=1e-6)
