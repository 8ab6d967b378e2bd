"""Code generation of the parameter-dependent QP data, compiled once and cached on disk.

Only ``p -> [P(p) varying nonzeros; q(p); b(p); l(p); u(p)]`` is generated (the constant
structure stays in scipy arrays, see docs/problem.md). The shared library
is cached under a hash of the serialized function, the compiler command and the CasADi
version, so the second build of the same problem reuses it. Without a C compiler the CasADi
virtual machine evaluates the same function (with a warning).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import time
import warnings
import weakref
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .compiler import OPT_POLICY
from .compiler import code_size as _code_size
from .compiler import opt_level as _opt_level
from .fileio import atomic_write_text, sha256_file

__all__ = ["CompiledFunction", "UnsafeCacheError", "compile_function", "cache_dir", "find_compiler"]

CFLAGS = ["-fPIC", "-shared", "-std=c99"]
#: version of the cache entry layout (manifest fields); another version is rebuilt
CACHE_FORMAT = 2
MANIFEST = "manifest.json"
_SCRATCH_PREFIX = "deepc_cg_"
# a build folder this old was left by a killed process (a build takes seconds)
_STALE_BUILD_SECONDS = 3600.0


class UnsafeCacheError(RuntimeError):
    """A cache folder or entry that someone other than its user could have written.

    Loading a shared library runs its code, so the cache is trusted only when the current
    user (or root) owns every folder and file of it and nobody else can write them.
    """


def _trusted_owner(st: os.stat_result) -> bool:
    return st.st_uid in (os.geteuid(), 0)


def _check_private(path: Path, st: os.stat_result, what: str) -> None:
    """Refuse ``path`` unless it is owned by this user (or root) and not group/world-writable."""
    if not hasattr(os, "geteuid"):
        return  # no POSIX owners (Windows): the folder's ACLs decide
    if not _trusted_owner(st):
        raise UnsafeCacheError(
            f"the code-generation {what} {path} is owned by uid {st.st_uid}, not by you (uid "
            f"{os.geteuid()}): its code would run as you, so it is not loaded. Remove it, or set "
            "$DEEPC_CASADI_CACHE to a folder of your own"
        )
    if st.st_mode & 0o022:
        raise UnsafeCacheError(
            f"the code-generation {what} {path} can be written by other users (mode "
            f"{stat.filemode(st.st_mode)}): its code would run as you, so it is not loaded. Run "
            f"'chmod go-w {path}' if you trust its content, or remove it"
        )


def _secure_root(root: Path) -> None:
    """Create the cache root 0700 if absent; refuse it (or an ancestor) when others can write it.

    An ancestor may be group/world-writable only with the sticky bit (``/tmp``): elsewhere
    another user could rename the cache away and put a folder of theirs in its place.
    """
    root = Path(os.path.abspath(root))
    try:
        root.mkdir(mode=0o700, parents=True)
    except FileExistsError:
        pass
    st = os.stat(root)
    if not stat.S_ISDIR(st.st_mode):
        raise NotADirectoryError(f"the code-generation cache {root} is not a folder")
    _check_private(root, st, "cache folder")
    for parent in root.parents if hasattr(os, "geteuid") else ():
        pst = os.stat(parent)
        if pst.st_mode & 0o022 and not pst.st_mode & stat.S_ISVTX:
            raise UnsafeCacheError(
                f"the code-generation cache {root} lies inside {parent}, which other users can "
                f"write (mode {stat.filemode(pst.st_mode)}, no sticky bit): they could replace "
                "the cache. Set $DEEPC_CASADI_CACHE to a folder in a private location"
            )


def _check_entry(entry: Path, files: tuple[str, ...]) -> bool:
    """True when ``entry`` exists as a private folder (no symlink) with private regular
    ``files``; False when it or a file is absent; :class:`UnsafeCacheError` otherwise."""
    try:
        st = os.lstat(entry)
    except FileNotFoundError:
        return False
    if not stat.S_ISDIR(st.st_mode):
        raise UnsafeCacheError(
            f"the code-generation cache entry {entry} is not a folder (a symlink or a file "
            "put there): it is not used. Remove it"
        )
    _check_private(entry, st, "cache entry")
    for name in files:
        try:
            fst = os.lstat(entry / name)
        except FileNotFoundError:
            return False
        if not stat.S_ISREG(fst.st_mode):
            raise UnsafeCacheError(
                f"{entry / name} in the code-generation cache is not a regular file (a symlink?): "
                f"it is not loaded. Remove {entry}"
            )
        _check_private(entry / name, fst, "cache file")
    return True


def cache_dir() -> Path:
    """Directory of the code-generation cache (``$DEEPC_CASADI_CACHE`` or the user cache).

    Returns
    -------
    Path
        ``$DEEPC_CASADI_CACHE`` when set and non-empty, else
        ``$XDG_CACHE_HOME/deepc_casadi`` (default ``~/.cache/deepc_casadi``); it need not
        exist yet.
    """
    env = os.environ.get("DEEPC_CASADI_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "deepc_casadi"


def find_compiler() -> str | None:
    """Path of a C compiler (``$CC``, then gcc, cc, clang), or None.

    Returns
    -------
    str or None
        Full path of the first candidate found on ``PATH``; None when there is none.
    """
    env = os.environ.get("CC")
    if env and shutil.which(env) is None:
        warnings.warn(
            f"$CC={env!r} is not an executable on PATH (a command with arguments, such as "
            "'ccache gcc', is not supported): trying gcc, cc and clang instead",
            RuntimeWarning,
            stacklevel=2,
        )
    for cand in (env, "gcc", "cc", "clang"):
        found = shutil.which(cand) if cand else None
        if found:
            # absolute: the compiler runs in a build directory, where a relative $CC
            # (``CC=./mycc``) would not be found
            return os.path.abspath(found)
    return None


@dataclass
class CompiledFunction:
    """A single-input, single-output dense CasADi function evaluated into fixed arrays.

    Attributes
    ----------
    function : casadi.Function
        The evaluator actually used: an ``External`` (compiled C) or the SX function itself.
    compiled : bool
        True when ``function`` is the compiled shared library.
    library : Path or None
        The cached shared library.
    arg, res : ndarray
        The input and output buffers: write ``arg``, call :meth:`__call__`, read ``res``.
    """

    function: ca.Function
    compiled: bool
    library: Path | None
    arg: np.ndarray
    res: np.ndarray

    def __post_init__(self) -> None:
        # The buffer must outlive every call of its trigger (docs/solver_notes.md: else segfault).
        self._buf, self._trigger = self.function.buffer()
        self._buf.set_arg(0, memoryview(self.arg))
        self._buf.set_res(0, memoryview(self.res))

    def __call__(self) -> np.ndarray:
        self._trigger()
        return self.res

    @classmethod
    def virtual_machine(cls, fn: ca.Function) -> CompiledFunction:
        """The same interface around CasADi's own evaluator (no compilation).

        Parameters
        ----------
        fn : casadi.Function
            A function with one dense input and one dense output.

        Returns
        -------
        CompiledFunction
            ``compiled=False``, ``library=None`` and zeroed buffers of ``fn``'s sizes.
        """
        return cls(fn, False, None, np.zeros(fn.numel_in(0)), np.zeros(fn.numel_out(0)))


def _key(fn: ca.Function, cc: str) -> str:
    h = hashlib.sha256()
    h.update(fn.serialize().encode())
    h.update(" ".join([cc, *CFLAGS, OPT_POLICY, ca.__version__, sys.platform]).encode())
    return h.hexdigest()[:24]


def compile_function(
    fn: ca.Function, *, use_cache: bool = True, directory: Path | None = None
) -> CompiledFunction:
    """Generate, compile (or reuse from the cache) and load ``fn``.

    A cache entry is a folder ``<cache>/<key>/`` holding the C source, the shared library and
    a manifest (format version, function name, key, sizes, SHA-256 of the library). It is
    built in a temporary folder and published by one atomic rename, so a reader sees either
    no entry or a complete one, and two processes building the same entry at once both end
    with a working function and one consistent entry. An entry is used only when its
    manifest matches and the loaded library computes the same numbers as ``fn`` at a test
    point; otherwise (damaged, truncated, old format, wrong content) it is rebuilt.

    The cache is private: its folder is created 0700 and entries are built in a private
    temporary folder. Before a library is loaded (loading runs its code) the cache folder,
    the entry, its manifest and library must be owned by the current user (or root) and not
    writable by group or others, and the library's SHA-256 must match the manifest's; a
    cache folder or entry that fails the ownership or permission check raises
    :class:`UnsafeCacheError`, naming the path and the fix, and nothing is loaded.

    Parameters
    ----------
    fn : casadi.Function
        SX or MX function with one dense input and one dense output.
    use_cache : bool
        When False, always compile into a fresh temporary directory, removed again when the
        returned object is released (or at exit): keep it while you use its ``library``.
    directory : Path, optional
        Cache directory (default :func:`cache_dir`).

    Returns
    -------
    CompiledFunction

    Raises
    ------
    UnsafeCacheError
        If the cache folder, one of its parents or the entry could have been written by
        another user.
    """
    if fn.n_in() != 1 or fn.n_out() != 1:
        raise ValueError(f"expected a function with 1 input and 1 output, got {fn}")
    cc = find_compiler()
    if cc is None:
        warnings.warn(
            "no C compiler found (set $CC or install gcc): evaluating the QP data with "
            "CasADi's virtual machine, about 10x slower per step",
            RuntimeWarning,
            stacklevel=3,
        )
        return CompiledFunction.virtual_machine(fn)

    name = fn.name()
    if not use_cache:
        return _compile_uncached(fn, cc)
    root = Path(directory) if directory is not None else cache_dir()
    key = _key(fn, cc)
    entry = root / key
    lib = entry / f"{name}.so"
    try:
        _secure_root(root)
        meta = _read_manifest(entry, fn, key)
        ext = _load(fn, lib) if meta is not None else None
        if ext is None:
            # absent, damaged or stale: build a new entry (never trust the old one)
            _build(fn, cc, entry, key, rejected=None if meta is None else meta["sha256"])
    except OSError as err:
        if err.errno not in (errno.EACCES, errno.EPERM, errno.EROFS):
            raise
        # a read-only cache (shared install, read-only home): still compiled, not kept
        warnings.warn(
            f"the code-generation cache {root} is not writable ({err}); compiling {name} "
            "into a temporary folder instead (set $DEEPC_CASADI_CACHE to a writable "
            "folder to keep the build)",
            RuntimeWarning,
            stacklevel=3,
        )
        return _compile_uncached(fn, cc)
    if ext is None:
        ext = _load(fn, lib) if _read_manifest(entry, fn, key) is not None else None
        if ext is None:
            raise RuntimeError(
                f"the cache entry {entry} was rebuilt but still does not load and reproduce "
                f"{name}: the cache folder may be shared with an incompatible writer"
            )
    return _wrap(fn, ext, lib)


def _compile_uncached(fn: ca.Function, cc: str) -> CompiledFunction:
    """Compile ``fn`` into a fresh temporary folder, removed when the result is released."""
    lib = _build(fn, cc, None, "")
    ext = _load(fn, lib)
    if ext is None:
        shutil.rmtree(lib.parent, ignore_errors=True)
        raise RuntimeError(f"the freshly compiled library {lib} does not reproduce {fn.name()}")
    cf = _wrap(fn, ext, lib)
    # a loaded library may be unlinked (POSIX); removed at release or exit, not left in /tmp
    weakref.finalize(cf, shutil.rmtree, lib.parent, True)
    return cf


def _wrap(fn: ca.Function, ext: ca.Function, lib: Path) -> CompiledFunction:
    return CompiledFunction(ext, True, lib, np.zeros(fn.numel_in(0)), np.zeros(fn.numel_out(0)))


def _manifest(fn: ca.Function, key: str, lib: Path) -> dict:
    return {
        "format": CACHE_FORMAT,
        "name": fn.name(),
        "key": key,
        "n_in": fn.numel_in(0),
        "n_out": fn.numel_out(0),
        "casadi": ca.__version__,
        "sha256": sha256_file(lib),
    }


def _read_manifest(entry: Path, fn: ca.Function, key: str) -> dict | None:
    """The entry's manifest when it is readable and describes ``fn`` and its library.

    The entry, the manifest and the library are first checked to be private to this user
    (:class:`UnsafeCacheError` otherwise): then only this user can have written the hash
    recorded in the manifest, and the library is compared with it before anything loads it.
    """
    if not _check_entry(entry, (MANIFEST, f"{fn.name()}.so")):
        return None
    try:
        meta = json.loads((entry / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    lib = entry / f"{fn.name()}.so"
    want = {"format": CACHE_FORMAT, "name": fn.name(), "key": key}
    want |= {"n_in": fn.numel_in(0), "n_out": fn.numel_out(0)}
    if not isinstance(meta, dict) or any(meta.get(k) != v for k, v in want.items()):
        return None
    try:
        if sha256_file(lib) != meta.get("sha256"):
            return None
    except OSError:
        return None
    return meta


def _load(fn: ca.Function, lib: Path) -> ca.Function | None:
    """Load ``lib`` and check it against ``fn`` (sizes, one evaluation); None if it fails."""
    try:
        ext = ca.external(fn.name(), str(lib))
    except RuntimeError:
        return None
    if ext.n_in() != 1 or ext.n_out() != 1:
        return None
    if ext.numel_in(0) != fn.numel_in(0) or ext.numel_out(0) != fn.numel_out(0):
        return None
    # one evaluation at a fixed point away from 0 (divisions by a parameter stay finite)
    x = 0.5 + np.random.default_rng(7).random(fn.numel_in(0))
    got = np.asarray(ext(x), dtype=float).ravel()
    want = np.asarray(fn(x), dtype=float).ravel()
    scale = 1.0 + np.max(np.abs(want[np.isfinite(want)]), initial=0.0)
    if not np.allclose(got, want, rtol=1e-9, atol=1e-12 * scale, equal_nan=True):
        return None
    return ext


def generate_source(fn: ca.Function, directory: Path, filename: str) -> Path:
    """Write ``fn``'s C source (and header) as ``directory/filename``; returns the .c path.

    The working directory is not changed (``CodeGenerator.generate`` takes the folder as a
    prefix), so threads may generate into different folders at once.
    """
    gen = ca.CodeGenerator(filename, {"with_header": True})
    gen.add(fn)
    gen.generate(os.path.join(os.fspath(directory), ""))
    return Path(directory) / filename


def _build(
    fn: ca.Function, cc: str, entry: Path | None, key: str, rejected: str | None = None
) -> Path:
    """Compile ``fn``; with ``entry``, publish the result as that cache entry (atomically).

    ``rejected``: SHA-256 of a library already found wrong, replaced even if its manifest
    is consistent."""
    name = fn.name()
    if entry is None:
        work = Path(tempfile.mkdtemp(prefix=_SCRATCH_PREFIX))
    else:
        _secure_root(entry.parent)
        _sweep_stale_builds(entry.parent)
        # mkdtemp's folder is 0700 and its name unguessable: nobody else can write the build
        work = Path(tempfile.mkdtemp(prefix=f".build-{entry.name}-", dir=entry.parent))
    ok = False
    try:
        generate_source(fn, work, f"{name}.c")
        src = work / f"{name}.c"
        # relative names from inside the folder: the library does not embed a random path
        opt = _opt_level(_code_size(src.read_text()))
        cmd = [cc, opt, *CFLAGS, src.name, "-o", f"{name}.so", "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=work)
        if proc.returncode != 0:
            raise RuntimeError(
                f"compiling the generated QP data failed ({' '.join(cmd)} in {work}):\n"
                f"{proc.stderr[-2000:]}"
            )
        if entry is None:
            ok = True
            return work / f"{name}.so"
        # private whatever the umask: a group/world-writable file could be swapped after
        # its hash was taken
        for f in work.iterdir():
            os.chmod(f, 0o600)
        atomic_write_text(work / MANIFEST, json.dumps(_manifest(fn, key, work / f"{name}.so")))
        os.chmod(work / MANIFEST, 0o600)
        _publish(work, entry, fn, key, rejected)
        return entry / f"{name}.so"
    finally:
        if entry is not None or not ok:
            shutil.rmtree(work, ignore_errors=True)


def _sweep_stale_builds(root: Path) -> None:
    """Remove build folders left in ``root`` by killed processes (older than an hour)."""
    now = time.time()
    for old in root.glob(".build-*"):
        try:
            if now - old.stat().st_mtime > _STALE_BUILD_SECONDS:
                shutil.rmtree(old, ignore_errors=True)
        except OSError:
            continue  # removed meanwhile by another process


def _publish(work: Path, entry: Path, fn: ca.Function, key: str, rejected: str | None) -> None:
    """Move the finished folder ``work`` to ``entry``; an invalid old entry is moved aside
    first. If another process published a valid entry meanwhile, keep that one."""
    for _ in range(5):
        try:
            os.rename(work, entry)
            return
        except OSError:
            # the entry exists (another builder won the race, or it is the damaged one)
            meta = _read_manifest(entry, fn, key)
            if meta is not None and meta["sha256"] != rejected:
                return
        stale = entry.parent / f".stale-{entry.name}-{os.getpid()}-{os.urandom(4).hex()}"
        try:
            os.rename(entry, stale)
        except FileNotFoundError:
            continue  # someone else moved it: try again
        shutil.rmtree(stale, ignore_errors=True)
    raise RuntimeError(f"could not publish the cache entry {entry} (contended by other writers)")
