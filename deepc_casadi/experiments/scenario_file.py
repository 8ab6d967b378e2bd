"""Scenarios from TOML files (``deepc-casadi compare --scenario my.toml``).

The file names the plant (its matrices, or a ``module:function`` that returns a
:class:`plants.Plant`), the data set, the evaluation noise and its change, the run, the
controller settings (a preset and any :class:`~deepc_casadi.DeePC` keyword) and the tuners'
training budgets. Every value is checked when the file is read; an error names the file and
the key. docs/custom_scenario.md walks through a file.

Examples
--------
>>> import tempfile, pathlib
>>> text = '''
... name = "double_integrator"
... steps = 300
... [plant]
... A = [[1.0, 0.1], [0.0, 1.0]]
... B = [[0.005], [0.1]]
... C = [[1.0, 0.0]]
... dt = 0.1
... [data]
... T = 200
... [noise]
... variance = 1e-6
... [controller]
... T_ini = 4
... horizon = 10
... '''
>>> with tempfile.TemporaryDirectory() as d:
...     path = pathlib.Path(d) / "s.toml"
...     _ = path.write_text(text)
...     sc = load_scenario(path)
>>> sc.name, sc.dt, sc.make_plant().ny
('double_integrator', 0.1, 1)
"""

from __future__ import annotations

import inspect
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .scenarios import Scenario

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["load_scenario", "ScenarioFileError"]

_PRESETS = ("paper", "recommended", "spring")
_TOP = {
    "name",
    "title",
    "steps",
    "control_start",
    "window",
    "reference",
    "x0",
    "plant",
    "data",
    "noise",
    "controller",
    "tuners",
    "budgets",
    "data_method",
    "blowup",
}
_PLANT_MATRICES = {"A", "B", "C", "D", "dt", "x0", "u_min", "u_max"}
_DATA = {"T", "variance", "excitation", "x0", "noise", "noise_variance"}
_NOISE = {"kind", "variance", "change_time", "change_factor"}
_TUNERS = {"actions", "settle", "hanke_ref", "hunt_x0_std", "hunt_steps"}
_SIZES = ("quick", "default", "full")


