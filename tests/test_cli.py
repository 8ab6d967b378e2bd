"""The console script's demo: runs, writes a decodable PNG, reports sane numbers."""

import matplotlib.image as mpimg
import numpy as np
import pytest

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


def test_export_from_csv_data(tmp_path, capsys):
    from plants import GaussianNoise, collect_data, paper_lti

    u, y = collect_data(paper_lti(), T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=3)
    csv = tmp_path / "data.csv"
    np.savetxt(csv, np.hstack([u, y]), delimiter=",", header="u1,u2,y1,y2", comments="")
    out = tmp_path / "c"
    assert (
        main(
            [
                "export",
                "--out",
                str(out),
                "--data",
                str(csv),
                "--inputs",
                "2",
                "--preset",
                "recommended",
                "--name",
                "ctl",
            ]
        )
        == 0
    )
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "Makefile",
        "README.md",
        "ctl_data.c",
        "ctl_data.h",
        "ctl_structure.h",
        "main.c",
    ]
    assert "reduced QP" in capsys.readouterr().out
    # wrong column count and a missing --inputs give one clear line each
    assert main(["export", "--out", str(out), "--data", str(csv), "--inputs", "4"]) == 2
    assert main(["export", "--out", str(out), "--data", str(csv)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("deepc-casadi: error: --data") and "shape" in err[0]
    assert err[1] == (
        "deepc-casadi: error: --inputs M (the number of input columns) is needed with --data"
    )


def test_export_with_a_solver_writes_deepc_step(tmp_path, capsys):
    out = tmp_path / "ctl"
    assert main(["export", "--out", str(out), "--solver", "daqp", "--quiet"]) == 0
    header = (out / "deepc.h").read_text()
    assert "int deepc_step(const double" in header
    assert (out / "Makefile").exists() and (out / "main.c").exists()
    # a refused combination is one clear line
    bad = ["export", "--out", str(tmp_path / "x"), "--solver", "qrqp", "--quiet"]
    assert main(bad) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("deepc-casadi: error:") and len(err.splitlines()) == 1


def test_training_arguments_are_checked(tmp_path, capsys):
    """``train --table X.json`` would have its table replaced by the run's metadata (also
    X.json); ``--samples 0`` used to fall back silently to the default, ``sensitivity
    --sarsa-samples -5`` to 45; ``--steps``/``--seeds`` meant nothing to ``train``."""
    table = tmp_path / "t.json"
    assert main(["train", "--quick", "--out", str(tmp_path), "--table", str(table)]) == 2
    assert "does not end in .json" in capsys.readouterr().err
    assert not table.exists()
    assert main(["train", "--quick", "--out", str(tmp_path), "--samples", "0"]) == 2
    assert "--samples must exceed" in capsys.readouterr().err
    bad = ["sensitivity", "--param", "alpha", "--quick", "--out", str(tmp_path)]
    assert main([*bad, "--sarsa-samples", "-5"]) == 2
    assert "--sarsa-samples must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--quick", "--out", str(tmp_path), "--steps", "100"])
    assert "unrecognized arguments: --steps" in capsys.readouterr().err
