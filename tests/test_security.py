"""The compiled-code cache trusts only what its user wrote (issue 23, item 1).

Loading a shared library runs its constructors, so these tests plant a library whose
constructor writes a marker file, together with a manifest whose SHA-256 matches it, and
check that the marker never appears: the library was not even opened.
"""

import json
import os
import stat
import subprocess

import casadi as ca
import numpy as np
import pytest

import deepc_casadi.codegen as cg
from deepc_casadi.codegen import MANIFEST, compile_function, find_compiler

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")

OTHER_UID = 54321  # any uid that is not the test's own
CONSTRUCTOR = """
#include <stdio.h>
__attribute__((constructor)) static void planted_ran(void) {
    FILE *f = fopen("%s", "w");
    if (f) { fputs("ran", f); fclose(f); }
}
"""


def _fn(name="sec_probe"):
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [ca.vertcat(2 * x, ca.sin(x[0]))])


def _plant(root, fn, marker, *, owner=None, mode=0o700):
    """A complete, self-consistent entry (right key, right function, matching hash) whose
    library also writes ``marker`` when it is loaded."""
    entry = root / cg._key(fn, find_compiler())
    entry.mkdir(parents=True)
    src = cg.generate_source(fn, entry, f"{fn.name()}.c")
    src.write_text(src.read_text() + CONSTRUCTOR % marker)
    lib = entry / f"{fn.name()}.so"
    cmd = [find_compiler(), "-fPIC", "-shared", "-std=c99", str(src), "-o", str(lib), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True)
    meta = cg._manifest(fn, cg._key(fn, find_compiler()), lib)
    (entry / MANIFEST).write_text(json.dumps(meta))
    for p in (entry, *entry.iterdir()):
        os.chmod(p, mode if p == entry else mode & 0o666)
        if owner is not None:
            os.chown(p, owner, -1)
    return entry


def _as_root():
    if os.geteuid() != 0:
        pytest.skip("changing a file's owner needs root")


def test_planted_entry_of_another_user_is_never_loaded(tmp_path):
    """Another uid's entry with a consistent manifest (the attack of the issue) is refused
    before dlopen: its constructor does not run, and the error names the entry and the fix."""
    _as_root()
    root, marker = tmp_path / "cache", tmp_path / "marker"
    root.mkdir(mode=0o700)
    entry = _plant(root, _fn(), marker, owner=OTHER_UID)
    with pytest.raises(RuntimeError, match=f"{entry}.*owned by uid {OTHER_UID}.*Remove it"):
        compile_function(_fn(), directory=root)
    assert not marker.exists()


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o757])
def test_group_or_world_writable_entry_is_never_loaded(tmp_path, mode):
    """An entry that others could have written (umask 000, or a shared folder) is refused even
    when this user owns it and the manifest agrees with the library."""
    root, marker = tmp_path / "cache", tmp_path / "marker"
    root.mkdir(mode=0o700)
    entry = _plant(root, _fn(), marker, mode=mode)
    with pytest.raises(RuntimeError, match=f"{entry} can be written by other users"):
        compile_function(_fn(), directory=root)
    assert not marker.exists()


def test_planted_library_in_own_entry_file_of_another_owner(tmp_path):
    """A private entry folder holding a library (or manifest) owned by someone else."""
    _as_root()
    root, marker = tmp_path / "cache", tmp_path / "marker"
    root.mkdir(mode=0o700)
    entry = _plant(root, _fn(), marker)
    os.chown(entry / f"{_fn().name()}.so", OTHER_UID, -1)
    with pytest.raises(RuntimeError, match="owned by uid"):
        compile_function(_fn(), directory=root)
    assert not marker.exists()


def test_cache_root_of_another_user_or_writable_is_refused(tmp_path):
    """A cache folder created in advance by someone else (a guessed $DEEPC_CASADI_CACHE, a
    shared folder) is refused before any entry in it is looked at."""
    _as_root()
    marker = tmp_path / "marker"
    foreign = tmp_path / "foreign"
    foreign.mkdir(mode=0o755)
    _plant(foreign, _fn(), marker)
    os.chown(foreign, OTHER_UID, -1)
    with pytest.raises(RuntimeError, match=f"{foreign} is owned by uid {OTHER_UID}"):
        compile_function(_fn(), directory=foreign)
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    _plant(shared, _fn(), marker)
    with pytest.raises(RuntimeError, match=f"{shared} can be written by other users"):
        compile_function(_fn(), directory=shared)
    assert not marker.exists()


def test_cache_inside_a_world_writable_folder_without_sticky_bit(tmp_path):
    """Another user could rename the cache away and put theirs in its place."""
    parent = tmp_path / "open"
    parent.mkdir()
    os.chmod(parent, 0o777)  # no sticky bit (unlike /tmp)
    with pytest.raises(RuntimeError, match=f"inside {parent}.*no sticky bit"):
        compile_function(_fn(), directory=parent / "cache")