class ScenarioFileError(ValueError):
    """A scenario file that cannot be used; the message names the file and the key."""


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, key: str, msg: str) -> None:
        raise ScenarioFileError(f"{self.path}: {key}: {msg}")

    def table(self, doc: dict, key: str, allowed: set[str] | None) -> dict:
        v = doc.get(key, {})
        if not isinstance(v, dict):
            self.fail(key, f"must be a table ([{key}]), got {v!r}")
        if allowed is not None:
            unknown = sorted(set(v) - allowed)
            if unknown:
                self.fail(
                    f"{key}.{unknown[0]}",
                    f"unknown key; expected one of {', '.join(sorted(allowed))}",
                )
        return v

    def integer(self, value: Any, key: str, minimum: int = 1) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            self.fail(key, f"must be an integer >= {minimum}, got {value!r}")
        return int(value)

    def number(self, value: Any, key: str, positive: bool = True, zero: bool = False) -> float:
        ok = not isinstance(value, bool) and isinstance(value, int | float)
        ok = ok and math.isfinite(value) and (not positive or value > 0 or (zero and value == 0))
        if not ok:
            what = "a number >= 0" if zero else "a positive number" if positive else "a number"
            self.fail(key, f"must be {what}, got {value!r}")
        return float(value)

    def matrix(self, value: Any, key: str, ndim: int = 2) -> list:
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.ndim != ndim or arr.size == 0 or not np.all(np.isfinite(arr)):
            shape = "a list of rows of numbers" if ndim == 2 else "a list of numbers"
            self.fail(key, f"must be {shape} (finite), got {value!r}")
        return arr.tolist()


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read a scenario from a TOML file and check every value.

    Parameters
    ----------
    path : str or os.PathLike
        The file (docs/custom_scenario.md lists its keys).

    Returns
    -------
    Scenario
        The scenario; its plant is built once here to check the dimensions.

    Raises
    ------
    ScenarioFileError
        (a ``ValueError``) for a file that is missing, not TOML, has an unknown key or a
        value of the wrong kind; the message names the file and the key.
    """
    path = Path(path)
    rd = _Reader(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioFileError(f"{path}: cannot read the scenario file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioFileError(f"{path}: not valid TOML ({exc})") from None
    unknown = sorted(set(doc) - _TOP)
    if unknown:
        rd.fail(unknown[0], f"unknown key; expected one of {', '.join(sorted(_TOP))}")
    name = doc.get("name", path.stem)
    if not isinstance(name, str) or not name.strip() or any(c in name for c in "/\\,"):
        rd.fail("name", f"must be a non-empty string without / \\ or commas, got {name!r}")
    kw: dict[str, Any] = {"name": name}

    plant = _plant_section(rd, doc, kw)
    _run_section(rd, doc, kw, plant, name, path)
    _data_section(rd, doc, kw)
    _noise_section(rd, doc, kw)
    kw["controller"] = _controller(rd, rd.table(doc, "controller", None), plant)
    _tuners_section(rd, doc, kw, plant)
    _budgets_section(rd, doc, kw)

    sc = Scenario(**kw)
    need = sc.window + max(sc.control_start, int(sc.controller["T_ini"]))
    if sc.steps < need:
        rd.fail("steps", f"{sc.steps} is too short: a run needs at least {need} steps")
    return sc


def _plant_section(rd: _Reader, doc: dict, kw: dict):
    """``[plant]``: the plant (matrices or ``module:function``), built once to check it."""
    # plant
    pl = rd.table(doc, "plant", _PLANT_MATRICES | {"function"})
    if "function" in pl:
        extra = sorted(set(pl) - {"function"})
        if extra:
            rd.fail(f"plant.{extra[0]}", "give either plant.function or the matrices, not both")
        fn = pl["function"]
        if not isinstance(fn, str) or ":" not in fn:
            rd.fail("plant.function", f"must be 'module:function', got {fn!r}")
        kw["plant"] = fn
    elif pl:
        for k in ("A", "B", "C"):
            if k not in pl:
                rd.fail(f"plant.{k}", "missing (a matrix plant needs A, B, C and dt)")
        if "dt" not in pl:
            rd.fail("plant.dt", "missing (the sample time in seconds)")
        mats = {k: rd.matrix(pl[k], f"plant.{k}") for k in ("A", "B", "C", "D") if k in pl}
        mats["dt"] = rd.number(pl["dt"], "plant.dt")
        for k in ("x0", "u_min", "u_max"):
            if k in pl:
                mats[k] = rd.matrix(pl[k], f"plant.{k}", ndim=1)
        kw["plant"] = "matrices"
        kw["plant_matrices"] = mats
    else:
        rd.fail("plant", "missing: give [plant] A, B, C, dt or plant.function = 'module:function'")
    try:
        plant = Scenario(title="", data={}, data_noise=(), controller={}, noise=(), steps=1, **kw)
        plant = plant.make_plant()
    except (TypeError, ValueError) as exc:
        rd.fail("plant", str(exc))
    if not all(hasattr(plant, a) for a in ("step", "nx", "nu", "ny", "dt")):
        rd.fail("plant.function", f"returned {type(plant).__name__}, not a plants.Plant")
    kw["sample_time"] = float(plant.dt)

    return plant


def _run_section(rd: _Reader, doc: dict, kw: dict, plant, name: str, path: Path) -> None:
    """The run's keys: steps, control start, window, title, reference, x0."""
    # run
    kw["steps"] = rd.integer(doc.get("steps", 1000), "steps")
    kw["control_start"] = rd.integer(doc.get("control_start", 0), "control_start", 0)
    kw["window"] = rd.integer(doc.get("window", 40), "window")
    kw["title"] = str(doc.get("title", f"{name} (from {path.name})"))
    if "reference" in doc:
        ref = doc["reference"]
        if isinstance(ref, list):
            ref = rd.matrix(ref, "reference", ndim=1)
            if len(ref) != plant.ny:
                rd.fail("reference", f"needs {plant.ny} values (one per output), got {len(ref)}")
            kw["reference"] = tuple(ref)
        else:
            kw["reference"] = rd.number(ref, "reference", positive=False)
    if "x0" in doc:
        x0 = rd.matrix(doc["x0"], "x0", ndim=1)
        if len(x0) != plant.nx:
            rd.fail("x0", f"needs {plant.nx} values (one per state), got {len(x0)}")
        kw["x0"] = tuple(x0)


def _data_section(rd: _Reader, doc: dict, kw: dict) -> None:
    """``[data]``: the identification experiment and its noise."""
    # data
    data = rd.table(doc, "data", _DATA)
    d: dict[str, Any] = {"T": rd.integer(data.get("T", 600), "data.T", 2)}
    d["variance"] = rd.number(data.get("variance", 1e-3), "data.variance")
    exc_kind = data.get("excitation", "gaussian")
    if exc_kind not in ("gaussian", "uniform", "prbs"):
        rd.fail("data.excitation", f"must be gaussian, uniform or prbs, got {exc_kind!r}")
    d["excitation"] = exc_kind
    if "x0" in data:
        d["x0"] = tuple(rd.matrix(data["x0"], "data.x0", ndim=1))
    kw["data"] = d
    dn = data.get("noise", "gaussian")
    if dn not in ("gaussian", "uniform"):
        rd.fail("data.noise", f"must be gaussian or uniform, got {dn!r}")
    kw["data_noise"] = (dn, rd.number(data.get("noise_variance", 1e-6), "data.noise_variance"))


def _noise_section(rd: _Reader, doc: dict, kw: dict) -> None:
    """``[noise]``: the evaluation noise and its change."""
    # evaluation noise
    noise = rd.table(doc, "noise", _NOISE)
    nk = noise.get("kind", "gaussian")
    if nk not in ("gaussian", "uniform"):
        rd.fail("noise.kind", f"must be gaussian or uniform, got {nk!r}")
    var = rd.number(noise.get("variance", 1e-6), "noise.variance")
    change = noise.get("change_time")
    if change is not None:
        change = rd.number(change, "noise.change_time")
    kw["noise"] = (nk, var, change)
    kw["noise_factor"] = rd.number(noise.get("change_factor", 2.0), "noise.change_factor")


