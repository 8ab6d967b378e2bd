"""``DeePC.export_c``: the exported C compiles standalone and reproduces the Python QP data."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from deepc_casadi import DeePC

GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc not found")

CASES = [
    # reg_g, reg_y, bounds: infinite row bounds appear in cases 1, 3, 4 and 6
    ("l1", "l1", True),
    ("l1", "l1", False),
    ("l2", "l1", True),
    ("l2", "l1", False),
    ("l2", "l2", False),  # no inequality rows at all (empty C, l, u)
    # the ℓ1 dual with an ℓ2 slack: P's varying entries (1/(2λ_y)) are inf at p = 0
    ("l1", "l2", True),
    # data above the size limit, exported as d0 + J p with a constant sparse Jacobian
    ("projection", "l2", True),
    ("l1", "l2", False),
]


def _parse(text: str) -> dict[str, np.ndarray]:
    out = {}
    for line in text.strip().splitlines():
        label, *vals = line.split()
        out[label] = np.array([float(v) for v in vals])  # float() reads "inf", "-inf"
    return out


def _csc(out: dict, M: str, shape: tuple[int, int], data: np.ndarray) -> sp.csc_matrix:
    return sp.csc_matrix(
        (data, out[f"{M}_rowind"].astype(int), out[f"{M}_colptr"].astype(int)), shape=shape
    )


def _close(a: np.ndarray, b: np.ndarray, what: str) -> None:
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    assert a.shape == b.shape, what
    inf_a, inf_b = np.isinf(a), np.isinf(b)
    np.testing.assert_array_equal(inf_a, inf_b, err_msg=what)
    np.testing.assert_array_equal(a[inf_a], b[inf_b], err_msg=what)  # same signs
    fa, fb = a[~inf_a], b[~inf_b]
    scale = max(1.0, float(np.abs(fb).max(initial=0.0)))
    np.testing.assert_allclose(fa, fb, rtol=1e-9, atol=1e-9 * scale, err_msg=what)


@pytest.mark.slow
@needs_gcc
@pytest.mark.parametrize(("reg_g", "reg_y", "bounded"), CASES)
def test_exported_c_matches_python(paper_data, tmp_path, reg_g, reg_y, bounded):
    _, u, y = paper_data
    bnd = {"u_min": -0.5, "u_max": 0.5, "y_max": 2.0} if bounded else {}
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg_g, reg_y=reg_y, **bnd)
    name = f"dq_{reg_g}_{reg_y}"
    files = ctrl.export_c(tmp_path, name=name)
    expected = {f"{name}_data.c", f"{name}_data.h", f"{name}_structure.h", "main.c"}
    assert expected | {"Makefile", "README.md"} == set(files)
    assert all(p.parent == tmp_path and p.stat().st_size > 0 for p in files.values())
    cmd = [GCC, "-std=c99", "-Wall", "-Werror", "-O2", "main.c", f"{name}_data.c", "-lm"]
    proc = subprocess.run([*cmd, "-o", "prog"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]

    form, Ti = ctrl.form, ctrl.T_ini
    n = form.n
    rng = np.random.default_rng(7)
    for k, (lam_g, lam_y) in zip(
        (50, 233, 410), ((0.03, 1e4), (1.7, 3e2), (1e-3, 5.0)), strict=True
    ):
        y_ref = y[k + Ti : k + Ti + ctrl.horizon] + rng.normal(scale=0.1, size=(12, ctrl.p))
        u_ref = rng.normal(scale=0.1, size=(12, ctrl.m))
        ref = ctrl.qp_data(u[k : k + Ti], y[k : k + Ti], y_ref, u_ref, lam_g, lam_y)
        params = ref["params"]
        stdin = " ".join(repr(float(v)) for v in params)
        run = subprocess.run(
            ["./prog"], cwd=tmp_path, input=stdin, capture_output=True, text=True, timeout=30
        )
        assert run.returncode == 0, run.stderr
        out = _parse(run.stdout)
        assert out["sizes"].astype(int).tolist() == [
            n,
            form.n_eq,
            form.n_in,
            params.size,
            form.P.nnz,
        ]
        P = _csc(out, "P", (n, n), out["P_data"])
        A = _csc(out, "A", (form.n_eq, n), out["A_data"])
        C = _csc(out, "C", (form.n_in, n), out["C_data"])
        _close(P.toarray(), ref["P"].toarray(), "P")
        _close(A.toarray(), ref["A"].toarray(), "A")
        _close(C.toarray(), ref["C"].toarray(), "C")
        for v in ("q", "b", "l", "u"):
            _close(out[v], ref[v], v)
        # the infinite bounds really went through C (+inf: μ >= 0 or s >= 0; -inf: y_min)
        if (bounded and reg_g == "l1") or (reg_g != "l1" and reg_y == "l1"):
            assert np.isposinf(out["u"]).any()
        if bounded and reg_g != "l1":
            assert np.isneginf(out["l"]).any()

        # the planned-input helper: x = ones of the form's input size
        spec = ctrl.spec
        if form.kind == "reduced":
            plan = spec.Uf @ form.extra["V"] @ np.ones(form.z_slices["beta"].stop)
        else:
            plan = spec.Uf @ (-np.ones(spec.Nc))
        _close(out["plan_of_ones"], plan, "plan")


@needs_gcc
def test_makefile_and_timing_mode(paper_data, tmp_path):
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2")
    ctrl.export_c(tmp_path / "new" / "dir")  # created, default name
    d = tmp_path / "new" / "dir"
    if shutil.which("make"):
        proc = subprocess.run(["make"], cwd=d, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
    else:
        cmd = [GCC, "-std=c99", "-Wall", "-Werror", "-O2", "main.c", "deepc_qp_data.c", "-lm"]
        subprocess.run([*cmd, "-o", "prog"], cwd=d, check=True)
    params = ctrl.qp_data(u[:2], y[:2], [1.0, 0.0])["params"]
    run = subprocess.run(
        ["./prog", "-t", "1000", *map(repr, params.tolist())],
        cwd=d,
        capture_output=True,
        text=True,
        check=True,
    )
    t = _parse(run.stdout)["seconds_per_call"][0]
    assert 0 <= t < 1e-2
    readme = (d / "README.md").read_text()
    assert "vec(u_ini); vec(y_ini); vec(y_ref); vec(u_ref)" in readme
    assert "deepc_qp_fill" in readme


@pytest.mark.slow
@needs_gcc
@pytest.mark.parametrize("name", ["P", "u"])
def test_names_that_prefix_generated_locals_still_build(paper_data, tmp_path, name):
    """``<name>_data`` and ``<name>_plan`` are functions of the export: with ``name="P"``
    or ``"u"`` they used to be shadowed by the locals ``P_data`` and ``u_plan`` of the
    generated code, which then did not compile."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", u_max=1.0)
    ctrl.export_c(tmp_path, name=name)
    cmd = [GCC, "-std=c99", "-Wall", "-Werror", "-O2", "main.c", f"{name}_data.c", "-lm"]
    proc = subprocess.run([*cmd, "-o", "prog"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ref = ctrl.qp_data(u[:2], y[:2], [1.0, 0.0])
    run = subprocess.run(
        ["./prog", *map(repr, ref["params"].tolist())],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
    )
    _close(_parse(run.stdout)["q"], ref["q"], "q")


def test_export_argument_errors(paper_data, tmp_path):
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", codegen=False)
    for bad in ("1abc", "a-b", "int", "main", "", "casadi_x"):
        with pytest.raises(ValueError, match="name"):
            ctrl.export_c(tmp_path, name=bad)
    with pytest.raises(ValueError, match="solver must be None or one of"):
        ctrl.export_c(tmp_path, solver="proxqp")
    with pytest.raises(ValueError, match="solver_options needs a solver"):
        ctrl.export_c(tmp_path, solver_options={"osqp": {}})
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(NotADirectoryError):
        ctrl.export_c(f)
    assert list(tmp_path.iterdir()) == [f]  # nothing written on failure


def _bounds_table(readme: str) -> dict[str, tuple[float, float]]:
    """The README's bounds table, channel -> (lower, upper)."""
    body = readme.split("| channel | lower | upper |\n|---|---|---|\n")[1].split("\n\n")[0]
    out = {}
    for line in body.splitlines():
        ch, lo, hi = (c.strip() for c in line.strip("|").split("|"))
        out[ch.strip("`")] = (float(lo), float(hi))
    return out


@pytest.mark.parametrize(
    "reg_g, reg_y, solver",
    [("l2", "l2", "daqp"), ("l1", "l1", None), ("projection", "l1", None)],
)
def test_readme_states_the_exported_problem(paper_data, tmp_path, reg_g, reg_y, solver):
    """The README listed the input bounds only: not the output bounds (hard constraints of
    the exported QP), nor Q, R, λ_g, λ_y. A reader of the folder alone can now tell which
    problem the C solves."""
    _, u, y = paper_data
    Q = np.array([[100.0, 0.5], [0.5, 3.0]])
    ctrl = DeePC(
        u, y, T_ini=3, horizon=7, reg_g=reg_g, reg_y=reg_y, lambda_g=0.07, lambda_y=250.0,
        u_min=[-0.5, -0.25], u_max=[0.5, np.inf], y_min=[-0.02, -np.inf],
        y_max=[0.03, np.inf], Q=Q, R=[1.0, 7.0], codegen=False,
    )  # fmt: skip
    ctrl.export_c(tmp_path, solver=solver)
    readme = (tmp_path / "README.md").read_text()
    section = readme.split("## The control problem")[1].split("\n## ")[0]
    # the bounds as passed above: u2 has only a lower one, y2 none (so it is not listed)
    assert _bounds_table(section) == {
        "u1": (-0.5, 0.5),
        "u2": (-0.25, np.inf),
        "y1": (-0.02, 0.03),
    }
    assert "Input and output bounds are hard constraints" in section
    assert "| output weight Q (every step) | [100.0, 0.5; 0.5, 3.0] |" in section
    assert "| input weight R (every step) | diag(1.0, 7.0) |" in section
    assert "| past window T_ini | 3 |" in section and "| horizon N | 7 |" in section
    assert "| λ_g, λ_y of the exported controller | 0.07, 250.0 (" in section
    reg_text = {"l1": "‖g‖₁", "l2": "‖g‖₂²", "projection": "‖(I − Π) g‖₂²"}[reg_g]
    assert f"λ_g {reg_text} + λ_y {'‖σ_y‖₁' if reg_y == 'l1' else '‖σ_y‖₂²'}" in section
    if solver is not None:
        assert "DEEPC_ESOLVER" in section


def test_readme_without_bounds_says_so(paper_data, tmp_path):
    _, u, y = paper_data
    DeePC(u, y, T_ini=2, horizon=5, reg_g="l2", codegen=False).export_c(tmp_path)
    readme = (tmp_path / "README.md").read_text()
    assert "There are no input or output bounds." in readme
    assert "| channel | lower | upper |" not in readme


# ------------------------------------------------------------------ exported controllers

STATUS_OK, STATUS_EPARAM, STATUS_ESOLVER = 0, 1, 2
STATUS_EBOUNDS, STATUS_EKKT, STATUS_EGAP = 4, 5, 6
U_BOUND = 0.5

# (solver, reg_g, reg_y): one build each, every one with input bounds |u| <= 0.5, which are
# active in some of the windows below and inactive in others
SOLVER_CASES = [
    ("daqp", "l2", "l1"),
    ("daqp", "l1", "l1"),  # the ℓ1 dual
    ("osqp", "l2", "l1"),
    ("qrqp", "l2", "l2"),
]
# (window start, y_ref, λ_g or None for the controller's, u_ref scale)
WINDOWS = [
    (50, [1.0, 0.5], None, 0.0),
    (233, [3.0, -2.0], 1e-3, 0.0),
    (410, [-0.2, 0.4], 10.0, 0.05),
    (120, [0.3, 0.1], 0.3, 0.0),
]


def _build_cmd(d, *defines, out="prog"):
    """The Makefile's compile command (for builds with extra -D flags, or without make)."""
    makefile = (d / "Makefile").read_text()

    def var(key):
        return makefile.split(f"{key} = ")[1].split("\n")[0].split()

    cflags = makefile.split("CFLAGS ?= ")[1].split("\n")[0].split()
    srcs = makefile.split("$(CPPFLAGS) ")[1].split(" $(LDLIBS)")[0].split()
    return [GCC, *cflags, *defines, *var("CPPFLAGS"), *srcs, *var("LDLIBS"), "-o", out]


def _run(d, params, *extra, timeout=120, prog="./prog"):
    run = subprocess.run(
        [prog, *extra, *map(repr, np.asarray(params, float).tolist())],
        cwd=d,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    out = _parse(run.stdout)
    return run.returncode, int(out["status"][0]), out


@pytest.fixture(scope="module", params=SOLVER_CASES, ids=lambda c: "-".join(c))
def exported(request, paper_data, tmp_path_factory):
    solver, reg_g, reg_y = request.param
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg_g, reg_y=reg_y, u_min=-U_BOUND, u_max=U_BOUND)
    d = tmp_path_factory.mktemp(f"ctl_{solver}_{reg_g}_{reg_y}")
    files = ctrl.export_c(d, solver=solver)
    if GCC is not None:
        if shutil.which("make"):
            proc = subprocess.run(["make"], cwd=d, capture_output=True, text=True)
        else:
            proc = subprocess.run(_build_cmd(d), cwd=d, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-3000:]
    return solver, ctrl, d, files, u, y


@pytest.mark.slow
@needs_gcc
def test_controller_matches_python(exported):
    """The C step's u_plan equals DeePC.solve's plan to 1e-6 whenever it reports success."""
    solver, ctrl, d, _, u, y = exported
    rng = np.random.default_rng(3)
    n_ok, active, statuses = 0, [], []
    for k, y_ref, lam, u_ref_scale in WINDOWS:
        u_ref = rng.normal(scale=u_ref_scale, size=(12, 2)) if u_ref_scale else None
        ini = (u[k : k + 2], y[k : k + 2])
        sol = ctrl.solve(*ini, y_ref, u_ref=u_ref, lambda_g=lam)
        params = ctrl.qp_data(*ini, y_ref, u_ref=u_ref, lambda_g=lam)["params"]
        rc, status, out = _run(d, params)
        assert status in range(7), out
        assert rc == (0 if status == STATUS_OK else 3)
        statuses.append(status)
        if status != STATUS_OK:
            continue  # a reported failure is allowed; a wrong plan reported as success is not
        n_ok += 1
        assert sol.status == "solved"
        plan = out["u_plan"].reshape(12, 2)
        np.testing.assert_allclose(plan, sol.u, rtol=0, atol=1e-6, err_msg=f"window {k}")
        assert np.all(np.abs(plan) <= U_BOUND * (1 + 1e-6) + 1e-6)
        assert np.all(out["residuals"] <= 1e-6)
        active.append(bool(np.any(np.isclose(np.abs(sol.u), U_BOUND, atol=1e-9))))
    assert n_ok == len(WINDOWS)
    assert any(active) and not all(active)  # bounds active in some windows only


@pytest.mark.slow
@needs_gcc
def test_controller_status_checks(exported):
    """Bad parameters give EPARAM; with a zero tolerance the bound/KKT checks fire."""
    solver, ctrl, d, _, u, y = exported
    params = ctrl.qp_data(u[50:52], y[50:52], [1.0, 0.5])["params"]
    sl = ctrl.spec.param_slices()
    for bad_index, bad_value in ((sl["lambda_g"].start, -1.0), (0, float("nan"))):
        bad = params.copy()
        bad[bad_index] = bad_value
        rc, status, out = _run(d, bad)
        assert (rc, status) == (3, STATUS_EPARAM)
        assert np.all(np.isnan(out["residuals"]))  # the solver was not reached
    if (solver, ctrl.reg_g) != ("daqp", "l2"):
        return  # one recompilation suffices to show that the checks are live
    proc = subprocess.run(
        _build_cmd(d, "-DDEEPC_TOL=0", out="prog_tol0"), cwd=d, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rc, status, out = _run(d, params, prog="./prog_tol0")
    # residuals of a floating-point solve are tiny but not all exactly zero
    assert rc == 3 and status in (STATUS_EBOUNDS, STATUS_EKKT), out
    assert np.any(out["residuals"] > 0)
    _, status, out_ok = _run(d, params)
    assert status == STATUS_OK
    # the rejected plan; DAQP's step tried again (each fallback proximal weight), so its last
    # try's
    from deepc_casadi.export import DAQP_FALLBACK_EPS_PROX

    assert out["attempts"][0] == 1 + len(DAQP_FALLBACK_EPS_PROX)
    np.testing.assert_allclose(out["u_plan"], out_ok["u_plan"], atol=1e-5)


@needs_gcc
def test_controller_export_files(exported):
    solver, ctrl, d, files, u, y = exported
    generated = ["deepc_solver.c", "deepc_solver.h"]
    if solver == "daqp":
        generated = ["deepc_data.c", "deepc_data.h", "deepc_structure.h"]
    assert {"deepc.c", "deepc.h", "main.c", *generated} <= set(files)
    assert {"Makefile", "README.md"} <= set(files)
    header = (d / "deepc.h").read_text()
    assert "int deepc_step(const double* params, double* u_plan);" in header
    makefile = (d / "Makefile").read_text()
    assert "-std=c99 -Wall -Werror" in makefile
    assert "casadi" not in makefile  # builds from the directory alone
    readme = (d / "README.md").read_text()
    assert "deepc_step" in readme and "DEEPC_EKKT" in readme
    if solver == "qrqp":
        assert not (d / "solver").exists()
    else:
        lib = {"daqp": "libdaqpstat.a", "osqp": "libosqpstatic.a"}[solver]
        assert (d / "solver" / "lib" / lib).stat().st_size > 10_000
        assert f"solver/lib/{lib}" in makefile and lib in readme
        assert any(f.startswith("solver/LICENSE-") for f in files)
    # -t K mode: the timing line is printed
    params = ctrl.qp_data(u[120:122], y[120:122], [0.3, 0.1], lambda_g=0.3)["params"]
    rc, status, out = _run(d, params, "-t", "3")
    assert out["seconds_per_call"][0] > 0


_DRIVER = r"""
#include <stdio.h>
#include "deepc.h"
static void show(const char* label, const double* v, int n) {
  int k;
  printf("%s", label);
  for (k = 0; k < n; ++k) printf(" %.17g", v[k]);
  printf("\n");
}
int main(void) {
  static double p[DEEPC_N_PARAMS], u[DEEPC_N_PLAN];
  int k, s;
  const char* labels[3] = {"cold", "warm", "reset"};
  for (k = 0; k < DEEPC_N_PARAMS; ++k)
    if (scanf("%lf", &p[k]) != 1) return 2;
  for (k = 0; k < 3; ++k) {
    if (k == 2) deepc_reset();
    s = deepc_step(p, u);
    printf("%s %d %d %d\n", labels[k], s, deepc_iterations(), deepc_attempts());
    show(k == 0 ? "plan_cold" : k == 1 ? "plan_warm" : "plan_reset", u, DEEPC_N_PLAN);
  }
  show("x", deepc_primal(), DEEPC_N_PRIMAL);
  show("lam", deepc_multipliers(), DEEPC_N_ROWS);
  show("residuals", deepc_residuals(), DEEPC_N_RESIDUALS);
  return 0;
}
"""


def _daqp_only(exported):
    if exported[0] != "daqp" or GCC is None:
        pytest.skip("the warm start is DAQP's")
    return exported


def test_daqp_step_warm_starts_and_resets(exported):
    """The second call on the same window starts from the first's active set (fewer DAQP
    iterations, same plan); after deepc_reset() the third repeats the first (cold) exactly.
    The residuals of the answer equal the README's formulas in numpy on the printed x, λ."""
    solver, ctrl, d, _, u, y = _daqp_only(exported)
    (d / "driver.c").write_text(_DRIVER)
    cmd = _build_cmd(d, out="driver")
    cmd[cmd.index("main.c")] = "driver.c"
    proc = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    ini, ref = (u[120:122], y[120:122]), [0.3, 0.1]
    data = ctrl.qp_data(*ini, ref, lambda_g=0.3)
    run = subprocess.run(
        ["./driver"],
        cwd=d,
        input=" ".join(map(repr, data["params"].tolist())),
        capture_output=True,
        text=True,
        check=True,
    )
    out = _parse(run.stdout)
    (s_cold, it_cold, _), (s_warm, it_warm, tries_warm), (s_reset, it_reset, _) = (
        out[k].astype(int) for k in ("cold", "warm", "reset")
    )
    assert (s_cold, s_warm, s_reset) == (STATUS_OK,) * 3
    assert it_warm < it_cold and tries_warm == 1
    assert it_reset == it_cold
    np.testing.assert_array_equal(out["plan_reset"], out["plan_cold"])
    np.testing.assert_allclose(out["plan_warm"], out["plan_cold"], atol=1e-9)
    sol = ctrl.solve(*ini, ref, lambda_g=0.3)
    np.testing.assert_allclose(out["plan_cold"].reshape(12, 2), sol.u, atol=1e-6)
    expected = _kkt_residuals_numpy(data, out["x"], out["lam"])
    np.testing.assert_allclose(out["residuals"], expected, rtol=1e-6, atol=1e-15)


@pytest.mark.slow
def test_daqp_false_infeasibility_is_retried(exported):
    """On the paper system DAQP's proximal iterations with the weight 1e-3 (the export's until
    2026-12-25; now a retry) report the feasible window λ_g = 1e-3, y_ref = [3, -2]
    infeasible: built without the fallback the step returns ESOLVER there; with it, the
    second try solves it and the plan is DeePC.solve's (to 1e-9 after the active-set polish,
    to 1e-6 only without it)."""
    solver, ctrl, d, _, u, y = _daqp_only(exported)
    if ctrl.reg_g != "l1":
        pytest.skip("the ℓ1 dual's window")
    d = d.parent / f"{d.name}_eps1e-3"
    ctrl.export_c(d, solver="daqp", solver_options={"daqp": {"eps_prox": 1e-3}})
    proc = subprocess.run(_build_cmd(d), cwd=d, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    ini, ref = (u[233:235], y[233:235]), [3.0, -2.0]
    params = ctrl.qp_data(*ini, ref, lambda_g=1e-3)["params"]
    proc = subprocess.run(
        _build_cmd(d, "-DDEEPC_FALLBACK=0", out="prog_nofb"), cwd=d, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rc, status, _ = _run(d, params, prog="./prog_nofb")
    assert (rc, status) == (3, STATUS_ESOLVER)
    rc, status, out = _run(d, params)
    assert (rc, status) == (0, STATUS_OK) and out["attempts"][0] == 2
    # the next call starts with the weight that solved this one: one try
    line = " ".join(map(repr, params.tolist()))
    run = subprocess.run(
        ["./prog", "-s"], cwd=d, input=f"{line}\n{line}\n", capture_output=True, text=True
    )
    steps = [_parse("status " + b) for b in run.stdout.split("status ")[1:]]
    assert [int(b["status"][0]) for b in steps] == [STATUS_OK] * 2
    assert [int(b["attempts"][0]) for b in steps] == [2, 1]
    sol = ctrl.solve(*ini, ref, lambda_g=1e-3)
    np.testing.assert_allclose(out["u_plan"].reshape(12, 2), sol.u, atol=1e-6)
    # the fallback's proximal answer is 8.5e-7 off; the active-set polish makes it exact
    assert out["polished"][0] == 1
    np.testing.assert_allclose(out["u_plan"].reshape(12, 2), sol.u, atol=1e-9)
    proc = subprocess.run(
        _build_cmd(d, "-DDEEPC_POLISH=0", out="prog_nopolish"),
        cwd=d,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rc, status, raw = _run(d, params, prog="./prog_nopolish")
    # unpolished, the answer is off by more than the certificate allows: EGAP, not success
    assert (rc, status) == (3, STATUS_EGAP) and raw["polished"][0] == 0
    assert abs(raw["gap"][0]) > 1e-6
    assert np.abs(raw["u_plan"].reshape(12, 2) - sol.u).max() > 1e-8


_GAP_DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "deepc.h"
static void show(const char* label, const double* v, int n) {
  int k;
  printf("%s", label);
  for (k = 0; k < n; ++k) printf(" %.17g", v[k]);
  printf("\n");
}
int main(int argc, char** argv) {
  static double p[DEEPC_N_PARAMS], u[DEEPC_N_PLAN];
  int k;
  for (k = 0; k < DEEPC_N_PARAMS && k + 1 < argc; ++k) p[k] = atof(argv[k + 1]);
  printf("status %d\n", deepc_step(p, u));
  printf("gap %.17g\n", deepc_gap());
  show("x", deepc_primal(), DEEPC_N_PRIMAL);
  show("lam", deepc_multipliers(), DEEPC_N_ROWS);
  return 0;
}
"""


@pytest.mark.slow
def test_daqp_l1_step_certifies_its_answer_like_python(exported):
    """The exported ℓ1 step's optimality certificate (J(g) minus the dual bound at ν scaled
    into the feasible set, relative to max(|J|, check_tol·cost_scale)) equals the same
    certificate computed here in numpy from the C answer (x, λ) and the reference's J(g); a
    window is status 0 only with the gap within TOL, and every window DeePC.solve certifies
    is status 0."""
    from reference import evaluate_deepc

    solver, ctrl, d, _, u, y = _daqp_only(exported)
    if ctrl.reg_g != "l1":
        pytest.skip("the certificate of the ℓ1 dual")
    checked = 0
    (d / "gap_driver.c").write_text(_GAP_DRIVER)
    cmd = _build_cmd(d, out="gap_driver")
    cmd[cmd.index("main.c")] = "gap_driver.c"
    proc = subprocess.run(cmd, cwd=d, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rng = np.random.default_rng(3)
    for k, y_ref, lam, u_ref_scale in WINDOWS:
        u_ref = rng.normal(scale=u_ref_scale, size=(12, 2)) if u_ref_scale else None
        ini = (u[k : k + 2], y[k : k + 2])
        sol = ctrl.solve(*ini, y_ref, u_ref=u_ref, lambda_g=lam)
        data = ctrl.qp_data(*ini, y_ref, u_ref=u_ref, lambda_g=lam)
        rc, status, out = _run(d, data["params"], prog="./gap_driver")
        x, w = out["x"], out["lam"]
        g = -w[: ctrl.spec.Nc]
        lam_g = ctrl.lambda_g if lam is None else lam
        J = evaluate_deepc(
            u, y, 2, 12, *ini, np.tile(y_ref, (12, 1)), g,
            Q=ctrl.spec.Q, R=ctrl.spec.R, lambda_g=lam_g,
            lambda_y=ctrl.lambda_y, reg_g="l1", reg_y=ctrl.reg_y,
            u_ref=np.zeros((12, 2)) if u_ref is None else u_ref,
        )["cost"]  # fmt: skip
        P, q, C = data["P"].toarray(), data["q"], data["C"].toarray()
        lo, hi = data["l"], data["u"]
        # ν into the dual's feasible set: single-variable rows clipped, then scaled
        xf = x.copy()
        single = np.flatnonzero((C != 0).sum(axis=1) == 1)
        for r in single:
            j = int(np.flatnonzero(C[r])[0])
            xf[j] = np.clip(C[r, j] * xf[j], lo[r], hi[r]) / C[r, j]
        Cx = C @ xf
        ratio = np.ones_like(Cx)
        ratio[Cx > hi] = hi[Cx > hi] / Cx[Cx > hi]
        ratio[Cx < lo] = lo[Cx < lo] / Cx[Cx < lo]
        s = max(ratio.min(), 0.0)
        floor = ctrl.check_tol * ctrl._checker.cost_scale
        gap = (J + 0.5 * s * s * xf @ P @ xf + s * q @ xf) / max(abs(J), floor)
        if status in (STATUS_OK, STATUS_EGAP):
            assert out["gap"][0] == pytest.approx(gap, rel=1e-6, abs=1e-10), k
            assert (status == STATUS_OK) == (abs(gap) <= 1e-6)
            checked += 1
        if sol.status == "solved":
            assert status == STATUS_OK, (k, status, out.get("gap"))
    assert checked == len(WINDOWS)


def test_daqp_step_sequence_mode(exported):
    """``./prog -s`` steps through consecutive windows with the state carried over: every
    step certified and equal to DeePC.solve's plan; warm steps need fewer iterations."""
    solver, ctrl, d, _, u, y = _daqp_only(exported)
    windows = [(60 + k, [0.5, 0.2] if k < 4 else [-0.3, 0.1]) for k in range(8)]
    params = [ctrl.qp_data(u[k : k + 2], y[k : k + 2], r)["params"] for k, r in windows]
    run = subprocess.run(
        ["./prog", "-s"],
        cwd=d,
        input="\n".join(" ".join(map(repr, p.tolist())) for p in params),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stdout[-2000:]
    blocks = run.stdout.split("status ")[1:]
    assert len(blocks) == len(windows)
    iters = []
    for (k, r), block in zip(windows, blocks, strict=True):
        out = _parse("status " + block)
        assert out["status"][0] == STATUS_OK and out["seconds"][0] >= 0
        sol = ctrl.solve(u[k : k + 2], y[k : k + 2], r)
        np.testing.assert_allclose(out["u_plan"].reshape(12, 2), sol.u, atol=1e-6)
        iters.append(out["iterations"][0])
    assert np.median(iters[1:]) < iters[0]


def test_solver_refusals(paper_data, tmp_path):
    _, u, y = paper_data
    l1 = DeePC(u, y, T_ini=2, horizon=12, reg_g="l1", codegen=False)
    l2_slack_l1 = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", reg_y="l1", codegen=False)
    with pytest.raises(ValueError, match="qrqp.*l1"):
        l1.export_c(tmp_path, solver="qrqp")
    with pytest.raises(ValueError, match="qrqp.*l1"):
        l2_slack_l1.export_c(tmp_path, solver="qrqp")
    with pytest.raises(ValueError, match="osqp.*reg_g='l1'"):
        l1.export_c(tmp_path, solver="osqp")
    assert list(tmp_path.iterdir()) == []  # refused before writing anything
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", codegen=False)
    with pytest.raises(ValueError, match="unknown DAQP settings.*eps_proxx"):
        ctrl.export_c(tmp_path / "d", solver="daqp", solver_options={"daqp": {"eps_proxx": 1}})
    with pytest.raises(ValueError, match="must be {'daqp'"):
        ctrl.export_c(tmp_path / "d", solver="daqp", solver_options={"print_time": False})
    assert list(tmp_path.iterdir()) == []


# mutation pass 3 (backends, simulate, to_function, export, fileio): each test kills a
# mutant that the suite let through
def _kkt_residuals_numpy(d: dict, x: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """The three scaled KKT residuals of the exported step, as its README states them,
    from the QP of ``DeePC.qp_data`` (CasADi's multipliers: Lagrangian f + λᵀKx)."""
    P, A, C = d["P"].toarray(), d["A"].toarray(), d["C"].toarray()
    q, b, lo, hi = d["q"], d["b"], d["l"], d["u"]
    K = np.vstack([A, C])
    Kx, n_eq = K @ x, A.shape[0]
    Ax, Cx, lc = Kx[:n_eq], Kx[n_eq:], lam[n_eq:]
    fl, fh = np.isfinite(lo), np.isfinite(hi)
    viol = np.concatenate([Ax - b, np.maximum(0, lo[fl] - Cx[fl]), np.maximum(0, Cx[fh] - hi[fh])])
    scale = 1 + max(np.abs(Kx).max(), np.abs(np.concatenate([b, lo[fl], hi[fh]])).max())
    Px, Kl = P @ x, K.T @ lam
    dual = np.abs(Px + q + Kl).max() / (
        1 + max(np.abs(Px).max(), np.abs(q).max(), np.abs(Kl).max())
    )
    comp = np.concatenate(
        [
            np.maximum(0, lc[fh]) * np.maximum(0, hi[fh] - Cx[fh]),
            np.maximum(0, -lc[fl]) * np.maximum(0, Cx[fl] - lo[fl]),
            np.maximum(0, lc[~fh]),
            np.maximum(0, -lc[~fl]),
        ]
    )
    return np.array(
        [
            np.abs(viol).max() / scale,
            dual,
            np.abs(comp).max(initial=0.0) / ((1 + np.abs(lc).max()) * scale),
        ]
    )


@pytest.mark.parametrize("reg_y", ["l2", "l1"])
def test_exported_kkt_residuals_follow_their_formulas(paper_data, reg_y):
    """Kills e05 (lower-bound violations left out of the primal residual) and guards the
    other residual terms: on an inexact solve (OSQP stopped after 30 iterations, so every
    term is nonzero) the step's residuals equal the README's formulas evaluated in numpy."""
    import casadi as ca

    from deepc_casadi.casadi_function import _merge, conic_qp
    from deepc_casadi.export import _export_options, _solver_function

    _, u, y = paper_data
    ctrl = DeePC(
        u, y, T_ini=2, horizon=12, reg_g="l2", reg_y=reg_y, u_min=-0.1, u_max=0.1, codegen=False
    )
    opts = {"osqp": {"max_iter": 30, "polishing": False}, "error_on_fail": False}
    step = _solver_function(ctrl, "osqp", "inexact", opts)
    par = ca.MX.sym("p", ctrl.spec.n_params)
    sol = conic_qp(ctrl, par, "osqp", _merge(_export_options(ctrl, "osqp"), opts), "raw")["sol"]
    raw = ca.Function("raw", [par], [sol["x"], sol["lam_a"]])
    for k, ref in ((50, [1.0, 0.5]), (233, [3.0, -2.0])):
        d = ctrl.qp_data(u[k : k + 2], y[k : k + 2], ref)
        x, lam = (np.asarray(o).ravel() for o in raw(d["params"]))
        expected = _kkt_residuals_numpy(d, x, lam)
        assert expected[0] > 1e-3  # the solve really is inexact
        got = np.asarray(step(d["params"])[1]).ravel()
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not found")
def test_exported_step_checks_each_channel_bound_and_the_kkt_tolerance(paper_data, tmp_path):
    """Kills e09 (every channel checked against channel 0's input bounds), e10 (the KKT
    residual check dropped) and e18 (an infinite parameter let through). Built with TOL = 0,
    a plan strictly inside its per-channel bounds (channel 0 bounded, channel 1 unbounded
    and beyond channel 0's bound) fails on the KKT check only; an inf y_ini is EPARAM."""
    from tests.test_export import STATUS_EKKT, STATUS_EPARAM, _build_cmd, _run

    _, u, y = paper_data
    ctrl = DeePC(
        u,
        y,
        T_ini=2,
        horizon=12,
        reg_g="l2",
        reg_y="l2",
        u_min=[-0.05, -np.inf],
        u_max=[0.05, np.inf],
    )
    ini, ref = (u[120:122], y[120:122]), [0.01, 0.0]
    sol = ctrl.solve(*ini, ref)
    assert sol.solved
    assert (
        np.abs(sol.u[:, 0]).max() < 0.05 - 1e-3 and np.abs(sol.u[:, 1]).max() > 0.1
    )  # beyond channel 0's bound
    ctrl.export_c(tmp_path, solver="daqp")
    proc = subprocess.run(
        _build_cmd(tmp_path, "-DDEEPC_TOL=0"), cwd=tmp_path, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    params = ctrl.qp_data(*ini, ref)["params"]
    rc, status, out = _run(tmp_path, params)
    assert (rc, status) == (3, STATUS_EKKT), out
    assert np.any(out["residuals"] > 0)
    np.testing.assert_allclose(out["u_plan"].reshape(12, 2), sol.u, atol=1e-6)
    bad = params.copy()
    bad[ctrl.spec.param_slices()["y_ini"].start] = np.inf
    rc, status, out = _run(tmp_path, bad)
    assert (rc, status) == (3, STATUS_EPARAM) and np.all(np.isnan(out["residuals"]))


def test_exported_step_default_tolerance_is_the_documented_one(paper_data, tmp_path):
    """Kills e12 (the C step's default TOL loosened): docs/export.md documents 1e-6, and the
    generated source must default to it (checked without a compiler)."""
    import re

    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=6, reg_g="l2", reg_y="l2", codegen=False)
    ctrl.export_c(tmp_path, solver="qrqp")
    src = (tmp_path / "deepc.c").read_text()
    (value,) = re.findall(r"#define DEEPC_TOL (\S+)", src)
    assert float(value) == 1e-6


def test_exported_residuals_flag_a_multiplier_against_an_absent_bound(paper_data):
    """Kills e15 (the complementarity residual blind to a multiplier pushing against a bound
    that is not there): at the solver's optimum with one multiplier of an absent bound
    given the wrong sign, the step's residuals equal the README's formulas in numpy, and
    the complementarity residual is that multiplier's size, where it was ~0 before."""
    import casadi as ca

    from deepc_casadi.casadi_function import _merge, conic_qp
    from deepc_casadi.export import _export_options, _kkt_residuals, _structural_infinities

    _, u, y = paper_data
    ctrl = DeePC(
        u,
        y,
        T_ini=2,
        horizon=12,
        reg_g="l2",
        reg_y="l1",
        u_min=[-0.1, -np.inf],
        u_max=[np.inf, 0.1],
        codegen=False,
    )  # channel 0 bounded below only, channel 1 above only
    inf_lo, inf_hi = _structural_infinities(ctrl)
    assert inf_lo.any() and inf_hi.any()  # rows with one side absent exist
    par = ca.MX.sym("p", ctrl.spec.n_params)
    qp = conic_qp(ctrl, par, "osqp", _merge(_export_options(ctrl, "osqp"), None), "raw")
    raw = ca.Function("raw", [par], [qp["sol"]["x"], qp["sol"]["lam_a"]])
    xs, ls = ca.MX.sym("x", qp["sol"]["x"].shape[0]), ca.MX.sym("lam", qp["sol"]["lam_a"].shape[0])
    res = ca.Function(
        "res", [par, xs, ls], [_kkt_residuals(qp, xs, ls, ctrl.form.n_eq, inf_lo, inf_hi)]
    )
    d = ctrl.qp_data(u[50:52], y[50:52], [1.0, 0.5])
    x, lam = (np.asarray(o).ravel() for o in raw(d["params"]))
    n_eq = ctrl.form.n_eq
    clean = np.asarray(res(d["params"], x, lam)).ravel()
    assert clean[2] < 1e-6  # the solver's own multipliers have the right signs
    for side, mask, wrong in (("upper", inf_hi, 0.5), ("lower", inf_lo, -0.5)):
        bad = lam.copy()
        bad[n_eq + np.flatnonzero(mask)[0]] = wrong
        got = np.asarray(res(d["params"], x, bad)).ravel()
        expected = _kkt_residuals_numpy(d, x, bad)
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15, err_msg=side)
        assert got[2] > 1e3 * max(clean[2], 1e-9), side  # the wrong sign is what shows


# ------------------------------------------------------------------ templates and packaging

REPO = Path(__file__).resolve().parents[1]

_WHEEL_SCRIPT = """
import json, subprocess, sys
from pathlib import Path
import numpy as np
import deepc_casadi
from deepc_casadi import DeePC
from plants import GaussianNoise, collect_data, paper_lti

u, y = collect_data(paper_lti(), T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", u_min=-0.5, u_max=0.5, codegen=False)
out = Path(sys.argv[1])
files = ctrl.export_c(out, solver="daqp")
subprocess.run(["make"], cwd=out, check=True, capture_output=True)
params = ctrl.qp_data(u[50:52], y[50:52], [1.0, 0.5])["params"]
run = subprocess.run(["./prog", *map(repr, params.tolist())], cwd=out, capture_output=True,
                     text=True)
lines = {ln.split()[0]: ln.split()[1:] for ln in run.stdout.splitlines()}
print(json.dumps({
    "module": deepc_casadi.__file__,
    "files": sorted(files),
    "status": int(lines["status"][0]),
    "plan": [float(v) for v in lines["u_plan"]],
    "solve": ctrl.solve(u[50:52], y[50:52], [1.0, 0.5]).u.ravel().tolist(),
}))
"""


@pytest.mark.slow
@pytest.mark.skipif(GCC is None or shutil.which("make") is None, reason="needs gcc and make")
def test_a_wheel_install_exports_a_controller(tmp_path):
    """The templates ship in the wheel: built from this tree, installed into a fresh venv
    (its dependencies seen through a .pth of this environment's site-packages, which does
    not carry this tree's editable install), ``export_c(solver="daqp")`` writes a folder
    whose ``make`` builds and whose step returns DeePC.solve's plan."""
    import json
    import sysconfig
    import venv

    # from a copy without build leftovers: an old egg-info's file list would add the
    # templates to the wheel even without the package-data of pyproject.toml
    src = tmp_path / "src"
    leftovers = shutil.ignore_patterns(
        "*.egg-info", ".git", "build", "dist", "__pycache__", ".pytest_cache"
    )
    shutil.copytree(REPO, src, ignore=leftovers)
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(src)],
        check=True,
        capture_output=True,
    )
    (wheel,) = wheels.glob("deepc_casadi-*.whl")
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)
    py = env_dir / "bin" / "python"
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
         "--no-index", str(wheel)],
        check=True,
        capture_output=True,
    )  # fmt: skip
    site = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # this environment's package folders (cmeel's proxsuite lives in a .pth-added one)
    here = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    here += [p for p in sys.path if p.startswith(sys.prefix) and "site-packages" in p]
    # not this tree's sources, but a venv inside the tree (CI's .venv-ci) is kept
    deps = [
        p
        for p in dict.fromkeys(here)
        if "site-packages" in Path(p).parts or not Path(p).resolve().is_relative_to(REPO)
    ]
    (Path(site) / "deps.pth").write_text("\n".join(deps) + "\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["DEEPC_CASADI_CACHE"] = str(tmp_path / "cache")
    work = tmp_path / "work"
    work.mkdir()
    run = subprocess.run(
        [py, "-c", _WHEEL_SCRIPT, str(work / "out")],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert Path(got["module"]).resolve().is_relative_to(env_dir.resolve())
    assert {"deepc.c", "deepc.h", "Makefile", "README.md", "main.c"} <= set(got["files"])
    assert got["status"] == STATUS_OK
    np.testing.assert_allclose(got["plan"], got["solve"], rtol=0, atol=1e-6)


def test_export_sources_hold_no_c_or_markdown_text():
    """The C, Makefile and README text lives in templates/export: no string literal of the
    export module spans more than one line, except docstrings and the joiners of lines."""
    import ast

    import deepc_casadi.export as export

    tree = ast.parse(Path(export.__file__).read_text())
    docstrings = {
        id(n.body[0].value)
        for n in ast.walk(tree)
        if isinstance(n, (ast.Module, ast.FunctionDef))
        and n.body
        and isinstance(n.body[0], ast.Expr)
        and isinstance(n.body[0].value, ast.Constant)
    }
    long = [
        (n.lineno, n.value[:40])
        for n in ast.walk(tree)
        if isinstance(n, ast.Constant)
        and isinstance(n.value, str)
        and id(n) not in docstrings
        and len(n.value.strip("\n{};* /").splitlines()) > 1
    ]
    assert long == []


def test_every_template_is_used_and_fully_rendered(paper_data, tmp_path, monkeypatch):
    """Each template file is rendered by some export (none left behind), and no ``${``
    placeholder survives into an exported file."""
    import deepc_casadi.export as export

    root = Path(export.__file__).parent / "templates" / "export"
    templates = {p.relative_to(root).as_posix() for p in root.rglob("*.in")}
    seen = set()
    original = export._template

    def recording(rel):
        seen.add(rel)
        return original(rel)

    monkeypatch.setattr(export, "_template", recording)
    _, u, y = paper_data
    cases = [("l1", "daqp", 1.0), ("l2", "daqp", 1.0), ("l2", "qrqp", 1.0)]
    cases += [("l1", None, 1e3), ("projection", None, 1.0)]  # inputs in mA: scaled dual blocks
    for k, (reg_g, solver, scale) in enumerate(cases):
        ctrl = DeePC(
            scale * u, y, T_ini=2, horizon=4, reg_g=reg_g, reg_y="l2", u_max=scale, codegen=False
        )
        for f in ctrl.export_c(tmp_path / str(k), solver=solver).values():
            if f.suffix in {".c", ".h", ".md", ""} and "solver" not in f.parts[-3:-1]:
                assert "${" not in f.read_text(errors="replace"), f
    # a general term: the README's table of the terms
    ctrl = DeePC(u, y, T_ini=2, horizon=4, reg_g="l1", R_delta=1.0, codegen=False)
    readme = ctrl.export_c(tmp_path / "general", solver="daqp")["README.md"].read_text()
    assert "| `R_delta` |" in readme and "${" not in readme
    assert seen == templates
