"""``export_c`` of the general problem's terms (issue 21): the C step's parameters grow by the
per-call bounds and the user terms' parameters, its checks follow the terms, and its plans
equal ``DeePC.solve``'s on real data windows, each term alone and in combination.

The exported step is compared with ``DeePC.solve`` (the library's own backends, polish and
checks: an independent solve of the same problem) and ``<name>_cost`` (the C certificate's
``J(g)``) with :class:`~deepc_casadi.problem.DeePCCost`. One build per case, shared by the
module's tests; the per-term builds are marked slow (about 5 s each).
"""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.export import _cost_function
from deepc_casadi.problem import DeePCCost

GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None or shutil.which("make") is None, reason="no gcc/make")
N, T_INI, U_BOUND = 12, 2, 0.5
#: the plan tolerance of the comparison (the C plans were 2e-10 from DeePC.solve at worst)
PLAN_ATOL = 1e-8


def _cap(uu, yy, g, p):
    return [uu[:, 0] - p["cap"]]


def _near(uu, yy, g, p):
    return 5.0 * ca.dot(uu[0, :].T - p["u0"], uu[0, :].T - p["u0"])


EXTRA = {"extra_constraints": _cap, "params": {"u0": np.zeros(2), "cap": 0.3}}
ALL_L1 = {
    "lambda_y": None,
    "lambda_u": 1e2,
    "R_delta": 0.5,
    "du_min": -0.2,
    "du_max": 0.2,
    "terminal_steps": 1,
    "y_bounds": "soft",
    "y_min": -2.0,
    "y_max": 2.0,
    **EXTRA,
}
ALL_L2 = {
    "R_delta": 1.0,
    "du_min": -0.2,
    "du_max": 0.2,
    "y_bounds": "soft",
    "y_min": -1.5,
    "y_max": 1.5,
    "lambda_u": 1e3,
    "lambda_proj": 10.0,
    "per_call_bounds": True,
    "extra_cost": _near,
    **EXTRA,
}
#: (id, solver, reg_g, terms, slow)
CASES = [
    ("l1-all", "daqp", "l1", ALL_L1, False),
    ("l2-all", "daqp", "l2", ALL_L2, False),
    ("l1-R_delta", "daqp", "l1", {"R_delta": 1.0}, True),
    ("l1-du", "daqp", "l1", {"du_min": -0.1, "du_max": 0.1}, True),
    ("l1-soft", "daqp", "l1", {"y_bounds": "soft", "y_min": -1.0, "y_max": 1.0}, True),
    ("l1-lambda_u", "daqp", "l1", {"lambda_u": 1e3, "reg_u": "l2"}, True),
    ("l1-hard", "daqp", "l1", {"lambda_y": None}, True),
    ("l1-terminal", "daqp", "l1", {"terminal_steps": 2}, True),
    ("l1-per_call", "daqp", "l1", {"per_call_bounds": True}, True),
    ("l1-extra", "daqp", "l1", EXTRA, True),
    ("l1-proj", "daqp", "l1", {"lambda_proj": 1.0}, True),
    ("l2-hard-osqp", "osqp", "l2", {"lambda_y": None, "terminal_steps": 2}, True),
    ("l2-per_call-qrqp", "qrqp", "l2", {"reg_y": "l2", "per_call_bounds": True}, True),
]
#: (window start, y_ref, λ_g or None, params of the user terms); 233 with λ_g = 1e-3 and a far
#: reference is the window on which DAQP's proximal iterations report infeasibility
WINDOWS = [
    (50, [1.0, 0.5], None, {"u0": [0.1, -0.1], "cap": 0.2}),
    (233, [3.0, -2.0], 1e-3, {"u0": [0.0, 0.0], "cap": 0.3}),
    (410, [-0.2, 0.4], 10.0, {"u0": [0.2, 0.2], "cap": 0.05}),
    (120, [0.3, 0.1], 0.3, {"u0": [0.0, 0.1], "cap": 0.4}),
]


