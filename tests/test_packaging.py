"""``python -m build`` gives an sdist and a wheel that pass ``twine check`` and carry the
whole library (the version from ``deepc_casadi.__version__``)."""

from __future__ import annotations

import pathlib
import shutil
import subprocess
import sys
import tarfile
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_sdist_and_wheel_build_and_pass_twine_check(tmp_path):
    pytest.importorskip("build")
    pytest.importorskip("twine")
    import deepc_casadi

    # a copy of the sources: the build's scratch folders stay out of the work tree
    src = tmp_path / "src"
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(".git", "site", "build", "dist", "*.egg-info", "results"),
    )
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "build", "--outdir", str(dist), str(src)],
        check=True,
        capture_output=True,
        timeout=600,
    )
    v = deepc_casadi.__version__
    wheel = dist / f"deepc_casadi-{v}-py3-none-any.whl"
    sdist = dist / f"deepc_casadi-{v}.tar.gz"
    assert wheel.is_file() and sdist.is_file()
    check = subprocess.run(
        [sys.executable, "-m", "twine", "check", "--strict", str(wheel), str(sdist)],
        capture_output=True,
        text=True,
    )
    assert check.returncode == 0, check.stdout + check.stderr
    names = set(zipfile.ZipFile(wheel).namelist())
    for module in (
        "deepc_casadi/controller.py",
        "deepc_casadi/gym.py",
        "deepc_casadi/experiments/registry.py",
        "plants/systems.py",
        "tuners/sarsa.py",
    ):
        assert module in names, module
    meta = zipfile.ZipFile(wheel).read(f"deepc_casadi-{v}.dist-info/METADATA").decode()
    assert f"Version: {v}" in meta and "Provides-Extra: gym" in meta
    with tarfile.open(sdist) as tar:
        assert f"deepc_casadi-{v}/pyproject.toml" in tar.getnames()
