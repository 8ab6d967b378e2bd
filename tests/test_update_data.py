"""DeePC.update_data: new data without code generation give the plans of a controller built
from scratch on them (an independent build, through the symbolic forms), and bad input
leaves the old data in place."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import deepc_casadi.codegen as codegen
import deepc_casadi.controller as controller
from deepc_casadi import DeePC
from plants import GaussianNoise, collect_data, paper_lti

BASE = dict(T_ini=2, horizon=8, Q=100.0, R=1.0, lambda_g=0.03, lambda_y=1e4)
CASES = [
    (reg_g, reg_y, bound)
    for reg_g in ("l1", "l2", "projection")
    for reg_y in ("l1", "l2")
    for bound in (None, 0.5)
]


@pytest.fixture(scope="module")
def data():
    plant = paper_lti()
    u1, y1 = collect_data(plant, T=160, noise=GaussianNoise(1e-6), seed=0)
    u2, y2 = collect_data(plant, T=160, noise=GaussianNoise(1e-6), seed=1)
    return (u1, y1), (u2, 1.3 * y2)  # the second set: another plant gain


@pytest.fixture
def no_compile(monkeypatch):
    """Counts every code generation or compilation (the counter is the fixture's value)."""
    calls = []

    def spy(name, real):
        def f(*a, **k):
            calls.append(name)
            return real(*a, **k)

        return f

    monkeypatch.setattr(codegen, "_build", spy("_build", codegen._build))
    monkeypatch.setattr(codegen, "compile_function", spy("cf", codegen.compile_function))
    monkeypatch.setattr(controller, "compile_function", spy("ctrl", controller.compile_function))
    return calls


def _windows(u, y, k=4):
    return [(u[t - 2 : t], y[t - 2 : t]) for t in range(40, 40 + 25 * k, 25)]


def _same_plans(a: DeePC, b: DeePC, u, y, ref=(0.6, -0.4)):
    for ui, yi in _windows(u, y):
        sa, sb = a.solve(ui, yi, list(ref)), b.solve(ui, yi, list(ref))
        assert sa.solved and sb.solved, (sa.status, sb.status)
        scale = max(1.0, np.abs(sb.u).max())
        assert np.max(np.abs(sa.u - sb.u)) <= 1e-10 * scale
        assert np.max(np.abs(sa.y - sb.y)) <= 1e-10 * max(1.0, np.abs(sb.y).max())


def _same_qp(a: DeePC, b: DeePC, ui, yi):
    qa, qb = a.qp_data(ui, yi, [1.0, 0.5]), b.qp_data(ui, yi, [1.0, 0.5])
    for k in "PAC":
        d, ref = (qa[k] - qb[k]).toarray(), qb[k].toarray()
        assert np.abs(d).max(initial=0.0) <= 1e-10 * max(1.0, np.abs(ref).max(initial=0.0))
    for k in "qblu":
        np.testing.assert_allclose(qa[k], qb[k], rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("reg_g,reg_y,bound", CASES)
def test_update_gives_the_plans_of_a_fresh_build(data, no_compile, reg_g, reg_y, bound):
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g=reg_g, reg_y=reg_y, u_min=None if bound is None else -bound)
    kw["u_max"] = bound
    ctrl = DeePC(u1, y1, **kw)
    fresh = DeePC(u2, y2, **kw)
    ctrl.solve(u1[-2:], y1[-2:], [0.2, 0.1])  # a warm start from the old data
    no_compile.clear()
    info = ctrl.update_data(u2, y2)
    assert no_compile == []
    assert info.path in ("generated C", "generated C, rescaled", "numeric affine")
    np.testing.assert_array_equal(ctrl.u_data, u2)
    _same_qp(ctrl, fresh, u2[-2:], y2[-2:])
    _same_plans(ctrl, fresh, u2, y2)
    assert no_compile == []


def test_l1_dual_rescaled_when_the_units_change(data, no_compile):
    """Outputs in units 1e4 smaller: the dual's power-of-2 scale changes, its C is reused."""
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g="l1", reg_y="l2", u_max=0.5, Q=1e-6)  # Q in the new units
    ctrl = DeePC(u1, y1, **kw)
    fresh, back = DeePC(u2, 1e4 * y2, **kw), DeePC(u1, y1, **kw)
    no_compile.clear()
    assert ctrl.update_data(u2, 1e4 * y2).path == "generated C, rescaled"
    _same_qp(ctrl, fresh, u2[-2:], 1e4 * y2[-2:])
    _same_plans(ctrl, fresh, u2, 1e4 * y2, ref=(6e3, -4e3))
    # and back: the scales compose
    assert ctrl.update_data(u1, y1).path == "generated C"
    _same_plans(ctrl, back, u1, y1)
    assert no_compile == []


