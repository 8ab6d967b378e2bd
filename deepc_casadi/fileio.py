"""Atomic file writes: a reader sees the old file or the complete new one, never a part.

Each writer fills a temporary file in the destination's folder (same file system, so the
final ``os.replace`` is an atomic rename), flushes it to disk, renames it over the
destination and syncs the folder. If anything fails before the rename the destination is
untouched and the temporary file is removed. Concurrent writers of the same path each use
their own temporary file; the last rename wins and the file is always one complete version.

No writer follows a symlink at the destination: the rename replaces the link itself, so a
link planted where a file will be written (``demo.png -> ~/.bashrc``) never redirects the
write to its target. The temporary file is created exclusively (``mkstemp``, mode 0600).

Examples
--------
>>> import os, tempfile
>>> from deepc_casadi.fileio import atomic_open, atomic_write_text
>>> d = tempfile.mkdtemp()
>>> p = atomic_write_text(os.path.join(d, "a.txt"), "hello\\n")
>>> open(p).read()
'hello\\n'
>>> with atomic_open(os.path.join(d, "r.csv"), "w", newline="") as f:
...     _ = f.write("t,y\\n0,1.5\\n")
>>> open(os.path.join(d, "r.csv")).read()
't,y\\n0,1.5\\n'
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

__all__ = [
    "atomic_copy",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "current_umask",
    "sha256_file",
]


def current_umask() -> int:
    """The process's umask now, read without changing it where the OS allows.

    Linux shows it in ``/proc/self/status``; elsewhere it is read by setting and restoring
    it (for an instant the process-wide umask is 0o022).

    Returns
    -------
    int
        The umask, e.g. ``0o022``.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


def _fsync_dir(folder: str) -> None:
    # the rename itself is durable only once the folder entry is on disk (POSIX only)
    if os.name != "posix":
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike,
    mode: str = "w",
    *,
    encoding: str | None = "utf-8",
    newline: str | None = None,
    fsync: bool = True,
) -> Iterator[IO]:
    """Open a temporary file that replaces ``path`` when the ``with`` block ends normally.

    Parameters
    ----------
    path : str or PathLike
        Destination. Its folder must exist.
    mode : {"w", "wb"}
        Text or binary.
    encoding, newline : str, optional
        As for :func:`open` in text mode (ignored for ``"wb"``).
    fsync : bool
        Flush the file and its folder to disk (default; turn off only for scratch files).

    Yields
    ------
    file object
        Write to it; on an exception inside the block the destination is left as it was.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    dest = os.path.abspath(os.fspath(path))
    folder, base = os.path.split(dest)
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"folder of {os.fspath(path)!r} does not exist: {folder!r}")
    fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=".tmp", dir=folder)
    try:
        kw = {} if mode == "wb" else {"encoding": encoding, "newline": newline}
        with os.fdopen(fd, mode, **kw) as f:
            yield f
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        # mkstemp creates files 0600; a finished file gets 0666 minus the umask
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, dest)
    except BaseException:
        # also on KeyboardInterrupt: never leave a half-written temporary behind
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise
    if fsync:
        _fsync_dir(folder)


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_open`); returns the path.

    Parameters
    ----------
    path : str or PathLike
        Destination; its folder must exist.
    data : bytes, bytearray or memoryview
        The new content.
    fsync : bool
        Flush the file and its folder to disk (default True).

    Returns
    -------
    Path
        ``path`` as a :class:`pathlib.Path`.

    Raises
    ------
    TypeError
        If ``data`` is not bytes-like.
    FileNotFoundError
        If the folder of ``path`` does not exist.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"data must be bytes, got {type(data).__name__}")
    with atomic_open(path, "wb", fsync=fsync) as f:
        f.write(data)
    return Path(path)


def atomic_write_text(
    path: str | os.PathLike,
    text: str,
    *,
    encoding: str = "utf-8",
    newline: str | None = None,
    fsync: bool = True,
) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_open`); returns the path.

    Parameters
    ----------
    path : str or PathLike
        Destination; its folder must exist.
    text : str
        The new content.
    encoding : str
        Text encoding (default ``"utf-8"``).
    newline : str, optional
        As for :func:`open`: None translates ``"\\n"`` to the platform's line ending,
        ``""`` writes the text unchanged.
    fsync : bool
        Flush the file and its folder to disk (default True).

    Returns
    -------
    Path
        ``path`` as a :class:`pathlib.Path`.

    Raises
    ------
    TypeError
        If ``text`` is not a str.
    FileNotFoundError
        If the folder of ``path`` does not exist.
    """
    if not isinstance(text, str):
        raise TypeError(f"text must be a str, got {type(text).__name__}")
    with atomic_open(path, "w", encoding=encoding, newline=newline, fsync=fsync) as f:
        f.write(text)
    return Path(path)


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's content (to record in a manifest and check on load).

    Parameters
    ----------
    path : str or PathLike
        The file, read in chunks of 1 MiB.

    Returns
    -------
    str
        The 64-character lowercase hex digest.
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def atomic_copy(src: str | os.PathLike, dst: str | os.PathLike, *, fsync: bool = True) -> Path:
    """Copy the content of ``src`` to ``dst`` atomically (see :func:`atomic_open`).

    Unlike :func:`shutil.copy2`, a symlink at ``dst`` is replaced, not written through.

    Parameters
    ----------
    src : str or PathLike
        The file to copy (read in chunks).
    dst : str or PathLike
        Destination; its folder must exist. It gets mode 0666 minus the umask.
    fsync : bool
        Flush the file and its folder to disk (default True).

    Returns
    -------
    Path
        ``dst`` as a :class:`pathlib.Path`.
    """
    with open(src, "rb") as fin, atomic_open(dst, "wb", fsync=fsync) as fout:
        shutil.copyfileobj(fin, fout, 1 << 20)
    return Path(dst)


def atomic_savefig(fig, path: str | os.PathLike, **kwargs) -> Path:
    """Save a matplotlib figure atomically (rendered in memory, then :func:`atomic_write_bytes`).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (left open).
    path : str or PathLike
        Destination; its folder must exist. The format follows the suffix, as for
        ``Figure.savefig``, unless ``format=`` is given.
    **kwargs
        Passed to ``Figure.savefig`` (``dpi``, ``format``, ...).

    Returns
    -------
    Path
        ``path`` as a :class:`pathlib.Path`.
    """
    import io

    buf = io.BytesIO()
    fmt = kwargs.pop("format", None) or (Path(path).suffix.lstrip(".").lower() or "png")
    fig.savefig(buf, format=fmt, **kwargs)
    return atomic_write_bytes(path, buf.getvalue())
