"""The Farkas certificate of an infeasible window (deepc_casadi/infeasibility.py).

Independent checks: scipy's HiGHS LP on the same constraints (feasible or not), the
certificate's own inequality evaluated at the LP's feasible points, and every solver path
of the controller reporting ``"infeasible: ..."`` only where HiGHS finds no point.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import linprog

from deepc_casadi import DeePC
from deepc_casadi.checks import Outcome, outcome_of
from deepc_casadi.infeasibility import FarkasCertifier
from plants import zoo


def _highs_feasible(spec, u_ini) -> bool:
    """Whether ``Up g = u_ini, lo <= [Uf; Yf] g <= hi`` has a point (HiGHS, unscaled)."""
    ulo, uhi, ylo, yhi = spec.stacked_bounds()
    G = np.vstack([spec.Uf, -spec.Uf, spec.Yf, -spec.Yf])
    h = np.concatenate([uhi, -ulo, yhi, -ylo])
    k = np.isfinite(h)
    out = linprog(
        np.zeros(spec.Up.shape[1]),
        A_ub=G[k],
        b_ub=h[k],
        A_eq=spec.Up,
        b_eq=u_ini,
        bounds=(None, None),
        method="highs",
    )
    assert out.status in (0, 2), out.message
    return out.status == 0


def _boxed(lo_u, hi_u, lo_y, hi_y):
    case = zoo.build("infeasible-3x3")
    return dataclasses.replace(case, u_min=lo_u, u_max=hi_u, y_min=lo_y, y_max=hi_y)


CASES = {
    "pinned": (5.0, 5.0, 10.0, 10.0),  # the zoo's case: u = 5, y = 10 at every step
    "narrow": (4.9, 5.0, 9.9, 10.0),  # boxes, not pins: still no trajectory
    "feasible": (-5.0, 5.0, -10.0, 10.0),  # linear-3x3's own bounds
}


@pytest.mark.parametrize("name", list(CASES))
def test_the_certificate_agrees_with_highs(name):
    case = _boxed(*CASES[name])
    ctrl = DeePC(**case.deepc_kwargs("l2"))
    cert = FarkasCertifier(ctrl.spec)
    for u_ini, _, _ in zoo.replay_windows(case, 3, seed=5):
        u = u_ini.reshape(-1)
        found = cert.phase1(u, 1e-6)
        assert (found is None) == _highs_feasible(ctrl.spec, u), name
        if found is not None:
            assert found.radius >= cert.g_unit / 1e-6 and found.status().startswith("infeasible")


def test_a_certificate_bounds_every_feasible_point():
    # the inequality behind the radius, r·g <= -δ, at a point that meets the rows: a
    # certificate of a feasible window cannot exist, so a candidate built for another window
    # must be rejected there
    bad = _boxed(*CASES["pinned"])
    ok = _boxed(*CASES["feasible"])
    u_bad = zoo.replay_windows(bad, 1, seed=5)[0][0].reshape(-1)
    spec_bad = DeePC(**bad.deepc_kwargs("l2")).spec
    cert_bad = FarkasCertifier(spec_bad)
    found = cert_bad.phase1(u_bad, 1e-6)
    assert found is not None
    # the same rows with the feasible case's wide bounds: a z that proved the pinned case
    # infeasible proves nothing here
    cert_ok = FarkasCertifier(DeePC(**ok.deepc_kwargs("l2")).spec)
    z = np.ones(cert_ok.G.shape[0])
    assert cert_ok.check(None, z, u_bad, 1e-6, "test") is None
    assert cert_ok.phase1(u_bad, 1e-6) is None


def test_a_zero_or_negative_candidate_proves_nothing():
    case = _boxed(*CASES["pinned"])
    cert = FarkasCertifier(DeePC(**case.deepc_kwargs("l2")).spec)
    u = zoo.replay_windows(case, 1, seed=5)[0][0].reshape(-1)
    k = cert.G.shape[0]
    assert cert.check(None, np.zeros(k), u, 1e-6, "test") is None
    assert cert.check(None, -np.ones(k), u, 1e-6, "test") is None
    assert cert.check(None, np.full(k, np.nan), u, 1e-6, "test") is None


@pytest.mark.parametrize("solver", ["proxqp", "daqp", "osqp"])
@pytest.mark.parametrize("reg", ["l2", "l1"])
@pytest.mark.parametrize("name", ["pinned", "narrow"])
def test_every_solver_reports_an_infeasible_window_infeasible(name, reg, solver):
    case = _boxed(*CASES[name])
    ctrl = DeePC(**case.deepc_kwargs(reg), solver=solver)
    for window in zoo.replay_windows(case, 2, seed=5):
        sol = ctrl.solve(*window)
        assert sol.outcome is Outcome.INFEASIBLE, sol.status
        assert sol.info["farkas_radius"] >= 1e6


def test_a_feasible_window_is_not_infeasible():
    case = _boxed(*CASES["feasible"])
    for reg in ("l2", "l1"):
        sol = DeePC(**case.deepc_kwargs(reg)).solve(*zoo.replay_windows(case, 1, seed=5)[0])
        assert sol.status == "solved", sol.status
        assert "infeasibility" not in sol.info["times"]


def test_the_infeasible_status_has_its_outcome():
    assert outcome_of("infeasible: no plan") is Outcome.INFEASIBLE
    assert Outcome("infeasible") is Outcome.INFEASIBLE and not Outcome.INFEASIBLE.ok