@pytest.mark.parametrize("reg_g", ["l1", "l2"])
def test_update_of_a_general_problem(data, no_compile, reg_g):
    """A general term (input-rate weight and limits): the form built again, no C."""
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g=reg_g, R_delta=0.5, du_max=0.3, du_min=-0.3, u_max=0.8)
    ctrl, fresh = DeePC(u1, y1, **kw), DeePC(u2, y2, **kw)
    no_compile.clear()
    assert ctrl.update_data(u2, y2).path == "rebuilt (virtual machine)"
    assert no_compile == []
    _same_qp(ctrl, fresh, u2[-2:], y2[-2:])
    _same_plans(ctrl, fresh, u2, y2)


def test_sensitivity_and_a_copy_after_an_update(data):
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g="l2", reg_y="l2")
    ctrl, fresh = DeePC(u1, y1, **kw), DeePC(u2, y2, **kw)
    ctrl.update_data(u2, y2)
    for c in (ctrl, fresh):
        assert c.solve(u2[-2:], y2[-2:], [0.3, 0.1]).solved
    sa, sb = ctrl.sensitivity(), fresh.sensitivity()
    np.testing.assert_allclose(sa["u"], sb["u"], atol=1e-8)
    import copy

    twin = copy.deepcopy(ctrl)  # rebuilt from the new data
    np.testing.assert_array_equal(twin.u_data, u2)


def _bad_inputs(u, y):
    nan = y.copy()
    nan[5, 1] = np.nan
    return {
        "short": (u[:-1], y[:-1], "shape"),
        "channels": (u[:, :1], y, "channels|columns|shape"),
        "nan": (u, nan, "NaN|finite"),
        "not exciting": (np.ones_like(u), y, "persistently exciting"),
    }


@pytest.mark.parametrize("case", ["short", "channels", "nan", "not exciting"])
def test_bad_input_raises_and_keeps_the_old_data(data, case):
    (u1, y1), (u2, y2) = data
    ctrl = DeePC(u1, y1, **dict(BASE, reg_g="l1"))
    before = ctrl.solve(u1[-2:], y1[-2:], [0.5, 0.5]).u
    bu, by, msg = _bad_inputs(u2, y2)[case]
    with pytest.raises(ValueError, match=msg):
        ctrl.update_data(bu, by)
    np.testing.assert_array_equal(ctrl.u_data, u1)
    np.testing.assert_array_equal(ctrl.y_data, y1)
    ctrl.reset()
    np.testing.assert_allclose(ctrl.solve(u1[-2:], y1[-2:], [0.5, 0.5]).u, before, atol=1e-10)


def test_a_failing_refresh_keeps_the_old_data(data, monkeypatch):
    (u1, y1), (u2, y2) = data
    ctrl = DeePC(u1, y1, **dict(BASE, reg_g="l2"))
    form_cls = type(ctrl.form)

    def broken(self, spec):
        raise RuntimeError("refresh failed")

    monkeypatch.setattr(form_cls, "refresh", broken)
    with pytest.raises(RuntimeError, match="refresh failed"):
        ctrl.update_data(u2, y2)
    monkeypatch.undo()
    np.testing.assert_array_equal(ctrl.u_data, u1)
    _same_plans(ctrl, DeePC(u1, y1, **dict(BASE, reg_g="l2")), u1, y1)


