"""Code generation of the parameter-dependent QP data, compiled once and cached on disk.

Only ``p -> [P(p) varying nonzeros; q(p); b(p); l(p); u(p)]`` is generated (the constant
structure stays in scipy arrays, see CASADI-NOTES "Building the QP data"). The shared library
is cached under a hash of the serialized function, the compiler command and the CasADi
version, so the second build of the same problem reuses it. Without a C compiler the CasADi
virtual machine evaluates the same function (with a warning).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["CompiledFunction", "compile_function", "cache_dir", "find_compiler"]

CFLAGS = ["-fPIC", "-shared", "-std=c99"]
# gcc's optimiser is superlinear on long straight-line code: -O2 takes 9 s on the 0.5 MB of C
# of a dense projection Hessian, -O0 1 s for ~20 µs per call, still far below a QP solve.
LARGE_SOURCE = 150_000


def _opt_level(source_size: int) -> str:
    return "-O0" if source_size > LARGE_SOURCE else "-O2"


def cache_dir() -> Path:
    """Directory of the code-generation cache (``$DEEPC_CASADI_CACHE`` or the user cache)."""
    env = os.environ.get("DEEPC_CASADI_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "deepc_casadi"


def find_compiler() -> str | None:
    """Path of a C compiler (``$CC``, then gcc, cc, clang), or None."""
    for cand in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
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
        # The buffer must outlive every call of its trigger (CASADI-NOTES: else segfault).
        self._buf, self._trigger = self.function.buffer()
        self._buf.set_arg(0, memoryview(self.arg))
        self._buf.set_res(0, memoryview(self.res))

    def __call__(self) -> np.ndarray:
        self._trigger()
        return self.res

    @classmethod
    def virtual_machine(cls, fn: ca.Function) -> CompiledFunction:
        """The same interface around CasADi's own evaluator (no compilation)."""
        return cls(fn, False, None, np.zeros(fn.numel_in(0)), np.zeros(fn.numel_out(0)))


def _key(fn: ca.Function, cc: str) -> str:
    h = hashlib.sha256()
    h.update(fn.serialize().encode())
    h.update(" ".join([cc, *CFLAGS, ca.__version__, sys.platform]).encode())
    return h.hexdigest()[:24]


def compile_function(
    fn: ca.Function, *, use_cache: bool = True, directory: Path | None = None
) -> CompiledFunction:
    """Generate, compile (or reuse from the cache) and load ``fn``.

    Parameters
    ----------
    fn : casadi.Function
        SX function with one dense input and one dense output.
    use_cache : bool
        When False, always compile into a fresh temporary directory.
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
    root = Path(directory) if directory is not None else cache_dir()
    key = _key(fn, cc)
    lib = root / key / f"{name}.so"
    if not (use_cache and lib.is_file()):
        lib = _build(fn, cc, root / key if use_cache else None)
    try:
        ext = ca.external(name, str(lib))
    except RuntimeError:
        # A damaged cache entry is rebuilt, never trusted.
        lib = _build(fn, cc, root / key if use_cache else None)
        ext = ca.external(name, str(lib))
    return CompiledFunction(ext, True, lib, np.zeros(fn.numel_in(0)), np.zeros(fn.numel_out(0)))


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


def _build(fn: ca.Function, cc: str, target: Path | None) -> Path:
    name = fn.name()
    work = Path(tempfile.mkdtemp(prefix="deepc_cg_"))
    generate_source(fn, work, f"{name}.c")
    out = work / f"{name}.so"
    src = work / f"{name}.c"
    cmd = [cc, _opt_level(src.stat().st_size), *CFLAGS, str(src), "-o", str(out), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(
            f"compiling the generated QP data failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}"
        )
    if target is None:
        return out
    target.mkdir(parents=True, exist_ok=True)
    shutil.copy2(work / f"{name}.c", target / f"{name}.c.tmp{os.getpid()}")
    os.replace(target / f"{name}.c.tmp{os.getpid()}", target / f"{name}.c")
    # rename is atomic: concurrent builders each write their own temp file, the last wins
    tmp = target / f"{name}.so.tmp{os.getpid()}"
    shutil.copy2(out, tmp)
    os.replace(tmp, target / f"{name}.so")
    shutil.rmtree(work, ignore_errors=True)
    return target / f"{name}.so"
