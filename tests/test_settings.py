"""One settings object (``SolverSettings``) behind the constructor keywords and attributes,
and the outcome enum behind the status text."""

from __future__ import annotations

import dataclasses
import pickle
import threading

import numpy as np
import pytest

from deepc_casadi import DeePC
from deepc_casadi.checks import Outcome, outcome_of
from deepc_casadi.settings import SolverSettings


def test_settings_are_checked_field_by_field():
    with pytest.raises(ValueError, match="check_tol"):
        SolverSettings(check_tol=0.0)
    with pytest.raises(ValueError, match="polish"):
        SolverSettings(polish="sometimes")
    with pytest.raises(ValueError, match="time_limit"):
        SolverSettings(time_limit=-1.0)
    with pytest.raises(TypeError, match="reuse_active_set"):
        SolverSettings(reuse_active_set="yes")
    with pytest.raises(ValueError, match="reuse_retry_every"):
        SolverSettings(reuse_retry_every=0)
    with pytest.raises(TypeError, match="no field"):
        SolverSettings().replace(tolerance=1e-3)
    assert SolverSettings(polish=False).polish == "never"


def test_keywords_settings_and_attributes_are_one_object(paper_data):
    _, u, y = paper_data
    s = SolverSettings(check_tol=1e-7, polish="auto", reuse_active_set=False, screening=False)
    ctrl = DeePC(u, y, reg_g="l1", settings=s, time_limit=5.0)
    assert ctrl.settings is not s and s.time_limit is None  # the caller's object is kept
    assert (ctrl.check_tol, ctrl.polish, ctrl.time_limit) == (1e-7, "auto", 5.0)
    assert ctrl.reuse_active_set is False
    ctrl.polish, ctrl.check_tol = True, 1e-6
    assert ctrl.settings.polish == "always" and ctrl.settings.check_tol == 1e-6
    with pytest.raises(ValueError, match="polish"):
        ctrl.polish = "sometimes"
    with pytest.raises(ValueError, match="check_tol"):
        ctrl.check_tol = -1.0
    # screening off through settings is the solver option's switch
    other = DeePC(u, y, reg_g="l1", solver_options={"screening": False})
    assert other.settings.screening is False
    assert not getattr(ctrl._backends[0][0], "uses_prediction", False)
    w = (u[100:102], y[100:102], [0.0, 0.0])
    a, b = ctrl.solve(*w), other.solve(*w)
    assert a.solved and b.solved
    np.testing.assert_allclose(a.u, b.u, atol=1e-10)
    clone = pickle.loads(pickle.dumps(ctrl))
    assert clone.settings == ctrl.settings


def test_outcome_follows_the_status_text(paper_data):
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l2", reg_y="l2")
    sol = ctrl.solve(u[100:102], y[100:102], [0.0, 0.0])
    assert sol.ok and sol.solved and sol.outcome is Outcome.SOLVED
    bad = dataclasses.replace(sol, status="inaccurate: injected")
    assert bad.outcome is Outcome.INACCURATE and not bad.ok
    for text, want in (
        ("solver: primal infeasible", Outcome.SOLVER_FAILED),
        ("solver: non-finite solution", Outcome.SOLVER_FAILED),
        ("time limit of 0.01 s reached: solver: x", Outcome.TIME_LIMIT),
        ("inaccurate: optimality gap 1e-3 above 1e-06", Outcome.INACCURATE),
    ):
        assert outcome_of(text) is want
    assert Outcome("solved") is Outcome.SOLVED


class _SpyLock:
    """A re-entrant lock that says when a caller found it held and had to wait."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self.waited = threading.Event()

    def __enter__(self):
        if not self._lock.acquire(blocking=False):
            self.waited.set()
            self._lock.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self._lock.release()


class _HeldSolve:
    """A backend whose ``solve`` says it started, then waits to be released (it runs inside
    the controller's lock)."""

    name = "held"

    def __init__(self, inner) -> None:
        self.inner = inner
        self.entered, self.release = threading.Event(), threading.Event()

    def setup(self, *args) -> None:
        self.inner.setup(*args)

    def reset(self) -> None:
        self.inner.reset()

    def solve(self, *args):
        self.entered.set()
        assert self.release.wait(60), "the test never released the solve"
        return self.inner.solve(*args)


@pytest.mark.parametrize(
    "change",
    [
        lambda ctrl: setattr(ctrl, "polish", "never"),
        lambda ctrl: setattr(ctrl, "settings", ctrl.settings.replace(polish="never")),
    ],
    ids=["attribute", "settings object"],
)
def test_a_setting_changed_during_a_solve_waits_for_it(paper_data, change):
    """A setter called while another thread is inside ``solve`` waits on the controller's
    lock (the spy lock sees it wait) and the running step finishes with the settings it
    started with (polished); the next step uses the new one. Deterministic: events only."""
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l2", reg_y="l2", codegen=False)
    held = []
    ctrl.wrap_backends(lambda b, k: held.append(_HeldSolve(b)) or held[-1] if k == 0 else b)
    spy = ctrl.__dict__["_deepc_lock"] = _SpyLock()  # the lock concurrency.serialized holds
    w = (u[100:102], y[100:102], [0.01, 0.0])
    out, done, first = {}, threading.Event(), threading.Event()
    solver = threading.Thread(target=lambda: out.setdefault("sol", ctrl.solve(*w)))

    def setter():
        change(ctrl)
        done.set()
        first.set()

    solver.start()
    assert held[0].entered.wait(60)
    writer = threading.Thread(target=setter)
    writer.start()
    threading.Thread(target=lambda: spy.waited.wait(60) and first.set(), daemon=True).start()
    assert first.wait(60)
    assert spy.waited.is_set() and not done.is_set(), "the setter did not wait for the solve"
    held[0].release.set()
    solver.join(60)
    writer.join(60)
    assert out["sol"].solved and out["sol"].info["polished"] is True  # the old setting
    assert ctrl.polish == "never" and ctrl._stepper.settings.polish == "never"
    ctrl.reuse_active_set = False
    assert ctrl.solve(*w).info["polished"] is False  # the new one


def test_assigned_settings_are_checked_and_reach_the_step(paper_data):
    _, u, y = paper_data
    ctrl = DeePC(u, y, reg_g="l2", reg_y="l2", codegen=False)
    with pytest.raises(TypeError, match="SolverSettings"):
        ctrl.settings = {"polish": "never"}
    bad = SolverSettings()
    bad.check_tol = -1.0  # a dataclass field written directly is checked on assignment
    with pytest.raises(ValueError, match="check_tol"):
        ctrl.settings = bad
    ctrl.settings = SolverSettings(check_tol=1e-7, reuse_active_set=False)
    assert ctrl.check_tol == 1e-7 and ctrl._stepper.settings.check_tol == 1e-7
    assert ctrl.settings is ctrl._stepper.settings  # one object, shared with the step