class _Blocking:
    """A backend whose solve waits for ``release`` after signalling ``entered``."""

    def __init__(self, inner):
        self.inner, self.name = inner, inner.name
        self.entered, self.release = threading.Event(), threading.Event()

    def setup(self, *args):
        self.inner.setup(*args)

    def reset(self):
        self.inner.reset()

    def solve(self, *args):
        self.entered.set()
        assert self.release.wait(30.0)
        return self.inner.solve(*args)


def test_update_during_a_solve_waits_for_it(data):
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g="l2", reg_y="l2")
    ctrl = DeePC(u1, y1, **kw, settings=None)
    ctrl.reuse_active_set = False  # every step through the backend
    blockers = []
    ctrl.wrap_backends(lambda b, k: blockers.append(_Blocking(b)) or blockers[-1])
    out = {}
    solver = threading.Thread(
        target=lambda: out.update(sol=ctrl.solve(u1[-2:], y1[-2:], [0.5, 0.5]))
    )
    updater = threading.Thread(target=lambda: out.update(info=ctrl.update_data(u2, y2)))
    solver.start()
    assert blockers[0].entered.wait(30.0)
    updater.start()
    updater.join(0.2)
    assert updater.is_alive()  # held by the controller's lock
    np.testing.assert_array_equal(ctrl.u_data, u1)
    blockers[0].release.set()
    blockers[-1].release.set()
    solver.join(30.0)
    updater.join(30.0)
    old = DeePC(u1, y1, **kw).solve(u1[-2:], y1[-2:], [0.5, 0.5])
    np.testing.assert_allclose(out["sol"].u, old.u, atol=1e-9)  # solved on the old data
    np.testing.assert_array_equal(ctrl.u_data, u2)
    new = DeePC(u2, y2, **kw)
    np.testing.assert_allclose(
        ctrl.solve(u2[-2:], y2[-2:], [0.5, 0.5]).u,
        new.solve(u2[-2:], y2[-2:], [0.5, 0.5]).u,
        atol=1e-9,
    )


def test_to_function_refuses_data_inputs_and_keeps_its_data(data):
    (u1, y1), (u2, y2) = data
    ctrl = DeePC(u1, y1, **dict(BASE, reg_g="l2", reg_y="l2"))
    with pytest.raises(ValueError, match="frozen"):
        ctrl.to_function(inputs="data")
    fn = ctrl.to_function()
    before = np.asarray(fn(u1[-2:], y1[-2:], [0.5, 0.5], 0.03)[0])
    ctrl.update_data(u2, y2)
    np.testing.assert_array_equal(np.asarray(fn(u1[-2:], y1[-2:], [0.5, 0.5], 0.03)[0]), before)
    new = np.asarray(ctrl.to_function()(u1[-2:], y1[-2:], [0.5, 0.5], 0.03)[0])
    np.testing.assert_allclose(new, ctrl.solve(u1[-2:], y1[-2:], [0.5, 0.5]).u, atol=1e-6)


@pytest.mark.parametrize("reg_y", ["l1", "l2"])
def test_a_new_rank_of_the_row_space(no_compile, reg_y):
    """Noisy data (full row rank) replaced by exact ones (rank m·L + n): the reduced form
    gets fewer variables, still without C."""
    plant = paper_lti()
    u1, y1 = collect_data(plant, T=160, noise=GaussianNoise(1e-6), seed=0)
    u2, y2 = collect_data(plant, T=160, seed=1)
    kw = dict(BASE, reg_g="l2", reg_y=reg_y, u_max=0.5, u_min=-0.5)
    ctrl, fresh = DeePC(u1, y1, **kw), DeePC(u2, y2, **kw)
    assert fresh.form.n < ctrl.form.n
    no_compile.clear()
    assert ctrl.update_data(u2, y2).path == "numeric affine"
    assert no_compile == [] and ctrl.form.n == fresh.form.n
    _same_qp(ctrl, fresh, u2[-2:], y2[-2:])
    _same_plans(ctrl, fresh, u2, y2)
    ctrl.update_data(u1, y1)  # and back to the larger basis
    _same_plans(ctrl, DeePC(u1, y1, **kw), u1, y1)


