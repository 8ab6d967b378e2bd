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
    assert err[0] == (
        f"deepc-casadi: error: --data {csv}: 4 columns per row (the header on line 1), "
        "expected the 4 input columns (--inputs) followed by at least one output column"
    )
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
    # a folder as --table failed only at the end, on the rename ("[Errno 21] Is a directory")
    folder = tmp_path / "adir"
    folder.mkdir()
    assert main(["train", "--quick", "--out", str(tmp_path), "--table", str(folder)]) == 2
    assert f"--table {str(folder)!r} is a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--quick", "--out", str(tmp_path), "--steps", "100"])
    assert "unrecognized arguments: --steps" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["demo", "export"])
def test_negative_seed_names_the_option(command, tmp_path, capsys):
    """numpy's own "expected non-negative integer" named neither --seed nor the value."""
    assert main([command, "--seed", "-3", "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "deepc-casadi: error: --seed must be a non-negative integer, got -3"
    with pytest.raises(ValueError, match="got -1"):
        run_demo(steps=20, out=tmp_path, seed=-1, quiet=True)


@pytest.mark.parametrize(
    "argv",
    [
        ["demo", "--steps", "200"],
        ["export"],
        ["compare", "--tuners", "fixed", "--quick"],
        ["sweep", "--quick"],
        ["sensitivity", "--param", "alpha", "--quick"],
        ["train", "--quick"],
    ],
)
def test_out_naming_a_file_fails_before_any_work(argv, tmp_path, capsys, monkeypatch):
    """``demo --out <file>`` ran all its closed loops, then ended on "[Errno 17] File
    exists"; every subcommand now refuses such an --out before building a controller."""
    import deepc_casadi.controller as controller

    def no_work(*args, **kwargs):
        raise AssertionError("a controller was built before --out was checked")

    monkeypatch.setattr(controller, "DeePC", no_work)
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    assert main([*argv, "--out", str(afile), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Errno" not in err
    assert f"{str(afile)!r} exists and is not a" in err
    assert afile.read_text() == "keep me"


def _csv_lines(tmp_path):
    rng = np.random.default_rng(0)
    w = rng.normal(size=(200, 4))
    return w, ["u1,u2,y1,y2"] + [",".join(f"{v:.6f}" for v in r) for r in w]


@pytest.mark.parametrize(
    "line, text, message",
    [
        # editor line numbers: the header is line 1, so data row k is on line k + 2
        (7, "0.1,,0.2,0.3", "line 7, column 2: missing value"),
        (9, "0.1,0.2,0.3", "line 9: 3 columns, expected 4 (as the header on line 1)"),
        (12, "0.1,0.2,abc,0.3", "line 12, column 3: 'abc' is not a finite number"),
        (50, "0.1,0.2,0.3,nan", "line 50, column 4: 'nan' is not a finite number"),
        (3, "0.1,0.2,0.3,0.4,0.5", "line 3: 5 columns, expected 4"),
    ],
)
def test_export_data_errors_name_file_line_and_expectation(line, text, message, tmp_path, capsys):
    """A missing value was reported as "row 5" (0-based, header not counted) by the
    controller, and a short row as numpy's bare "Some errors were detected !"."""
    _, lines = _csv_lines(tmp_path)
    lines[line - 1] = text
    csv = tmp_path / "bad.csv"
    csv.write_text("\n".join(lines) + "\n")
    argv = ["export", "--data", str(csv), "--inputs", "2", "--out", str(tmp_path / "c")]
    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"deepc-casadi: error: --data {csv}, {message}")
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "c").exists()


def test_export_data_reads_what_numpy_reads(tmp_path, capsys, monkeypatch):
    """Comments (np.savetxt's default '# ' header), blank lines and a header row are skipped;
    the numbers are the ones numpy.loadtxt reads from the same file."""
    import deepc_casadi.controller as controller

    w, lines = _csv_lines(tmp_path)
    lines[0] = "# u1,u2,y1,y2"
    lines.insert(5, "")
    lines[10] += "  # a note"
    csv = tmp_path / "ok.csv"
    csv.write_text("\n".join(lines) + "\n")
    seen = {}

    class Stop(Exception):
        pass

    def capture(u, y, **kwargs):
        seen["u"], seen["y"] = u, y
        raise Stop

    monkeypatch.setattr(controller, "DeePC", capture)
    from deepc_casadi.cli import run_export

    with pytest.raises(Stop):
        run_export(tmp_path / "c", data=str(csv), inputs=2, quiet=True)
    ref = np.loadtxt(csv, delimiter=",")
    assert ref.shape == (200, 4)
    np.testing.assert_array_equal(seen["u"], ref[:, :2])
    np.testing.assert_array_equal(seen["y"], ref[:, 2:])
    np.testing.assert_allclose(ref, w, atol=5e-7)


def test_version_is_the_package_version(capsys):
    from importlib.metadata import version

    import deepc_casadi

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out.strip()
    # one place: pyproject reads deepc_casadi.__version__, the installed metadata agrees
    assert (
        out
        == f"deepc-casadi {deepc_casadi.__version__}"
        == f"deepc-casadi {version('deepc-casadi')}"
    )


@pytest.mark.parametrize(
    "argv, message",
    [
        (["demo", "--solver", "proxqpp"], "--solver: unknown solver 'proxqpp'"),
        (["demo", "--steps", "3"], "--steps must be at least 10"),
        (["compare", "--solver", "proxqpp", "--tuners", "fixed"], "unknown solver 'proxqpp'"),
        (["compare", "--tuners", "nosuch"], "unknown tuner(s) nosuch"),
        (["compare", "--hunt-epochs", "0"], "--hunt-epochs must be a positive integer"),
        (["sweep", "--lambdas", "1,1,1"], "at least 3 distinct"),
        (
            ["sensitivity", "--param", "alpha", "--values", "0.1", "--sarsa-samples", "-1"],
            "at least 1",
        ),
        (["train", "--samples", "3"], "--samples must exceed"),
    ],
)
def test_no_output_folder_before_the_arguments_are_valid(argv, message, tmp_path, capsys):
    out = tmp_path / "never"
    assert main([*argv, "--out", str(out), "--quiet"]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_size_presets_have_one_name_each(tmp_path):
    """The default run's summary says preset 'default', --quick's says 'quick' (it said
    'quick' for the default and 'smoke' for --quick)."""
    from deepc_casadi.cli import _experiment_options, _parser

    for flags, size in (([], "default"), (["--quick"], "quick"), (["--full"], "full")):
        args = _parser().parse_args(["compare", *flags])
        args.argv = ["compare", *flags]
        assert _experiment_options(args, str(tmp_path)).size == size
    help_text = _parser()._subparsers._group_actions[0].choices["compare"].format_help()
    assert "smoke" not in help_text and "(seconds)" not in help_text


def test_export_defaults_to_settings_that_regulate(tmp_path, monkeypatch):
    """The exported controller's settings are the recommended ones (the paper's drift)."""
    import deepc_casadi.controller as controller
    from deepc_casadi.cli import run_export
    from deepc_casadi.presets import RECOMMENDED_LTI

    seen = {}

    class Stop(Exception):
        pass

    def capture(u, y, **kw):
        seen.update(kw)
        raise Stop

    monkeypatch.setattr(controller, "DeePC", capture)
    with pytest.raises(Stop):
        run_export(tmp_path / "c", quiet=True)
    assert seen == RECOMMENDED_LTI