def _parse(text: str) -> dict[str, np.ndarray]:
    return {ln.split()[0]: np.array(ln.split()[1:], float) for ln in text.splitlines() if ln}


def _run(d, params) -> dict[str, np.ndarray]:
    run = subprocess.run(
        ["./prog", *map(repr, np.asarray(params, float).tolist())],
        cwd=d,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return _parse(run.stdout)


def _per_call(ctrl: DeePC, k: int) -> dict:
    """This call's bounds: time-varying upper input bounds (the controller has rows for
    them), and output bounds where every side has rows."""
    hi = np.full((N, 2), U_BOUND)
    hi[: 3 + k % 4, 1] = 0.05 * (1 + k % 3)  # tight first steps on input 2
    if not ctrl.spec.per_call_bounds:
        return {"u_max": hi}
    return {"u_max": hi, "y_min": np.full((N, 2), -3.0)}


def _solve_pair(ctrl: DeePC, d, window) -> tuple:
    k, y_ref, lam, prm = window
    u, y = ctrl._u_data, ctrl._y_data
    ini = (u[k : k + T_INI], y[k : k + T_INI])
    kw = _per_call(ctrl, k)
    if ctrl.spec.n_extra:
        kw["params"] = prm
    sol = ctrl.solve(*ini, y_ref, lambda_g=lam, **kw)
    params = ctrl.qp_data(*ini, y_ref, lambda_g=lam, **kw)["params"]
    return sol, params, _run(d, params)


def _build(case, paper_data, tmp_path_factory):
    name, solver, reg_g, terms, _ = case
    _, u, y = paper_data
    kw = {"u_min": -U_BOUND, "u_max": U_BOUND, **terms}
    # the reference is DeePC.solve with the library's DAQP backend and polish: proxqp's answers
    # are certified to the gap tolerance only (a plan 1.5e-7 from the exact one, gap 6e-8)
    ctrl = DeePC(u, y, T_ini=T_INI, horizon=N, reg_g=reg_g, codegen=False, solver="daqp", **kw)
    ctrl._u_data, ctrl._y_data = u, y
    d = tmp_path_factory.mktemp(f"gen_{name}")
    files = ctrl.export_c(d, solver=solver)
    if GCC is not None and shutil.which("make"):
        # -O1: the test runs a few calls, the build dominates
        cflags = "CFLAGS=-std=c99 -Wall -Werror -O1"
        proc = subprocess.run(["make", cflags], cwd=d, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-3000:]
    return ctrl, d, files


@pytest.fixture(
    scope="module",
    params=[pytest.param(c, marks=[pytest.mark.slow] if c[4] else []) for c in CASES],
    ids=[c[0] for c in CASES],
)
def built(request, paper_data, tmp_path_factory):
    return (request.param, *_build(request.param, paper_data, tmp_path_factory))


@needs_gcc
def test_general_terms_step_equals_solve(built):
    """Status 0 on every window DeePC.solve certifies, and the same plan to 1e-8."""
    case, ctrl, d, _ = built
    assert ctrl.spec.general_terms()
    for window in WINDOWS:
        sol, params, out = _solve_pair(ctrl, d, window)
        assert sol.status == "solved", (case[0], window[0], sol.status)
        assert int(out["status"][0]) == 0, (case[0], window[0], out)
        plan = out["u_plan"].reshape(N, 2)
        np.testing.assert_allclose(plan, sol.u, rtol=0, atol=PLAN_ATOL, err_msg=str(window[0]))
        assert np.all(out["residuals"] <= 1e-6)
        sl = ctrl.spec.param_slices()
        if "u_hi" in sl:  # the plan meets this call's bounds (time-varying where given)
            hi = params[sl["u_hi"]].reshape(N, 2)
            assert np.all(plan <= hi + 1e-6 * (1 + np.abs(hi)))


@needs_gcc
def test_general_step_checks_its_parameters(built):
    """Status 1, before the solver, for each parameter a call may not set."""
    case, ctrl, d, _ = built
    spec = ctrl.spec
    sl = spec.param_slices()
    _, params, out = _solve_pair(ctrl, d, WINDOWS[0])
    assert int(out["status"][0]) == 0
    bad = []
    p = params.copy()
    p[sl["y_ini"].start] = np.nan
    bad.append(p)
    if spec.hard_window:  # λ_y is not read: any finite value, 0 included
        p = params.copy()
        p[sl["lambda_y"]] = 0.0
        assert int(_run(d, p)["status"][0]) == 0
    else:
        p = params.copy()
        p[sl["lambda_y"]] = 0.0
        bad.append(p)
    p = params.copy()
    p[sl["u_hi"].start] = np.nan
    bad.append(p)
    p = params.copy()  # a lower bound above its upper one
    p[sl["u_lo"].start] = p[sl["u_hi"].start] + 1.0
    bad.append(p)
    y_hi = params[sl["y_hi"]]
    p = params.copy()
    if spec.per_call_bounds:  # every side has rows: +inf is "no bound", -inf an empty set
        p[sl["y_hi"].start] = -np.inf
    elif np.isinf(y_hi).all():  # a side without rows keeps its default +inf
        p[sl["y_hi"].start] = 1.0
    else:  # a side with rows needs a finite bound
        p[sl["y_hi"].start] = np.inf
    bad.append(p)
    if "extra" in sl:
        p = params.copy()
        p[sl["extra"].start] = np.inf
        bad.append(p)
    for p in bad:
        assert int(_run(d, p)["status"][0]) == 1


@needs_gcc
def test_general_export_readme_lists_the_parameters_and_terms(built):
    case, ctrl, d, files = built
    readme = (d / "README.md").read_text()
    for block in ctrl.spec.param_slices():
        assert f"| `{block}` |" in readme
    for term in ctrl.spec.general_terms():
        assert f"| `{term}` |" in readme
    header = (d / files["deepc.h"].name).read_text()
    assert f"#define DEEPC_N_PARAMS {ctrl.spec.n_params}" in header
    if ctrl.spec.bound_params:
        assert f"#define DEEPC_PAR_U_LO {ctrl.spec.param_slices()['u_lo'].start}" in header


@pytest.mark.parametrize(
    "terms",
    [
        {},
        {"R_delta": 0.7},
        {"lambda_y": None},
        {"lambda_u": 3.0, "reg_u": "l1"},
        {"lambda_u": 3.0, "reg_u": "l2", "reg_y": "l2"},
        {"y_bounds": "soft", "y_min": -0.05, "y_max": 0.05, "lambda_s": 7.0},
        {"per_call_bounds": True, "y_bounds": "soft", "y_min": -0.05},
        {"extra_constraints": _cap, "params": {"u0": np.zeros(2), "cap": 0.3}},
    ],
)
def test_certificate_cost_equals_the_python_cost(paper_data, terms):
    """The generated ``J(g)`` of the C certificate equals DeePCCost at random points (the
    soft bounds active in some entries, per-call bounds ±inf in others)."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=T_INI, horizon=N, reg_g="l1", codegen=False, **terms)
    spec = ctrl.spec
    fn = _cost_function(ctrl, "c")
    cost, sl = DeePCCost(spec), spec.param_slices()
    M = np.vstack([spec.Up, spec.Yp, spec.Uf, spec.Yf])
    rng = np.random.default_rng(5)
    for _ in range(3):
        g = rng.normal(scale=0.05, size=spec.Nc)
        prm = ctrl.qp_data(u[60:62], y[60:62], rng.normal(size=2), lambda_g=0.3)["params"]
        if "y_hi" in sl:
            prm[sl["y_hi"]] = np.where(rng.random(N * 2) < 0.3, np.inf, 0.02)
        Mg = M @ g
        sigma = Mg[2 * T_INI : 4 * T_INI] - prm[sl["y_ini"]]
        want = cost(Mg, g, sigma, prm, sl)
        got = float(fn(prm, Mg, g))
        assert got == pytest.approx(want, rel=1e-12, abs=1e-14)


def test_export_refusals_of_the_general_terms(paper_data, tmp_path):
    """What a solver cannot do is refused before writing, naming the solver and the term."""
    _, u, y = paper_data
    cost = DeePC(u, y, T_ini=T_INI, horizon=N, reg_g="l1", extra_cost=_near, **EXTRA,
                 codegen=False)  # fmt: skip
    with pytest.raises(ValueError, match=r"solver='daqp'.*extra_cost"):
        cost.export_c(tmp_path / "x", solver="daqp")
    with pytest.raises(ValueError, match=r"solver='osqp'.*reg_g='l1'"):
        cost.export_c(tmp_path / "x", solver="osqp")
    full = DeePC(u, y, T_ini=T_INI, horizon=N, reg_g="l1", lambda_proj=1.0, codegen=False)
    with pytest.raises(ValueError, match=r"solver='qrqp'.*reg_g='l1'"):
        full.export_c(tmp_path / "x", solver="qrqp")
    kw = {"T_ini": T_INI, "horizon": N, "reg_g": "l2", "reg_y": "l2", "codegen": False}
    soft = DeePC(u, y, y_bounds="soft", y_max=1.0, **kw)
    with pytest.raises(ValueError, match=r"qrqp.*y_bounds='soft'"):
        soft.export_c(tmp_path / "x", solver="qrqp")
    slack = DeePC(u, y, lambda_u=1.0, **kw)
    with pytest.raises(ValueError, match=r"qrqp.*lambda_u with reg_u='l1'"):
        slack.export_c(tmp_path / "x", solver="qrqp")
    assert not (tmp_path / "x").exists()
    # the QP data export (no solver to refuse), parameters and terms stated in its README
    files = full.export_c(tmp_path / "data")
    readme = files["README.md"].read_text()
    assert "deepc_qp_data.c" in files and "| `lambda_proj` |" in readme
    for block in full.spec.param_slices():
        assert f"| `{block}` |" in readme
    assert f"#define DEEPC_QP_N_PARAMS {full.spec.n_params}" in (
        files["deepc_qp_structure.h"].read_text()
    )


@pytest.mark.slow
@needs_gcc
@pytest.mark.parametrize(
    ("case_id", "define"),
    [("l1-all", "-DDEEPC_POLISH_REG=0"), ("l1-per_call", "-DDEEPC_PIN=0")],
)
def test_the_daqp_steps_remedies_are_needed(paper_data, tmp_path_factory, case_id, define):
    """Without the regularized polish (its singular KKT system of a hard past window with
    terminal steps) or the decoupled pinned multipliers (per-call bounds absent), the step
    does not certify the false-infeasibility window that it certifies with them."""
    case = next(c for c in CASES if c[0] == case_id)
    ctrl, d, _ = _build(case, paper_data, tmp_path_factory)
    _, params, out = _solve_pair(ctrl, d, WINDOWS[1])
    assert int(out["status"][0]) == 0
    makefile = (d / "Makefile").read_text()
    srcs = makefile.split("$(CPPFLAGS) ")[1].split(" $(LDLIBS)")[0].split()
    cmd = [GCC, "-std=c99", "-O1", define, "-Isolver/include", *srcs]
    cmd += ["solver/lib/libdaqpstat.a", "-lm", "-o", "prog_without"]
    proc = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    run = subprocess.run(
        ["./prog_without", *map(repr, params.tolist())], cwd=d, capture_output=True, text=True
    )
    assert int(_parse(run.stdout)["status"][0]) != 0
