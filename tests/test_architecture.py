"""The layers of the package (docs/architecture.md) and their dependency direction, read from
the source: every import of every module (lazy and TYPE_CHECKING ones included) goes to a
layer at or below its own; the QP form is asked, never named (no ``form.kind ==`` outside
deepc_casadi/forms); the controller stays a short public API."""

from __future__ import annotations

import ast
import importlib
import pkgutil
import re
from pathlib import Path

import pytest

import deepc_casadi

PKG = Path(deepc_casadi.__file__).parent

#: layer of each module of deepc_casadi (a subpackage's modules share its entry)
LAYERS = {
    # foundations: no other module of the package below them
    "clock": 0,
    "concurrency": 0,  # the per-controller lock and the fork hooks
    "fileio": 0,
    "compiler": 0,  # the gcc optimisation-level policy shared by codegen and export
    "hankel": 0,
    "presets": 0,
    # numerics: the problem description, generated code, solvers, polish, checks, settings
    "validation": 1,  # reads the backends' option names
    "lowrank": 1,
    "codegen": 1,
    "settings": 1,
    "backends": 1,
    "polish": 1,
    "problem": 1,
    "checks": 1,
    "infeasibility": 1,  # the Farkas certificate of an infeasible window
    "tiny": 1,  # the active set of a tiny window from its ℓ1 limit
    # the QP forms (plug-ins): problem + checks only
    "forms": 2,
    # one step: parameters, records, the attempts
    "solution": 3,
    "parameters": 3,
    "step": 3,
    # the public API and what is built on one controller
    "controller": 4,
    "casadi_function": 4,
    "export": 4,
    "simulate": 4,
    "tuning": 4,
    "plotting": 4,
    "__init__": 4,
    "__main__": 5,
    # the paper's evaluation and the command line
    "experiments": 5,
    "cli": 5,
    "gym": 5,  # a scenario's closed loop as a Gymnasium environment (built on experiments)
}
#: packages outside the library's core
OUTSIDE = {"tuners", "plants"}
#: files still dispatching on the form's name, with the reason (delete once fixed)
KIND_PENDING = {"export.py": "the C export's templates (another helper's refactor)"}


def _modules() -> list[Path]:
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def _top(path: Path) -> str:
    rel = path.relative_to(PKG).with_suffix("")
    return rel.parts[0]


def _imports(path: Path, text: str | None = None) -> set[str]:
    """Top-level names of deepc_casadi modules (and outside packages) imported by ``path``
    (or by ``text`` read as if it were that file)."""
    tree = ast.parse(path.read_text(encoding="utf-8") if text is None else text)
    rel = path.relative_to(PKG).with_suffix("").parts
    pkg_parts = list(rel[:-1])
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                root = a.name.split(".")
                if root[0] == "deepc_casadi" and len(root) > 1:
                    found.add(root[1])
                elif root[0] in OUTSIDE:
                    found.add(root[0])
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                root = (node.module or "").split(".")
                if root[0] == "deepc_casadi":
                    found |= {root[1]} if len(root) > 1 else {a.name for a in node.names}
                elif root[0] in OUTSIDE:
                    found.add(root[0])
                continue
            base = pkg_parts[: len(pkg_parts) - (node.level - 1)]
            target = base + (node.module.split(".") if node.module else [])
            if target:
                found.add(target[0])
            else:  # "from . import x" in the package root (x a module, not a name of __init__)
                found |= {a.name for a in node.names if _is_module(PKG / a.name)}
    return found


def _is_module(path: Path) -> bool:
    return path.with_suffix(".py").exists() or (path / "__init__.py").exists()


def test_every_module_has_a_layer():
    missing = sorted({_top(p) for p in _modules()} - set(LAYERS))
    assert not missing, f"give these modules a layer in LAYERS: {missing}"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PKG)))
def test_imports_go_down_the_layers(path):
    own = LAYERS[_top(path)]
    core = own < 5
    for name in sorted(_imports(path)):
        if name in OUTSIDE:
            assert not core, f"{path.name}: the core never imports {name}"
            continue
        assert name in LAYERS, f"{path.name} imports an unknown module {name}"
        assert LAYERS[name] <= own, (
            f"{path.relative_to(PKG)} (layer {own}) imports {name} (layer {LAYERS[name]})"
        )


def test_forms_do_not_know_their_callers():
    for path in (PKG / "forms").glob("*.py"):
        got = _imports(path) & {"controller", "step", "casadi_function", "export", "simulate"}
        assert not got, f"forms/{path.name} imports {sorted(got)}"


def test_the_layer_check_can_fail():
    """The parser sees relative, absolute and lazy imports (here as if in checks.py, layer 1,
    and in forms/base.py)."""
    text = "from .controller import DeePC\ndef f():\n    from . import step\nimport plants\n"
    assert _imports(PKG / "checks.py", text) == {"controller", "step", "plants"}
    assert _imports(PKG / "forms" / "base.py", "from ..controller import DeePC\n") == {"controller"}
    assert _imports(PKG / "forms" / "base.py", "from .base import QPForm\n") == {"forms"}


def test_no_dispatch_on_the_form_name_outside_the_forms_package():
    pattern = re.compile(r"\bform\.kind\s*[!=]=|\bkind\s*[!=]=\s*[\"'](l1_dual|reduced)[\"']")
    hits = {}
    for path in _modules():
        if "forms" in path.relative_to(PKG).parts:
            continue
        lines = [
            n
            for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
            if pattern.search(line.split("#")[0])
        ]
        if lines:
            hits[str(path.relative_to(PKG))] = lines
    unexpected = {k: v for k, v in hits.items() if k not in KIND_PENDING}
    assert not unexpected, f"the form is asked, not named: {unexpected}"
    fixed = set(KIND_PENDING) - set(hits)
    assert not fixed, f"fixed, delete from KIND_PENDING: {sorted(fixed)}"


def test_the_controller_is_a_short_public_api():
    src = (PKG / "controller.py").read_text(encoding="utf-8")
    assert len(src.splitlines()) <= 600
    assert "DESIGN" not in src  # a file outside the repository


OWNED = [
    "controller.py",
    "step.py",
    "checks.py",
    "settings.py",
    "solution.py",
    "parameters.py",
    "problem.py",
    "casadi_function.py",
    "polish.py",
    "forms/base.py",
    "forms/l1_dual.py",
    "forms/reduced_primal.py",
    "forms/__init__.py",
]


@pytest.mark.parametrize("name", OWNED)
def test_no_function_over_100_lines(name):
    tree = ast.parse((PKG / name).read_text(encoding="utf-8"))
    long = [
        (n.name, n.end_lineno - n.lineno + 1)
        for n in ast.walk(tree)
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
        and n.end_lineno - n.lineno + 1 > 100
    ]
    assert not long, f"{name}: {long}"


def test_each_layer_imports():
    for info in pkgutil.walk_packages(deepc_casadi.__path__, "deepc_casadi."):
        if not info.name.endswith("__main__"):
            importlib.import_module(info.name)
