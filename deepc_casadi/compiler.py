"""The gcc optimisation level of generated C: one policy for the cache build and the export.

gcc's optimiser is superlinear on long straight-line code: -O2 takes 9 s on the 0.5 MB of C
of a dense projection Hessian (-O1 14 s under load), -O0 1.5 s for ~20 µs per call. The
ℓ2 forms' 190 kB take 0.9 s at -O0 and 1.1 s at -O1 for 10.7 against 2.4 µs per call
(8 µs of a 0.12 ms step), so the middle sizes get -O1. Constant tables (the sparse Jacobian
of large affine data, problem.py) compile fast at any level and are not counted: the
spring's 1.3 MB, nearly all numbers, take 2 s at -O2 for 36 µs per call (-O0: 3x slower).

An exported controller is compiled once and then runs for its whole life, so it is built one
level higher than the cache build of the same code (and never at -O0).
"""

from __future__ import annotations

import re

__all__ = ["LARGE_SOURCE", "HUGE_SOURCE", "OPT_POLICY", "code_size", "opt_level"]

LARGE_SOURCE = 150_000
HUGE_SOURCE = 300_000
#: part of the code-generation cache key: a change of the levels rebuilds the entries
OPT_POLICY = f"-O2<={LARGE_SOURCE}<-O1<={HUGE_SOURCE}<-O0 (code without tables)"
_LEVELS = ("-O0", "-O1", "-O2")
_TABLE = re.compile(r"static const casadi_(?:real|int) \w+\[\d+\] =\s*\{[^}]*\};")


def code_size(source: str) -> int:
    """Characters of C source outside its constant tables.

    Parameters
    ----------
    source : str
        CasADi-generated C.

    Returns
    -------
    int
    """
    return len(source) - sum(len(t) for t in _TABLE.findall(source))


def opt_level(source_size: int, *, exported: bool = False) -> str:
    """The gcc ``-O`` flag for generated code of ``source_size`` characters (:func:`code_size`).

    Parameters
    ----------
    source_size : int
        Characters of the generated code outside its constant tables.
    exported : bool
        True for an exported controller (built once, run long): one level higher.

    Returns
    -------
    str
        ``"-O0"``, ``"-O1"`` or ``"-O2"``.
    """
    level = 0 if source_size > HUGE_SOURCE else 1 if source_size > LARGE_SOURCE else 2
    return _LEVELS[min(level + int(exported), 2)]
