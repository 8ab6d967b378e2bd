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
from .fileio import atomic_write_text, current_umask, sha256_file

__all__ = ["CompiledFunction", "compile_function", "cache_dir", "find_compiler"]

CFLAGS = ["-fPIC", "-shared", "-std=c99"]
#: version of the cache entry layout (manifest fields); another version is rebuilt
CACHE_FORMAT = 2
MANIFEST = "manifest.json"
_SCRATCH_PREFIX = "deepc_cg_"
# a build folder this old was left by a killed process (a build takes seconds)
_STALE_BUILD_SECONDS = 3600.0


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
    meta = _read_manifest(entry, fn, key)
    ext = _load(fn, lib) if meta is not None else None
    if ext is None:
        # absent, damaged or stale: build a new entry (never trust the old one)
        try:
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
    """The entry's manifest when it is readable and describes ``fn`` and its library."""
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

    ``Function.generate`` refuses a path in the file name, so it is run inside the directory
    (changing the working directory meanwhile: not thread-safe).
    """
    cwd = os.getcwd()
    try:
        os.chdir(directory)
        fn.generate(filename, {"with_header": True})
    finally:
        os.chdir(cwd)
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
        entry.parent.mkdir(parents=True, exist_ok=True)
        _sweep_stale_builds(entry.parent)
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
        atomic_write_text(work / MANIFEST, json.dumps(_manifest(fn, key, work / f"{name}.so")))
        # mkdtemp's 0700 would hide a cache shared between users: the umask decides
        os.chmod(work, 0o777 & ~current_umask())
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
