"""The documentation's code runs: every ```python block of docs/*.md, page by page.

The blocks of one page run in order in one namespace (a page reads like a notebook), in a
temporary working directory. Blocks that include a file (``--8<-- "examples/..."``) are the
example scripts, run by tests/test_examples.py.
"""

import pathlib
import re
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
BLOCK = re.compile(r"^```python[^\n]*\n(.*?)^```", flags=re.S | re.M)
SNIPPET = re.compile(r'^--8<-- "([^"]+)"\s*$', flags=re.M)


def python_blocks(page: pathlib.Path) -> list[str]:
    return BLOCK.findall(page.read_text(encoding="utf-8"))


def inline_blocks(page: pathlib.Path) -> list[str]:
    return [b for b in python_blocks(page) if not SNIPPET.search(b)]


PAGES = sorted(p for p in DOCS.glob("*.md") if inline_blocks(p))


def test_block_extraction_sees_the_pages():
    # guards the regex: these pages are known to carry runnable examples
    names = {p.name for p in PAGES}
    assert {"getting_started.md", "export.md", "custom_tuner.md"} <= names


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_page_code_runs(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    ns: dict = {"__name__": f"docs_{page.stem}"}
    for k, block in enumerate(inline_blocks(page)):
        code = compile(block, f"{page.name} [python block {k}]", "exec")
        exec(code, ns)  # noqa: S102 - our own documentation


def test_included_files_exist_and_are_examples():
    included = [
        name
        for page in DOCS.glob("*.md")
        for b in python_blocks(page)
        for name in SNIPPET.findall(b)
    ]
    assert included, "no page includes an example script"
    for name in included:
        assert (ROOT / name).is_file(), f"{name} is included in the docs but does not exist"
        assert name.startswith("examples/"), f"{name}: only examples/ scripts are run by tests"


# ---------------------------------------------------------------- numpydoc docstrings

# Checked for every public name (each module's ``__all__``, where it is defined, and the
# public methods and properties of its classes): a docstring exists (GL08), every parameter
# is documented (PR01; for a dataclass its Attributes count) and no unknown one is (PR02),
# and a function that returns a value has a Returns section (RT01).
CHECKS = {"GL08", "PR01", "PR02", "RT01"}

# Known gaps in modules that were being edited elsewhere when this check was added. Fix the
# docstring, then delete its line: the test fails on a listed entry that passes, too.
PENDING: set[tuple[str, str]] = set()


def _modules():
    import importlib
    import pkgutil

    for pkg in ("deepc_casadi", "plants", "tuners"):
        mod = importlib.import_module(pkg)
        yield mod
        for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
            if not info.name.endswith("__main__"):
                yield importlib.import_module(info.name)


def _public_objects():
    import inspect

    for mod in _modules():
        for name in getattr(mod, "__all__", []):
            obj = getattr(mod, name)
            if getattr(obj, "__module__", None) != mod.__name__:
                continue  # a re-export, audited where it is defined
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                continue  # constants carry attribute docstrings, not numpydoc sections
            yield f"{mod.__name__}.{name}", obj
            if inspect.isclass(obj):
                for attr, v in vars(obj).items():
                    if attr.startswith("_"):
                        continue
                    v = v.__func__ if isinstance(v, (staticmethod, classmethod)) else v
                    if inspect.isfunction(v) or isinstance(v, property):
                        yield f"{mod.__name__}.{name}.{attr}", v


def _documented_fields(obj) -> set[str]:
    import inspect

    from numpydoc.docscrape import NumpyDocString

    doc = NumpyDocString(inspect.getdoc(obj) or "")
    return {
        n.strip()
        for section in ("Parameters", "Attributes", "Other Parameters")
        for prm in doc[section]
        for n in prm.name.split(",")
    }


def docstring_problems() -> dict[tuple[str, str], str]:
    import dataclasses
    import inspect

    from numpydoc.validate import validate

    found = {}
    for path, obj in _public_objects():
        for code, msg in validate(path)["errors"]:
            if code not in CHECKS:
                continue
            if code == "PR01":
                missing = set(re.findall(r"'([^']+)'", msg))
                missing = {n for n in missing if not n.startswith("*")}  # Protocol's *args
                if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
                    missing -= _documented_fields(obj)
                if not missing:
                    continue
                msg = f"parameters {sorted(missing)} not documented"
            found[(path, code)] = msg
    return found


def test_public_names_have_numpydoc_docstrings():
    found = docstring_problems()
    new = {k: v for k, v in found.items() if k not in PENDING}
    assert not new, "docstring problems:\n" + "\n".join(
        f"{p} {c}: {m}" for (p, c), m in new.items()
    )
    fixed = PENDING - set(found)
    assert not fixed, f"fixed, delete from PENDING in tests/test_docs.py: {sorted(fixed)}"


def test_docstring_check_can_fail(tmp_path, monkeypatch):
    # the checker itself: a function with an undocumented parameter and no Returns is caught
    from numpydoc.validate import validate

    (tmp_path / "_docs_probe.py").write_text('def f(x):\n    """Summary."""\n    return x\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        codes = {c for c, _ in validate("_docs_probe.f")["errors"]}
    finally:
        sys.modules.pop("_docs_probe", None)
    assert {"PR01", "RT01"} <= codes


def test_core_and_tuner_docstring_examples_run():
    # the Examples sections of deepc_casadi's and tuners' modules (plants: test_plants.py)
    import doctest
    import importlib
    import pkgutil

    import deepc_casadi
    import tuners

    names = ["deepc_casadi"]
    names += [
        f"deepc_casadi.{m.name}"
        for m in pkgutil.walk_packages(deepc_casadi.__path__)
        if not m.name.endswith("__main__")  # importing it runs the CLI
    ]
    names += [f"tuners.{m.name}" for m in pkgutil.walk_packages(tuners.__path__)]
    attempted = 0
    flags = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS
    for name in names:
        result = doctest.testmod(importlib.import_module(name), optionflags=flags)
        assert result.failed == 0, f"doctest failures in {name}"
        attempted += result.attempted
    assert attempted > 50  # the examples were found