def test_low_rank_data_are_approximated_again(data, no_compile):
    """``hankel_rank``: the paper's low-rank step runs on the new data too."""
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g="l1", hankel_rank="auto", order=2)
    ctrl, fresh = DeePC(u1, y1, **kw), DeePC(u2, y2, **kw)
    no_compile.clear()
    ctrl.update_data(u2, y2)
    assert no_compile == []
    np.testing.assert_allclose(ctrl.low_rank.y, fresh.low_rank.y, atol=1e-12)
    _same_plans(ctrl, fresh, u2, y2)


class _SetupFails(_Blocking):
    """A backend whose next ``setup`` raises (then works again)."""

    fail = False

    def setup(self, *args):
        if self.fail:
            self.fail = False
            raise RuntimeError("setup refused (test)")
        self.inner.setup(*args)

    def solve(self, *args):
        return self.inner.solve(*args)


def test_a_failing_solver_setup_restores_the_old_qp(data):
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g="l1")
    ctrl, old = DeePC(u1, y1, **kw), DeePC(u1, y1, **kw)
    wrapped = []
    ctrl.wrap_backends(lambda b, k: wrapped.append(_SetupFails(b)) or wrapped[-1])
    wrapped[0].fail = True
    with pytest.raises(RuntimeError, match="setup refused"):
        ctrl.update_data(u2, y2)
    np.testing.assert_array_equal(ctrl.u_data, u1)
    _same_plans(ctrl, old, u1, y1)


# ------------------------------------------------------------ solver objects kept in place
def _leaf(backend):
    """The solver under the guard and the screening wrappers."""
    while True:
        inner = getattr(backend, "inner", None) or getattr(backend, "_full", None)
        if inner is None:
            return backend
        backend = inner


def _screened(backend):
    """The row screening in the wrappers of ``backend``, or None."""
    while backend is not None and not hasattr(backend, "_full"):
        backend = getattr(backend, "inner", None)
    return backend


@pytest.fixture
def constructions(monkeypatch):
    """Counts proxsuite and OSQP solver objects made and every backend ``setup``."""
    import osqp
    import proxsuite

    from deepc_casadi.backends import daqp as daqp_mod
    from deepc_casadi.backends import osqp as osqp_mod
    from deepc_casadi.backends import proxqp as proxqp_mod
    from deepc_casadi.backends import screening as screening_mod

    calls: list[str] = []

    def spy(owner, attr, name):
        real = getattr(owner, attr)

        def f(*a, **k):
            calls.append(name)
            return real(*a, **k)

        monkeypatch.setattr(owner, attr, f)

    spy(proxsuite.proxqp.dense, "QP", "proxsuite QP")
    spy(osqp, "OSQP", "OSQP")
    for mod, cls in (
        (proxqp_mod, "ProxQPBackend"),
        (daqp_mod, "DAQPBackend"),
        (osqp_mod, "OSQPBackend"),
        (screening_mod, "ScreenedBackend"),
    ):
        spy(getattr(mod, cls), "setup", f"{cls}.setup")
    return calls


SOLVER_CASES = [
    (solver, *case)
    for solver in ("proxqp", "daqp", "osqp")
    for case in CASES
    if not (solver == "osqp" and case[0] == "l1")  # OSQP: seconds per step on the ℓ1 dual
]


