"""``DeePC.export_c``: the exported C compiles standalone and reproduces the Python QP data."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
import scipy.sparse as sp

from deepc_casadi import DeePC

GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc not found")

CASES = [
    # reg_g, reg_y, bounds: infinite row bounds appear in cases 1, 3 and 4
    ("l1", "l1", True),
    ("l1", "l1", False),
    ("l2", "l1", True),
    ("l2", "l1", False),
    ("l2", "l2", False),  # no inequality rows at all (empty C, l, u)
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
        if bounded or (reg_g == "l2" and reg_y == "l1"):
            assert np.isposinf(out["u"]).any()
        if bounded and reg_g == "l2":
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


def test_export_argument_errors(paper_data, tmp_path):
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", codegen=False)
    for bad in ("1abc", "a-b", "int", "main", "", "casadi_x"):
        with pytest.raises(ValueError, match="name"):
            ctrl.export_c(tmp_path, name=bad)
    with pytest.raises(NotImplementedError, match="solver"):
        ctrl.export_c(tmp_path, solver="daqp")
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(NotADirectoryError):
        ctrl.export_c(f)
    assert list(tmp_path.iterdir()) == [f]  # nothing written on failure
