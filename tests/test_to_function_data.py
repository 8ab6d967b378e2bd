"""``to_function(data="inputs")``: one casadi.Function for every data set. Its plans are
checked against DeePC.solve on the same data (another formulation: the reduced form
``g = V β`` with NumPy's data, against the Function's QP in ``g`` on symbolic Hankel blocks),
its derivative with respect to the data against finite differences."""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from deepc_casadi import DeePC
from plants import GaussianNoise, collect_data, paper_lti

BASE = dict(T_ini=2, horizon=8, Q=100.0, R=1.0, lambda_g=0.03, lambda_y=1e4, reg_g="l2")


@pytest.fixture(scope="module")
def data():
    plant = paper_lti()
    u1, y1 = collect_data(plant, T=160, noise=GaussianNoise(1e-6), seed=0)
    u2, y2 = collect_data(plant, T=160, noise=GaussianNoise(1e-6), seed=1)
    return (u1, y1), (u2, 1.3 * y2)  # the second set: another plant gain


def _kw(reg_y, bound):
    return dict(BASE, reg_y=reg_y, u_min=None if bound is None else -bound, u_max=bound)


def _close(out, sol):
    for a, b in zip(out, (sol.u, sol.y), strict=True):
        a = np.asarray(a)
        assert a.shape == b.shape
        assert np.max(np.abs(a - b)) <= 1e-6 * max(1.0, np.abs(b).max())


@pytest.mark.parametrize("reg_y", ["l2", "l1"])
@pytest.mark.parametrize("bound", [None, 0.5])
def test_plans_equal_solve_on_the_same_data(data, reg_y, bound):
    (u1, y1), (u2, y2) = data
    ctrl = DeePC(u1, y1, **_kw(reg_y, bound))
    fn = ctrl.to_function(data="inputs")
    assert fn.name_in() == ["u_ini", "y_ini", "y_ref", "lambda_g", "u_data", "y_data"]
    other = DeePC(u2, y2, **_kw(reg_y, bound))
    active = False
    for t in (40, 75, 110):
        for ref, lam in (([0.6, -0.4], 0.03), ([20.0, -10.0], 0.3)):  # the second: at the bound
            for c, (u, y) in ((ctrl, (u1, y1)), (other, (u2, y2))):
                ui, yi = u[t - 2 : t], y[t - 2 : t]
                sol = c.solve(ui, yi, ref, lambda_g=lam)
                assert sol.solved
                _close(fn(ui, yi, ref, lam, u, y), sol)
                active |= bound is not None and np.isclose(np.abs(sol.u).max(), bound)
    assert active or bound is None


def test_one_function_follows_update_data(data):
    (u1, y1), (u2, y2) = data
    ctrl = DeePC(u1, y1, **_kw("l2", 0.5))
    fn, frozen = ctrl.to_function(data="inputs"), ctrl.to_function()
    ui, yi = u2[60:62], y2[60:62]
    before = np.asarray(frozen(ui, yi, [0.6, -0.4], 0.03)[0])
    ctrl.update_data(u2, y2)
    _close(fn(ui, yi, [0.6, -0.4], 0.03, u2, y2), ctrl.solve(ui, yi, [0.6, -0.4]))
    np.testing.assert_array_equal(np.asarray(frozen(ui, yi, [0.6, -0.4], 0.03)[0]), before)


def test_all_inputs_with_data(data):
    (u1, y1), _ = data
    ctrl = DeePC(u1, y1, **_kw("l2", 0.5))
    fn = ctrl.to_function(data="inputs", inputs="all", reference="trajectory")
    assert fn.name_in() == [
        "u_ini", "y_ini", "y_ref", "lambda_g", "u_ref", "lambda_y", "u_data", "y_data"
    ]  # fmt: skip
    rng = np.random.default_rng(3)
    y_ref, u_ref = rng.normal(size=(8, 2)), 0.1 * rng.normal(size=(8, 2))
    ui, yi = u1[90:92], y1[90:92]
    sol = ctrl.solve(ui, yi, y_ref, u_ref=u_ref, lambda_g=0.1, lambda_y=50.0)
    _close(fn(ui, yi, y_ref, 0.1, u_ref, 50.0, u1, y1), sol)


