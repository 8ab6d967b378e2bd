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
    "kkt_update": 1,  # KKT solves bordered from a nearby factored active set
    "problem": 1,
    "general": 1,  # the general problem's terms: user terms, the primal writer, term checks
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
    "online": 4,  # new data for a running controller (update_data)
    "casadi_function": 4,
    "data_function": 4,  # to_function(data="inputs"): the data as Function inputs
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


def _form_kinds() -> set[str]:
    from deepc_casadi.forms import FORMS

    return {f.kind for f in FORMS.values()}


def _names_a_form(node: ast.AST) -> bool:
    """``form`` / ``x.form`` / ``x._form`` (the object whose ``kind`` would be compared)."""
    if isinstance(node, ast.Name):
        return node.id.lstrip("_") == "form"
    return isinstance(node, ast.Attribute) and node.attr.lstrip("_") == "form"


def _form_dispatch(text: str) -> list[int]:
    """Lines of ``text`` that branch on the QP form's identity: a comparison with
    ``<form>.kind`` or with a registered form's kind string, or ``isinstance`` with a form
    class."""
    kinds = _form_kinds()
    classes = {"QPForm", "L1Dual", "ReducedPrimal"}
    lines = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Compare):
            for side in (node.left, *node.comparators):
                if isinstance(side, ast.Attribute) and side.attr == "kind":
                    if _names_a_form(side.value):
                        lines.add(node.lineno)
                elems = side.elts if isinstance(side, (ast.Tuple, ast.List, ast.Set)) else [side]
                if any(isinstance(e, ast.Constant) and e.value in kinds for e in elems):
                    lines.add(node.lineno)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in {"isinstance", "issubclass"}
            and len(node.args) == 2
        ):
            target = node.args[1]
            elems = target.elts if isinstance(target, ast.Tuple) else [target]
            names = {e.id if isinstance(e, ast.Name) else getattr(e, "attr", "") for e in elems}
            if names & classes:
                lines.add(node.lineno)
    return sorted(lines)


def test_the_form_dispatch_check_can_fail():
    text = (
        "if ctrl.form.kind == 'reduced':\n    pass\n"
        "x = 1 if self._form.kind != k else 2\n"
        "y = kind in ('l1_dual', 'other')\n"
        "z = isinstance(f, forms.ReducedPrimal)\n"
        "ok = spec.kind == 'l1' or noise.kind == 'gaussian'\n"
    )
    assert _form_dispatch(text) == [1, 3, 4, 5]


def test_no_dispatch_on_the_form_name_outside_the_forms_package():
    hits = {}
    for path in _modules():
        if "forms" in path.relative_to(PKG).parts:
            continue
        lines = _form_dispatch(path.read_text(encoding="utf-8"))
        if lines:
            hits[str(path.relative_to(PKG))] = lines
    assert not hits, f"the form is asked, not named: {hits}"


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
    "forms/full_primal.py",
    "forms/__init__.py",
    "general.py",
]


@pytest.mark.parametrize("name", OWNED)
def test_no_function_over_100_lines(name):
    """The step's modules: no function over 100 lines, docstring included."""
    tree = ast.parse((PKG / name).read_text(encoding="utf-8"))
    long = [
        (n.name, n.end_lineno - n.lineno + 1)
        for n in ast.walk(tree)
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
        and n.end_lineno - n.lineno + 1 > 100
    ]
    assert not long, f"{name}: {long}"


#: functions of the library still over 100 lines of code, with the reason (delete once split)
LONG_PENDING: dict[str, str] = {}
MAX_CODE_LINES = 100


def _code_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of ``fn`` from ``def`` to its end, its docstring not counted (a numpydoc
    docstring lists every parameter: documentation, not steps to split)."""
    total = fn.end_lineno - fn.lineno + 1
    first = fn.body[0] if fn.body else None
    if (
        isinstance(first, ast.Expr)
        and isinstance(first.value, ast.Constant)
        and isinstance(first.value.value, str)
    ):
        total -= first.end_lineno - first.lineno + 1
    return total


def _long_functions(text: str) -> dict[str, int]:
    return {
        n.name: _code_lines(n)
        for n in ast.walk(ast.parse(text))
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
        and _code_lines(n) > MAX_CODE_LINES
    }


def test_the_function_length_check_can_fail():
    body = "".join(f"    x{k} = {k}\n" for k in range(100))  # with the def: 101 lines
    assert _long_functions("def f():\n" + body) == {"f": 101}
    doc = '    """A docstring\n' + "    text\n" * 50 + '    """\n'
    assert _long_functions("def f():\n" + doc + body[: body.index("    x99")]) == {}
    nested = "class C:\n    def g(self):\n" + body.replace("    ", "        ")
    assert _long_functions(nested) == {"g": 101}


def test_no_function_in_the_library_over_100_lines_of_code():
    found = {}
    for path in _modules():
        rel = path.relative_to(PKG).as_posix()
        for name, n in _long_functions(path.read_text(encoding="utf-8")).items():
            found[f"{rel}::{name}"] = n
    unexpected = {k: v for k, v in found.items() if k not in LONG_PENDING}
    assert not unexpected, f"split these into named steps: {unexpected}"
    fixed = set(LONG_PENDING) - set(found)
    assert not fixed, f"now short, delete from LONG_PENDING: {sorted(fixed)}"


def test_each_layer_imports():
    for info in pkgutil.walk_packages(deepc_casadi.__path__, "deepc_casadi."):
        if not info.name.endswith("__main__"):
            importlib.import_module(info.name)


ROOT = PKG.parent


def _layer_table() -> dict[str, int]:
    """Module -> layer as docs/architecture.md's table states it (backticked names of the
    second column; ``forms/ (base, ...)`` counts as ``forms``)."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    table = text.split("## Layers", 1)[1].split("\n## ", 1)[0]
    out = {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not cells[0][:1].isdigit():
            continue
        column = re.sub(r"\([^)]*\)", "", cells[1])  # a package's modules in parentheses
        for name in re.findall(r"`([^`]+)`", column):
            out[name.rstrip("/")] = int(cells[0].split()[0])
    return out


def test_the_architecture_page_states_the_layer_map():
    assert _layer_table() == LAYERS


def test_the_readme_layout_names_every_module():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    layout = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    tops = {_top(p) for p in _modules()} - {"__init__", "__main__"}
    named = {t for t in tops if re.search(rf"\b{re.escape(t)}(\.py|/)", layout)}
    assert tops == named, f"missing from the README's layout: {sorted(tops - named)}"
    tuners = {p.stem for p in (ROOT / "tuners").glob("*.py")} - {"__init__"}
    missing = [t for t in sorted(tuners) if f"{t}.py" not in layout]
    assert not missing, f"tuners missing from the README's layout: {missing}"