def test_symlinked_entry_or_library_is_refused(tmp_path):
    """An entry or library that is a symlink (to a library elsewhere) is not followed."""
    root, marker = tmp_path / "cache", tmp_path / "marker"
    root.mkdir(mode=0o700)
    elsewhere = _plant(tmp_path / "elsewhere", _fn(), marker)
    (root / elsewhere.name).symlink_to(elsewhere)
    with pytest.raises(RuntimeError, match="not a folder"):
        compile_function(_fn(), directory=root)
    (root / elsewhere.name).unlink()
    entry = root / elsewhere.name
    entry.mkdir(mode=0o700)
    for f in elsewhere.iterdir():
        (entry / f.name).symlink_to(f)
    with pytest.raises(RuntimeError, match="not a regular file"):
        compile_function(_fn(), directory=root)
    assert not marker.exists()


def test_new_cache_is_private_and_works(tmp_path):
    """A cache created by the library is 0700 (whatever the umask), its entries 0700 with 0600
    files, and the second build loads the entry."""
    root = tmp_path / "a" / "cache"
    root.parent.mkdir()
    saved = os.umask(0)
    try:
        cf = compile_function(_fn(), directory=root)
    finally:
        os.umask(saved)
    assert stat.S_IMODE(root.stat().st_mode) == 0o700
    assert stat.S_IMODE(cf.library.parent.stat().st_mode) == 0o700
    assert {stat.S_IMODE(p.stat().st_mode) for p in cf.library.parent.iterdir()} == {0o600}
    cf.arg[:] = [0.1, 0.2, 0.3]
    np.testing.assert_allclose(cf(), [0.2, 0.4, 0.6, np.sin(0.1)], rtol=1e-14)
    mtime = cf.library.stat().st_mtime_ns
    assert compile_function(_fn(), directory=root).library.stat().st_mtime_ns == mtime


def test_read_only_cache_owned_by_root_is_used(tmp_path):
    """The documented way to share a cache: built by root, read-only for everyone else. An
    entry owned by root (uid 0) with mode 0755/0644 is trusted and loaded."""
    root = tmp_path / "shared"
    cf = compile_function(_fn(), directory=root)
    lib = cf.library
    os.chmod(root, 0o755)
    os.chmod(lib.parent, 0o755)
    for f in lib.parent.iterdir():
        os.chmod(f, 0o644)
    if os.geteuid() == 0:
        assert lib.stat().st_uid == 0
    mtime = lib.stat().st_mtime_ns
    again = compile_function(_fn(), directory=root)
    assert again.library == lib and lib.stat().st_mtime_ns == mtime


# ------------------------------------------------------------------ files the library writes
def test_demo_does_not_write_through_a_planted_symlink(tmp_path):
    """``deepc-casadi demo`` with ``demo.png`` planted as a symlink to a victim file: the
    victim is untouched, ``demo.png`` becomes a real PNG (issue 23, item 5)."""
    from deepc_casadi.cli import run_demo

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / "demo.png").symlink_to(victim)
    run_demo(steps=20, out=out, quiet=True)
    assert victim.read_text() == "precious\n"
    assert not (out / "demo.png").is_symlink()
    assert (out / "demo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_export_does_not_copy_solver_files_through_a_symlink(paper_data, tmp_path):
    """``export_c(solver="daqp")`` into a folder where the copied archive's name is a planted
    symlink: the link is replaced by the copy, its target is not overwritten."""
    from deepc_casadi import DeePC

    _, u, y = paper_data
    ctrl = DeePC(u, y, T_ini=2, horizon=6, solver="daqp")
    out = tmp_path / "exp"
    (out / "solver" / "lib").mkdir(parents=True)
    victim = tmp_path / "victim.a"
    victim.write_bytes(b"precious")
    (out / "solver" / "lib" / "libdaqpstat.a").symlink_to(victim)
    ctrl.export_c(out, solver="daqp")
    assert victim.read_bytes() == b"precious"
    lib = out / "solver" / "lib" / "libdaqpstat.a"
    assert not lib.is_symlink() and lib.read_bytes()[:7] == b"!<arch>"


def test_atomic_copy_and_savefig_replace_symlinks(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from deepc_casadi.fileio import atomic_copy, atomic_savefig

    victim = tmp_path / "victim"
    victim.write_text("precious")
    src = tmp_path / "src.bin"
    src.write_bytes(os.urandom(3 << 20))  # more than one chunk
    for name in ("copy.bin", "fig.svg"):
        (tmp_path / name).symlink_to(victim)
    atomic_copy(src, tmp_path / "copy.bin")
    assert (tmp_path / "copy.bin").read_bytes() == src.read_bytes()
    fig = plt.figure()
    atomic_savefig(fig, tmp_path / "fig.svg")
    plt.close(fig)
    assert b"<svg" in (tmp_path / "fig.svg").read_bytes()[:500]
    assert victim.read_text() == "precious"
    assert not any(p.is_symlink() for p in tmp_path.iterdir())
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
