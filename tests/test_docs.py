"""The documentation's code runs: every ```python block of docs/*.md, page by page.

The blocks of one page run in order in one namespace (a page reads like a notebook), in a
temporary working directory. Blocks that include a file (``--8<-- "examples/..."``) are the
example scripts, run by tests/test_examples.py.
"""

import pathlib
import re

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