def _tuners_section(rd: _Reader, doc: dict, kw: dict, plant) -> None:
    """``[tuners]``: actions, settling rule, Hanke-Raus reference, DeePC-Hunt's start."""
    # tuners
    tu = rd.table(doc, "tuners", _TUNERS)
    if "actions" in tu:
        a = tu["actions"]
        if not (isinstance(a, list) and len(a) == 3):
            rd.fail("tuners.actions", f"must be [first, step, count], got {a!r}")
        kw["actions"] = (
            rd.number(a[0], "tuners.actions[0]"),
            rd.number(a[1], "tuners.actions[1]"),
            rd.integer(a[2], "tuners.actions[2]", 2),
        )
    if "settle" in tu:
        st = tu["settle"]
        if not (isinstance(st, list) and len(st) == 2 and st[0] in ("J", "Jrel", "y")):
            rd.fail("tuners.settle", f'must be ["J" | "Jrel" | "y", tolerance], got {st!r}')
        kw["settle"] = (st[0], rd.number(st[1], "tuners.settle[1]"))
    ref = tu.get("hanke_ref", [1.0] * plant.ny)
    ref = rd.matrix(ref, "tuners.hanke_ref", ndim=1)
    if len(ref) < plant.ny:
        rd.fail("tuners.hanke_ref", f"needs {plant.ny} values (one per output), got {len(ref)}")
    kw["hanke_ref"] = tuple(ref)
    if "hunt_x0_std" in tu:
        kw["hunt_x0_std"] = rd.number(tu["hunt_x0_std"], "tuners.hunt_x0_std", zero=True)
    if "hunt_steps" in tu:
        kw["hunt_steps"] = rd.integer(tu["hunt_steps"], "tuners.hunt_steps")


def _budgets_section(rd: _Reader, doc: dict, kw: dict) -> None:
    """``[budgets]`` and the top-level ``data_method`` and ``blowup``."""
    # budgets: a number for every size preset, or a table per preset
    budgets = {}
    for tname, b in rd.table(doc, "budgets", None).items():
        key = f"budgets.{tname}"
        if isinstance(b, dict):
            bad = sorted(set(b) - set(_SIZES))
            if bad:
                rd.fail(f"{key}.{bad[0]}", f"unknown size preset; expected {', '.join(_SIZES)}")
            budgets[tname] = {k: rd.integer(v, f"{key}.{k}") for k, v in b.items()}
        else:
            n = rd.integer(b, key)
            budgets[tname] = dict.fromkeys(_SIZES, n)
    kw["budgets"] = budgets
    if "data_method" in doc:
        from .scenarios import DATA_METHODS

        if doc["data_method"] not in DATA_METHODS:
            rd.fail("data_method", f"must be one of {', '.join(DATA_METHODS)}")
        kw["data_method"] = doc["data_method"]
    if "blowup" in doc:
        kw["blowup"] = rd.number(doc["blowup"], "blowup")


def _controller(rd: _Reader, table: dict, plant) -> dict:
    from ..controller import DeePC
    from ..presets import FIEDLER_SPRING, PAPER_LTI, RECOMMENDED_LTI

    table = dict(table)
    preset = table.pop("preset", "paper")
    presets = {"paper": PAPER_LTI, "recommended": RECOMMENDED_LTI, "spring": FIEDLER_SPRING}
    if preset not in presets:
        rd.fail("controller.preset", f"must be one of {', '.join(_PRESETS)}, got {preset!r}")
    allowed = set(inspect.signature(DeePC).parameters) - {"u_data", "y_data", "solver", "codegen"}
    for k in table:
        if k not in allowed:
            rd.fail(
                f"controller.{k}",
                f"not a DeePC setting; expected preset or one of {', '.join(sorted(allowed))}",
            )
    kw = dict(presets[preset], **table)
    for k in ("T_ini", "horizon"):
        kw[k] = rd.integer(kw.get(k), f"controller.{k}")
    for k in ("Q", "R"):
        v = kw.get(k)
        if isinstance(v, list):
            n = plant.ny if k == "Q" else plant.nu
            vals = rd.matrix(v, f"controller.{k}", ndim=1 if np.ndim(v) == 1 else 2)
            if np.ndim(vals) == 1 and len(vals) != n:
                rd.fail(f"controller.{k}", f"needs {n} weights, got {len(vals)}")
    for k in ("u_min", "u_max", "y_min", "y_max"):
        v = kw.get(k)
        n = plant.nu if k.startswith("u") else plant.ny
        if isinstance(v, list) and len(v) != n:
            rd.fail(f"controller.{k}", f"needs {n} values, got {len(v)}")
    kw["lambda_g"] = rd.number(kw.get("lambda_g"), "controller.lambda_g")
    return kw
