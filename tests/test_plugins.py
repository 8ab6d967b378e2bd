"""Tuners from outside the library in ``compare``: the registry, ``--tuner module:factory``
and the ``deepc_casadi.tuners`` entry points of an installed package."""

from __future__ import annotations

import csv
import textwrap

import numpy as np
import pytest

from deepc_casadi.cli import main
from deepc_casadi.experiments import registry
from deepc_casadi.experiments.registry import BUILTIN, TunerEntry, resolve_tuner

FAST = ["--quick", "--quiet", "--steps", "100", "--seeds", "1"]

TOY = '''
"""A third-party tuner package: a constant λ_g found by a toy training."""

from deepc_casadi.experiments.registry import TunerEntry

TRAINED = []


class Halving:
    """λ_g halves at every step from the trained start value (a visible, checkable rule)."""

    def __init__(self, start):
        self.start = start
        self.lam = start

    def reset(self):
        self.lam = self.start

    def propose(self, t, history):
        self.lam = max(self.lam / 2.0, 1e-3)
        return self.lam

    def observe(self, t, history):
        pass


def fit(ctx):
    TRAINED.append(ctx.budget)
    return {"lambda_g": 0.5 * ctx.budget}


def build(ctx):
    return Halving(ctx.info["lambda_g"])


ENTRY = TunerEntry(
    "toy", "toy (halving)", build, color="tab:orange", train=fit,
    budgets={"quick": 2, "default": 4, "full": 8}, budget_name="units",
)


def make():
    return Halving(0.2)
'''


def _read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture
def toy_package(tmp_path, monkeypatch):
    """``toytuner`` as an installed distribution: the package and a hand-written .dist-info
    whose entry_points.txt registers ``toy`` in the ``deepc_casadi.tuners`` group, on
    sys.path only for this test (importlib.metadata reads the same files pip writes)."""
    site = tmp_path / "site"
    (site / "toytuner").mkdir(parents=True)
    (site / "toytuner" / "__init__.py").write_text(TOY)
    info = site / "toytuner-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toytuner\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        textwrap.dedent(
            """\
            [deepc_casadi.tuners]
            toy = toytuner:ENTRY
            toymake = toytuner:make
            """
        )
    )
    monkeypatch.syspath_prepend(str(site))
    yield site
    import sys

    sys.modules.pop("toytuner", None)


def test_builtin_entries_carry_everything_compare_needs():
    assert list(BUILTIN) == [
        "fixed", "sarsa", "hanke", "hunt", "best_fixed", "normalized", "crossing",
    ]  # fmt: skip
    for e in BUILTIN.values():
        assert e.color and callable(e.build)
    assert BUILTIN["sarsa"].budgets["full"] == 1000 and BUILTIN["fixed"].train is None
    sc = __import__("deepc_casadi.experiments", fromlist=["x"]).get_scenario("spring")
    # a scenario's own budget wins over the entry's
    assert BUILTIN["sarsa"].budget_for(sc, "default") == 30


def test_installed_package_tuner_appears_by_name_and_runs_in_compare(toy_package, tmp_path):
    assert "toy" in registry.available_tuners()
    out = tmp_path / "out"
    assert main(["compare", "--tuners", "fixed,toy", *FAST, "--out", str(out)]) == 0
    import toytuner

    assert toytuner.TRAINED == [2]  # the "quick" budget of its entry
    rows = _read(out / "results.csv")
    lam = np.array([float(r["lambda_g"]) for r in rows if r["tuner"] == "toy"])
    # trained start 0.5 * 2 = 1, halved at each controlled step, floored at 1e-3
    ctrl = lam[np.isfinite(lam)]
    expected = np.maximum(1.0 / 2.0 ** np.arange(1, ctrl.size + 1), 1e-3)
    np.testing.assert_allclose(ctrl, expected)
    summary = (out / "summary.md").read_text()
    assert "| toy (halving) |" in summary and "- toy (halving): 2 (units)" in summary
    # the second run loads the training from the output folder
    assert main(["compare", "--tuners", "toy", *FAST, "--out", str(out)]) == 0
    assert toytuner.TRAINED == [2]
    assert "loaded from the output folder" in (out / "summary.md").read_text()


def test_entry_point_factory_and_module_reference(toy_package, tmp_path):
    out = tmp_path / "out"
    argv = ["compare", "--tuners", "toymake", "--tuner", "toytuner:make", *FAST]
    assert main([*argv, "--out", str(out)]) == 0
    rows = _read(out / "results.csv")
    assert {r["tuner"] for r in rows} == {"toymake", "make"}
    a = [r["u1"] for r in rows if r["tuner"] == "toymake"]
    b = [r["u1"] for r in rows if r["tuner"] == "make"]
    assert a == b  # the same factory twice: the same run


@pytest.mark.parametrize(
    "spec, message",
    [
        ("nosuchmodule_xyz:make", "cannot import 'nosuchmodule_xyz'"),
        ("toytuner:nothing", "has no attribute 'nothing'"),
        ("magic", "unknown tuner 'magic'"),
        ("toytuner:", "expected module:function"),
    ],
)
def test_bad_references_name_themselves(toy_package, spec, message):
    with pytest.raises(ValueError, match=message):
        resolve_tuner(spec)


def test_a_factory_returning_no_tuner_is_refused(toy_package):
    (toy_package / "badtuner.py").write_text("def make():\n    return 42\n")
    with pytest.raises(TypeError, match="has no reset"):
        registry.ImportedFactory("badtuner:make")(None)


def test_entry_validation():
    with pytest.raises(ValueError, match="without commas"):
        TunerEntry("a,b", "x", lambda ctx: None)
    with pytest.raises(TypeError, match="build must be callable"):
        TunerEntry("a", "x", 3)
