"""The generated C is really compiled, loaded, used, and cached."""

import casadi as ca
import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.codegen import compile_function, find_compiler

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")


def test_loaded_function_is_compiled_and_matches_vm(paper_data, tmp_path, monkeypatch):
    monkeypatch.setenv("DEEPC_CASADI_CACHE", str(tmp_path))
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", reg_y="l2")
    ev = ctrl.evaluator
    assert ctrl.codegen_compiled
    assert ev.function.class_name() == "External"  # a shared library, not CasADi's VM
    assert ev.library is not None and ev.library.is_file()
    assert ev.library.parent.parent == tmp_path
    # the same numbers as the symbolic (SX) function evaluated by CasADi's VM
    vm = ctrl.form.data_fn
    assert vm.class_name() == "SXFunction"
    rng = np.random.default_rng(0)
    for _ in range(3):
        p = rng.normal(size=vm.numel_in(0))
        p[-2:] = np.abs(p[-2:]) + 0.1
        ev.arg[:] = p
        out = ev().copy()
        ref = np.array(vm(p)).ravel()
        np.testing.assert_allclose(out, ref, rtol=1e-13, atol=1e-13)


def test_cache_reused_on_second_build(paper_data, tmp_path, monkeypatch):
    monkeypatch.setenv("DEEPC_CASADI_CACHE", str(tmp_path))
    _, u, y = paper_data
    c1 = DeePC(u, y, T_ini=2, horizon=12)
    lib = c1.evaluator.library
    mtime = lib.stat().st_mtime_ns
    c2 = DeePC(u, y, T_ini=2, horizon=12)
    assert c2.evaluator.library == lib
    assert lib.stat().st_mtime_ns == mtime  # not rebuilt
    # a different problem gets a different entry
    c3 = DeePC(u, y, T_ini=2, horizon=10)
    assert c3.evaluator.library != lib
    assert len(list(tmp_path.iterdir())) == 2


def test_corrupt_cache_entry_is_rebuilt(tmp_path):
    import deepc_casadi.codegen as cg

    x = ca.SX.sym("x", 3)
    fn = ca.Function("cg_probe", [x], [ca.vertcat(2 * x, ca.sin(x[0]))])
    # plant a damaged library where the cache would look for this function
    entry = tmp_path / cg._key(fn, find_compiler())
    entry.mkdir()
    (entry / "cg_probe.so").write_bytes(b"not a shared library")
    cf = compile_function(fn, directory=tmp_path)
    assert cf.compiled and cf.library == entry / "cg_probe.so"
    cf.arg[:] = [0.5, 1.0, 2.0]
    np.testing.assert_allclose(cf(), [1.0, 2.0, 4.0, np.sin(0.5)], rtol=1e-15)


def test_without_compiler_falls_back_with_warning(monkeypatch, tmp_path):
    import deepc_casadi.codegen as cg

    monkeypatch.setattr(cg, "find_compiler", lambda: None)
    x = ca.SX.sym("x", 2)
    fn = ca.Function("cg_nocc", [x], [x * 3])
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        cf = cg.compile_function(fn, directory=tmp_path)
    assert not cf.compiled
    cf.arg[:] = [1.0, 2.0]
    np.testing.assert_allclose(cf(), [3.0, 6.0])
