"""One settings object (``SolverSettings``) behind the constructor keywords and attributes,
and the outcome enum behind the status text."""

from __future__ import annotations

import dataclasses
import pickle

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
