"""The README's Python example runs and does what its comments say."""

import pathlib
import re

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the example writes its figure into the working directory
    text = README.read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no python example"
    ns: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), ns)  # noqa: S102 - our own README
    assert ns["sol"].status == "solved"
    assert ns["res"].n_failed == 0
    assert abs(ns["res"].y_true[-100:]).max() < 0.01
    assert (tmp_path / "closed_loop.png").stat().st_size > 10_000