def test_derivative_in_the_data_by_finite_differences(data):
    (u1, y1), _ = data
    ctrl = DeePC(u1, y1, **_kw("l2", None))
    fn = ctrl.to_function(data="inputs", solver="daqp")
    ui, yi, ref = u1[40:42], y1[40:42], [0.6, -0.4]
    yd = ca.MX.sym("y_data", *y1.shape)
    J = ca.Function("J", [yd], [ca.jacobian(ca.vec(fn(ui, yi, ref, 0.03, u1, yd)[0]), yd)])
    jac = np.asarray(J(y1))
    h = 1e-6
    for i, c in ((50, 1), (41, 0), (100, 0)):
        E = np.zeros_like(y1)
        E[i, c] = h
        up = np.asarray(fn(ui, yi, ref, 0.03, u1, y1 + E)[0]).T.ravel()
        dn = np.asarray(fn(ui, yi, ref, 0.03, u1, y1 - E)[0]).T.ravel()
        fd = (up - dn) / (2 * h)
        col = jac[:, c * y1.shape[0] + i]  # column-major vec of y_data
        assert np.abs(col - fd).max() <= 1e-5 * max(1.0, np.abs(fd).max())


@pytest.mark.parametrize(
    "kw,message",
    [
        (dict(reg_g="l1"), "reg_g='l1'"),
        (dict(reg_g="projection"), "reg_g='projection'"),
        (dict(R_delta=0.5), "general terms"),
        (dict(hankel_rank="auto", order=2), "low-rank"),
    ],
)
def test_data_inputs_refused_with_the_reason(data, kw, message):
    (u1, y1), _ = data
    ctrl = DeePC(u1, y1, **dict(BASE, **kw))
    with pytest.raises(ValueError, match=message) as err:
        ctrl.to_function(data="inputs")
    assert "data='inputs'" in str(err.value) and "data='frozen'" in str(err.value)
    ctrl.to_function()  # the frozen Function is still offered


def test_bad_data_argument(data):
    (u1, y1), _ = data
    ctrl = DeePC(u1, y1, **BASE)
    with pytest.raises(ValueError, match="data must be 'frozen' or 'inputs'"):
        ctrl.to_function(data="online")
    with pytest.raises(ValueError, match="data='inputs'"):
        ctrl.to_function(inputs="data")
    with pytest.raises(ValueError, match="differentiable"):
        ctrl.to_function(data="inputs", solver="proxqp")


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_generated_c_with_the_data_as_inputs(data, tmp_path, monkeypatch):
    """The embedded adaptive case: CasADi's C of the qrqp Function (no solver library),
    compiled and called on new data, plans of DeePC.solve on them."""
    (u1, y1), (u2, y2) = data
    ctrl = DeePC(u1, y1, **_kw("l2", 0.5))
    fn = ctrl.to_function(data="inputs", solver="qrqp", name="deepc_data")
    monkeypatch.chdir(tmp_path)  # CasADi writes into the working directory
    fn.generate("deepc_data.c", {"with_header": True})
    cmd = ["gcc", "-O1", "-fPIC", "-shared", "deepc_data.c", "-o", "deepc_data.so", "-lm"]
    subprocess.run(cmd, check=True)
    ext = ca.external("deepc_data", str(tmp_path / "deepc_data.so"))
    other = DeePC(u2, y2, **_kw("l2", 0.5))
    for t in (40, 90):
        ui, yi, ref = u2[t - 2 : t], y2[t - 2 : t], [20.0, -10.0]
        _close(ext(ui, yi, ref, 0.3, u2, y2), other.solve(ui, yi, ref, lambda_g=0.3))
