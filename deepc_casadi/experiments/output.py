"""Result files of the experiments: atomic CSV/Markdown/JSON/PNG writes and the figures.

Every file is written to a temporary name in the target folder and renamed over the final
name, so an interrupted run leaves either the previous file or none, never half of one.
Floats in CSV files are written as their shortest exact round-trip ``repr`` (at most 17
significant digits), so two runs with the same numbers give byte-identical files.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from ..fileio import atomic_savefig, atomic_write_bytes, atomic_write_text

__all__ = ["atomic_write", "write_csv", "read_csv", "write_json", "save_figure", "check_out_dir"]


def check_out_dir(path: str | os.PathLike) -> Path:
    """Create the output folder (clear ``ValueError`` when it cannot be used).

    Parameters
    ----------
    path : str or os.PathLike
        The folder; missing parents are created too, an existing folder is kept as it is.

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Raises
    ------
    ValueError
        If the folder cannot be created (e.g. a file of that name exists) or the current
        user cannot write into it.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"the output folder {str(out)!r} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot create the output folder {str(out)!r}: {exc.strerror}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ValueError(f"the output folder {str(out)!r} is not writable")
    return out


def atomic_write(path: str | os.PathLike, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``.

    :func:`deepc_casadi.fileio.atomic_write_text` / ``atomic_write_bytes``: the temporary
    file lies in the folder of ``path`` (so the rename is atomic) and is flushed to disk
    before the rename; on any error it is removed and the error re-raised, leaving a
    previous ``path`` untouched.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file, replaced if it exists. Its folder must exist.
    data : bytes or str
        Content; a ``str`` is encoded as UTF-8.

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as d:
    ...     atomic_write(pathlib.Path(d) / "a.txt", "λ_g = 0.03\\n").read_text(encoding="utf-8")
    'λ_g = 0.03\\n'
    """
    if isinstance(data, str):
        return atomic_write_text(path, data)
    return atomic_write_bytes(path, data)


def _cell(v) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if np.isfinite(v) else ("nan" if np.isnan(v) else str(float(v)))
    if isinstance(v, (np.integer,)):
        return str(int(v))
    return str(v)


def write_csv(path: str | os.PathLike, columns: Sequence[str], rows: Iterable[Sequence]) -> Path:
    """Write a CSV file atomically (header ``columns``, then ``rows``).

    Parameters
    ----------
    path : str or os.PathLike
        Destination file (its folder must exist).
    columns : sequence of str
        Header row.
    rows : iterable of sequence
        Data rows. Floats (Python or NumPy) are written as their exact round-trip ``repr``,
        non-finite ones as ``nan``, ``inf`` or ``-inf``; NumPy integers as integers;
        anything else with ``str``.

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> with tempfile.TemporaryDirectory() as d:
    ...     f = write_csv(pathlib.Path(d) / "t.csv", ["k", "x"], [[np.int64(0), 0.1]])
    ...     f.read_text()
    'k,x\\n0,0.1\\n'
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([_cell(v) for v in row])
    return atomic_write(path, buf.getvalue())


def read_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a CSV written by :func:`write_csv` into columns (numbers where they parse).

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file; its first row is the header.

    Returns
    -------
    dict of str to ndarray
        One entry per header name, in file order: a float array when every cell of the
        column parses as a float (``nan`` and ``inf`` included), an object array of the
        strings otherwise.

    Raises
    ------
    ValueError
        If the file is empty (no header).
    OSError
        If the file cannot be opened.
    """
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path} is empty")
    head, body = rows[0], rows[1:]
    out = {}
    for j, name in enumerate(head):
        col = [r[j] for r in body]
        try:
            out[name] = np.array([float(c) for c in col])
        except ValueError:
            out[name] = np.array(col, dtype=object)
    return out


def write_json(path: str | os.PathLike, obj) -> Path:
    """Write ``obj`` as indented JSON atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file (its folder must exist).
    obj : object
        JSON-serialisable data; keys are sorted, and values JSON does not know (NumPy
        scalars) are converted with ``float``. Non-finite floats are written as ``NaN`` /
        ``Infinity``, as Python's :mod:`json` does.

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Raises
    ------
    TypeError
        If a value is neither JSON-serialisable nor convertible with ``float``.
    """
    return atomic_write(path, json.dumps(obj, indent=2, sort_keys=True, default=float) + "\n")


def save_figure(fig, path: str | os.PathLike, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically and close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure; it is closed after rendering.
    path : str or os.PathLike
        Destination file (its folder must exist), written as PNG whatever its suffix.
    dpi : int, optional
        Resolution in dots per inch (default 110).

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.
    """
    import matplotlib.pyplot as plt

    try:
        return atomic_savefig(fig, path, format="png", dpi=dpi)
    finally:
        plt.close(fig)
