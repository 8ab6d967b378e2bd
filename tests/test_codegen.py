"""The generated C is really compiled, loaded, used, and cached."""

import errno
import os

import casadi as ca
import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.codegen import compile_function, find_compiler

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")


@pytest.mark.parametrize("reg_g", ["l2", "projection"])
def test_loaded_function_is_compiled_and_matches_vm(paper_data, tmp_path, monkeypatch, reg_g):
    """Also for the projection form, whose data are evaluated as ``d0 + J p``."""
    import subprocess

    import deepc_casadi.codegen as codegen

    commands = []
    run = subprocess.run

    def recording(cmd, *args, **kw):
        commands.append(cmd)
        return run(cmd, *args, **kw)

    monkeypatch.setattr(codegen.subprocess, "run", recording)
    monkeypatch.setenv("DEEPC_CASADI_CACHE", str(tmp_path))
    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g=reg_g, reg_y="l2")
    ev = ctrl.evaluator
    from deepc_casadi.problem import AFFINE_MIN_INSTRUCTIONS

    # the affine map d0 + J p where the straight-line code is long (the QR basis's
    # triangular blocks keep both forms of the paper system below the limit)
    small = ctrl.form.data_fn.n_instructions() <= AFFINE_MIN_INSTRUCTIONS
    assert (ctrl.form.eval_fn is ctrl.form.data_fn) == small
    (cmd,) = commands
    if not small:  # 0.3 MB of C, nearly all one constant table: -O2
        assert "-O2" in cmd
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


def test_relative_compiler_path_is_made_absolute(monkeypatch, tmp_path):
    """``CC=./mycc`` (relative to where Python runs) still compiles: the compiler is called
    from a build directory, so its path is made absolute."""
    import os
    import shutil

    import deepc_casadi.codegen as cg

    wrapper = tmp_path / "mycc"
    wrapper.write_text(f'#!/bin/sh\nexec "{shutil.which("gcc") or find_compiler()}" "$@"\n')
    wrapper.chmod(0o755)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("CC", "./mycc")
    found = cg.find_compiler()
    assert found == str(wrapper) and os.path.isabs(found)
    x = ca.SX.sym("x", 2)
    fn = ca.Function("cg_relcc", [x], [x * 5])
    cf = cg.compile_function(fn, directory=tmp_path / "cache")
    assert cf.compiled
    cf.arg[:] = [1.0, 2.0]
    np.testing.assert_allclose(cf(), [5.0, 10.0])


def test_uncached_build_leaves_no_folder(monkeypatch, tmp_path):
    """``use_cache=False`` compiles into a temporary folder that goes when the function is
    released (a loaded library may be unlinked), and a failed compile leaves none either."""
    import gc
    import tempfile

    import deepc_casadi.codegen as cg

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    x = ca.SX.sym("x", 2)
    cf = cg.compile_function(ca.Function("cg_tmp", [x], [x + 1]), use_cache=False)
    folder = cf.library.parent
    assert cf.compiled and folder.parent == tmp_path and folder.is_dir()
    cf.arg[:] = [1.0, 2.0]
    np.testing.assert_allclose(cf(), [2.0, 3.0])
    del cf
    gc.collect()
    assert not folder.exists()
    monkeypatch.setattr(cg, "CFLAGS", [*cg.CFLAGS, "-no-such-flag-xyz"])
    with pytest.raises(RuntimeError, match="compiling the generated QP data failed"):
        cg.compile_function(ca.Function("cg_bad", [x], [x + 1]), use_cache=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("code", ["EACCES", "EROFS"])
def test_read_only_cache_compiles_without_keeping(monkeypatch, tmp_path, code):
    """A cache folder that cannot be written (simulated: the build raises EACCES or EROFS, as
    mkdir/mkdtemp do there; the tests may run as root) warns and still gives a compiled
    function, built in a temporary folder."""
    import deepc_casadi.codegen as cg

    real = cg._build

    def read_only(fn, cc, entry, key, rejected=None):
        if entry is not None:
            raise OSError(getattr(errno, code), os.strerror(getattr(errno, code)), str(entry))
        return real(fn, cc, entry, key, rejected)

    monkeypatch.setattr(cg, "_build", read_only)
    x = ca.SX.sym("x", 2)
    with pytest.warns(RuntimeWarning, match="is not writable"):
        cf = cg.compile_function(ca.Function("cg_ro", [x], [x * 2]), directory=tmp_path)
    assert cf.compiled and tmp_path not in cf.library.parents
    cf.arg[:] = [1.0, 2.0]
    np.testing.assert_allclose(cf(), [2.0, 4.0])


def test_cache_entries_are_private_whatever_the_umask_and_old_builds_are_swept(tmp_path):
    """Published entries are 0700 with 0600 files under any umask (even 000, which would
    otherwise make them world-writable); a build folder left by a killed process an hour ago
    is removed by the next build, a fresh one (a build in progress) is not."""
    import os
    import time

    import deepc_casadi.codegen as cg

    stale, fresh = tmp_path / ".build-dead-1", tmp_path / ".build-alive-2"
    for d in (stale, fresh):
        d.mkdir()
        (d / "x.c").write_text("int x;")
    old = time.time() - 2 * cg._STALE_BUILD_SECONDS
    os.utime(stale, (old, old))
    x = ca.SX.sym("x", 2)
    saved = os.umask(0o000)
    try:
        for i, mask in enumerate((0o000, 0o022)):
            os.umask(mask)
            root = tmp_path / f"new-root-{i}"
            cf = cg.compile_function(ca.Function(f"cg_mode{i}", [x], [x * 4]), directory=root)
            assert root.stat().st_mode & 0o777 == 0o700
            assert cf.library.parent.stat().st_mode & 0o777 == 0o700
            assert {f.stat().st_mode & 0o777 for f in cf.library.parent.iterdir()} == {0o600}
        cf = cg.compile_function(ca.Function("cg_mode_old", [x], [x * 6]), directory=tmp_path)
    finally:
        os.umask(saved)
    assert not stale.exists() and fresh.exists()


def test_unusable_cc_variable_warns(monkeypatch):
    """A $CC that is no executable (here a command with an argument) is not used silently."""
    import deepc_casadi.codegen as cg

    monkeypatch.setenv("CC", "ccache-not-here gcc")
    with pytest.warns(RuntimeWarning, match="is not an executable on PATH"):
        found = cg.find_compiler()
    assert found is None or os.path.isabs(found)


def test_constant_tables_do_not_count_as_code():
    """The optimisation level follows the code, not the constant tables in the source."""
    from deepc_casadi.codegen import _code_size, _opt_level

    p = ca.MX.sym("p", 300)
    J = ca.DM(np.random.default_rng(0).normal(size=(400, 300)))
    fn = ca.Function("f", [p], [ca.mtimes(J, p) + 1.0])
    src = ca.CodeGenerator("f.c")
    src.add(fn)
    text = src.dump()
    assert len(text) > 2_000_000 and _code_size(text) < 20_000
    assert _opt_level(len(text)) == "-O0" and _opt_level(_code_size(text)) == "-O2"