@pytest.mark.parametrize("solver,reg_g,reg_y,bound", SOLVER_CASES)
def test_update_keeps_the_solver_objects_and_their_warm_start(
    data, constructions, solver, reg_g, reg_y, bound
):
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g=reg_g, reg_y=reg_y, solver=solver)
    kw.update(u_min=None if bound is None else -bound, u_max=bound)
    ctrl, fresh = DeePC(u1, y1, **kw), DeePC(u2, y2, **kw)
    ctrl.reuse_active_set = False  # the steps through the backends: warm starts exist
    for ui, yi in _windows(u1, y1):
        assert ctrl.solve(ui, yi, [0.6, -0.4]).solved
    leaves = [_leaf(b) for b, _ in ctrl._backends]
    objects = [getattr(b, "_qp", None) or getattr(b, "_solver", None) for b in leaves]
    # the screening's full backend is updated before its next solve: its previous solution
    # is the warm start that moves now
    screened = [_screened(b) for b, _ in ctrl._backends]
    pairs = zip(leaves, screened, strict=True)
    warm = [getattr(b, "_warm", None) if s is None else s._prev for b, s in pairs]
    constructions.clear()
    ctrl.update_data(u2, y2)
    assert constructions == []  # no solver object made, no setup: updated in place
    assert [_leaf(b) for b, _ in ctrl._backends] == leaves
    assert [getattr(b, "_qp", None) or getattr(b, "_solver", None) for b in leaves] == objects
    x_map = ctrl.form.warm_map(DeePC(u1, y1, **kw).form)
    for b, s, w in zip(leaves, screened, warm, strict=True):
        if w is not None:  # proxqp, the screening: the warm start kept, its primal point mapped
            now = b._warm if s is None else s._prev
            np.testing.assert_allclose(now[0], x_map(w[0]), atol=1e-12)
            np.testing.assert_array_equal(now[2], w[2])
    _same_qp(ctrl, fresh, u2[-2:], y2[-2:])
    _same_plans(ctrl, fresh, u2, y2)


def test_warm_maps_by_hand(data):
    """The reduced form's map keeps the part of g in the new row space (a projection by
    least squares here); the ℓ1 dual's keeps ν = d·z across a change of scale."""
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g="l2", reg_y="l2")
    a, b = DeePC(u1, y1, **kw), DeePC(u2, y2, **kw)
    T = b.form.warm_map(a.form)
    beta = np.random.default_rng(0).standard_normal(a.form.n)
    g_old = a.form.extra["V"] @ beta[a.form.z_slices["beta"]]
    g_new = b.form.extra["V"] @ T(beta)[b.form.z_slices["beta"]]
    M = np.vstack([b.spec.Up, b.spec.Yp, b.spec.Uf, b.spec.Yf])
    proj = M.T @ np.linalg.lstsq(M @ M.T, M @ g_old, rcond=None)[0]
    np.testing.assert_allclose(g_new, proj, atol=1e-8 * np.abs(g_old).max())
    s = a.form.z_slices["sigma"]
    np.testing.assert_array_equal(T(beta)[s], beta[s])
    np.testing.assert_allclose(a.form.warm_map(a.form)(beta), beta, atol=1e-12)
    kw = dict(BASE, reg_g="l1", reg_y="l2", u_max=0.5, Q=1e-6)
    c, d = DeePC(u1, y1, **kw), DeePC(u2, 1e4 * y2, **kw)
    assert not np.array_equal(c.form.extra["z_scale"], d.form.extra["z_scale"])
    z = np.random.default_rng(1).standard_normal(c.form.n)
    nu = c.form.extra["z_scale"] * z
    np.testing.assert_allclose(d.form.extra["z_scale"] * d.form.warm_map(c.form)(z), nu)


def test_the_screenings_full_problem_gets_the_new_matrices(data):
    """The row screening updates its full-problem backend before its next full solve: a
    reset after the update (the next solve is a full one: no input bounds, so no bound
    multipliers the working sets could fix) gives the fresh plans."""
    (u1, y1), (u2, y2) = data
    kw = dict(BASE, reg_g="l1", reg_y="l2")
    ctrl, fresh = DeePC(u1, y1, **kw), DeePC(u2, y2, **kw)
    screened = [s for s in (_screened(b) for b, _ in ctrl._backends) if s is not None]
    assert screened  # the ℓ1 dual's default backend screens its rows
    ctrl.solve(u1[-2:], y1[-2:], [0.2, 0.1])
    ctrl.update_data(u2, y2)
    assert screened[0]._full_update is not None
    ctrl.reset()
    ctrl.reuse_active_set = False
    fresh.reuse_active_set = False
    _same_plans(ctrl, fresh, u2, y2)
    assert screened[0]._full_update is None  # applied by the full solve
