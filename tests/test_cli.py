"""The console script's demo: runs, writes a decodable PNG, reports sane numbers."""

import matplotlib.image as mpimg
import numpy as np

from deepc_casadi.cli import main, run_demo


def test_demo_writes_plot_and_table(tmp_path, capsys):
    rows = run_demo(steps=60, out=tmp_path, quiet=True)
    img = mpimg.imread(tmp_path / "demo.png")
    assert img.ndim == 3 and img.shape[0] > 100
    names = [r["controller"] for r in rows]
    assert names[0].startswith("open loop") and len(rows) == 3
    for r in rows[1:]:
        assert r["failed"] == 0 and np.isfinite(r["solve_ms"])
    # the recommended setting regulates better than doing nothing on this offset
    assert rows[2]["rmse_y"] < rows[0]["rmse_y"]


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["demo", "--steps", "3", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("deepc-casadi: error: --steps must be at least 10")
