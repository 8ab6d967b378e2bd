"""Reliability: bad input gets a clear error, solver faults never give an unchecked "solved"
plan and apply the documented fallback, long runs keep their memory, files are atomic.

The bad-input cases (:data:`BAD_INPUTS`) and the fault cases (:func:`fault_rows`) also
generate the tables of ``docs/reliability.md``; :func:`test_docs_tables_are_current` fails
when the page no longer shows what the code says. Regenerate with
``PYTHONPATH=. python tests/test_reliability.py --write-docs``.
"""

from __future__ import annotations

import ast
import importlib.util
import multiprocessing as mp
import os
import re
import sys
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np
import pytest
from faults import FAULTS, build_in_cache, inject, small_lti_data

from deepc_casadi import DeePC, simulate
from deepc_casadi.codegen import CACHE_FORMAT, MANIFEST, compile_function, find_compiler
from deepc_casadi.fileio import atomic_open, atomic_write_bytes, atomic_write_text
from plants import GaussianNoise, Plant, from_matrices
from tuners import DeePCHuntTuner, FixedTuner, HankeRausTuner, SarsaTuner

from reference import reference_deepc

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "reliability.md"

U, Y, (A_SYS, B_SYS, C_SYS) = small_lti_data(T=200, seed=0)
BASE = dict(T_ini=3, horizon=10, reg_g="l2", lambda_g=1e-3)


def _ctrl(**kw) -> DeePC:
    return DeePC(U, Y, **{**BASE, **kw})


_SOLVE_CTRL: list[DeePC] = []


def _solver_ctrl() -> DeePC:
    if not _SOLVE_CTRL:
        _SOLVE_CTRL.append(_ctrl())
    return _SOLVE_CTRL[0]


def _plant(**kw) -> Plant:
    return from_matrices(A_SYS, B_SYS, C_SYS, dt=0.1, **kw)


def _sim(**kw):
    args = dict(steps=20)
    args.update(kw)
    plant = args.pop("plant", None) or _plant()
    ctrl = args.pop("controller", None) or _solver_ctrl()
    return simulate(plant, ctrl, **args)


class _NoSample:
    pass


class _BadNoise:
    def sample(self, n, ny, dt, rng):
        return np.zeros((n, ny + 1))


class _LazyTuner:
    def reset(self):
        pass

    def observe(self, t, history):
        pass


class _NegativeTuner(_LazyTuner):
    def propose(self, t, history):
        return -1.0


class Case(NamedTuple):
    entry: str
    bad: str
    call: object
    exc: type
    match: str


W_OK = (U[:3], Y[:3])
NAN_Y = np.array([[0.1], [np.nan], [0.2]])
UNSTABLE = dict(plant=from_matrices(10 * np.eye(2), B_SYS, C_SYS, dt=0.1, x0=[1e300, 0.0]))

#: every bad input tried: where, what, the call, the exception and a pattern of its message
BAD_INPUTS: list[Case] = [
    # ---------------------------------------------------------------- DeePC(...)
    Case(
        "DeePC",
        "u_data with NaN",
        lambda: DeePC(np.where(U > 2, np.nan, U), Y, **BASE),
        ValueError,
        r"u_data contains NaN or inf \(first at row \d+, column 0\)",
    ),
    Case(
        "DeePC",
        "y_data with inf",
        lambda: DeePC(U, np.vstack([Y[:-1], [[np.inf]]]), **BASE),
        ValueError,
        r"y_data contains NaN or inf \(first at row 199",
    ),
    Case(
        "DeePC",
        "complex u_data",
        lambda: DeePC(U + 1j, Y, **BASE),
        TypeError,
        r"u_data must be real",
    ),
    Case(
        "DeePC",
        "u_data as text",
        lambda: DeePC([["a"]] * 200, Y, **BASE),
        TypeError,
        r"u_data must be a numeric array",
    ),
    Case(
        "DeePC",
        "transposed data (1, 200)",
        lambda: DeePC(U.T, Y.T, **BASE),
        ValueError,
        r"u_data has shape \(1, 200\): fewer samples than channels.*u_data\.T",
    ),
    Case(
        "DeePC",
        "empty data",
        lambda: DeePC(np.zeros((0, 1)), np.zeros((0, 1)), **BASE),
        ValueError,
        r"u_data is empty \(shape \(0, 1\)\)",
    ),
    Case(
        "DeePC",
        "3-D data",
        lambda: DeePC(U[:, :, None], Y, **BASE),
        ValueError,
        r"u_data must be a 2-D array .* got shape \(200, 1, 1\)",
    ),
    Case(
        "DeePC",
        "u_data, y_data of different lengths",
        lambda: DeePC(U, Y[:-1], **BASE),
        ValueError,
        r"same number of samples .* u_data \(200, 1\) and y_data \(199, 1\)",
    ),
    Case(
        "DeePC",
        "T_ini = 0",
        lambda: _ctrl(T_ini=0),
        ValueError,
        r"T_ini must be an integer >= 1, got 0",
    ),
    Case(
        "DeePC",
        "T_ini = 2.5",
        lambda: _ctrl(T_ini=2.5),
        TypeError,
        r"T_ini must be an integer >= 1, got float \(2.5\)",
    ),
    Case(
        "DeePC",
        "horizon = True",
        lambda: _ctrl(horizon=True),
        TypeError,
        r"horizon must be an integer >= 1, got bool",
    ),
    Case(
        "DeePC",
        "horizon longer than the data",
        lambda: _ctrl(horizon=300),
        ValueError,
        r"T_ini \+ horizon = 3 \+ 300 = 303 exceeds the data length T = 200.*needs T >= ",
    ),
    Case(
        "DeePC",
        "horizon too long for excitation",
        lambda: _ctrl(horizon=100),
        ValueError,
        r"T_ini \+ horizon = 3 \+ 100 = 103 is too long for T = 200 samples.*= 205",
    ),
    Case(
        "DeePC",
        "order too large",
        lambda: _ctrl(order=200),
        ValueError,
        r"T_ini \+ horizon \+ order = 3 \+ 10 \+ 200 = 213 exceeds the data length T = 200",
    ),
    Case(
        "DeePC",
        "order = -1",
        lambda: _ctrl(order=-1),
        ValueError,
        r"order must be an integer >= 0, got -1",
    ),
    Case(
        "DeePC",
        "constant input (not persistently exciting)",
        lambda: DeePC(np.ones_like(U), Y, **BASE),
        ValueError,
        r"not persistently exciting .* rank .* is 1, needed m·L = 13",
    ),
    Case(
        "DeePC",
        "lambda_g = 0",
        lambda: _ctrl(lambda_g=0.0),
        ValueError,
        r"lambda_g must be a finite number > 0, got 0.0",
    ),
    Case(
        "DeePC",
        "lambda_g = -1",
        lambda: _ctrl(lambda_g=-1),
        ValueError,
        r"lambda_g must be a finite number > 0, got -1.0",
    ),
    Case(
        "DeePC",
        "lambda_g = NaN",
        lambda: _ctrl(lambda_g=np.nan),
        ValueError,
        r"lambda_g must be a finite number > 0, got nan",
    ),
    Case(
        "DeePC",
        "lambda_y = inf",
        lambda: _ctrl(lambda_y=np.inf),
        ValueError,
        r"lambda_y must be a finite number > 0, got inf",
    ),
    Case(
        "DeePC",
        "lambda_g = 'big'",
        lambda: _ctrl(lambda_g="big"),
        TypeError,
        r"lambda_g must be a finite number > 0, got 'big'",
    ),
    Case(
        "DeePC",
        "u_min > u_max",
        lambda: _ctrl(u_min=1.0, u_max=0.5),
        ValueError,
        r"u_min > u_max \(channel 0: 1.0 > 0.5\)",
    ),
    Case(
        "DeePC",
        "u_min = +inf",
        lambda: _ctrl(u_min=np.inf),
        ValueError,
        r"u_min contains \+inf .* use None or -inf for no bound",
    ),
    Case("DeePC", "y_max = -inf", lambda: _ctrl(y_max=-np.inf), ValueError, r"y_max contains -inf"),
    Case("DeePC", "y_min with NaN", lambda: _ctrl(y_min=np.nan), ValueError, r"y_min contains NaN"),
    Case(
        "DeePC",
        "y_min of the wrong length",
        lambda: _ctrl(y_min=[0.0, 0.0]),
        ValueError,
        r"y_min must be None, a scalar or a \(1,\) per-channel array, got shape \(2,\)",
    ),
    Case(
        "DeePC",
        "Q negative",
        lambda: _ctrl(Q=-1.0),
        ValueError,
        r"Q must be positive semidefinite, smallest eigenvalue -1",
    ),
    Case(
        "DeePC",
        "R of the wrong shape",
        lambda: _ctrl(R=np.eye(2)),
        ValueError,
        r"R must be a scalar, a \(1,\) diagonal or a \(1, 1\) matrix",
    ),
    Case(
        "DeePC",
        "R complex",
        lambda: _ctrl(R=1j),
        TypeError,
        r"R must be a real number, a \(1,\) diagonal or a \(1, 1\) matrix, got complex values",
    ),
    Case(
        "DeePC",
        "Q None",
        lambda: _ctrl(Q=None),
        TypeError,
        r"Q must be a real number, a \(1,\) diagonal or a \(1, 1\) matrix, got None",
    ),
    Case(
        "DeePC",
        "Q a bool",
        lambda: _ctrl(Q=True),
        TypeError,
        r"Q must be a real number, .* matrix, got True",
    ),
    Case(
        "DeePC",
        "Q a string",
        lambda: _ctrl(Q="100"),
        TypeError,
        r"Q must be a real number, .* matrix, got '100'",
    ),
    Case(
        "DeePC",
        "reg_g = 'l3'",
        lambda: _ctrl(reg_g="l3"),
        ValueError,
        r"reg_g must be one of \('l1', 'l2', 'projection'\), got 'l3'",
    ),
    Case(
        "DeePC",
        "unknown solver",
        lambda: _ctrl(solver="gurobi2"),
        ValueError,
        r"solver: unknown solver 'gurobi2'; available on this machine: .*daqp",
    ),
    Case(
        "DeePC",
        "unknown fallback solver",
        lambda: _ctrl(fallback_solver="nope"),
        ValueError,
        r"fallback_solver: unknown solver 'nope'; available",
    ),
    Case(
        "DeePC",
        "solver = 3",
        lambda: _ctrl(solver=3),
        TypeError,
        r"solver must be a solver name \(str\), got int",
    ),
    Case(
        "DeePC",
        "solver_options not a dict",
        lambda: _ctrl(solver_options=1e-9),
        TypeError,
        r"solver_options must be a dict",
    ),
    Case(
        "DeePC",
        "unknown proxqp option",
        lambda: _ctrl(solver_options={"eps": 1e-9}),
        ValueError,
        r"unknown option\(s\) \['eps'\]; accepted: \['dense_backend', 'eps_abs'",
    ),
    Case(
        "DeePC",
        "negative proxqp penalty",
        lambda: _ctrl(solver_options={"mu_in": -1e-3}),
        ValueError,
        r"mu_in must be None or a number > 0, got -0.001",
    ),
    Case(
        "DeePC",
        "zero time limit",
        lambda: _ctrl(time_limit=0.0),
        ValueError,
        r"time_limit must be a finite number > 0, got 0.0",
    ),
    Case(
        "DeePC",
        "check_tol = 0",
        lambda: _ctrl(check_tol=0),
        ValueError,
        r"check_tol must be a finite number > 0, got 0.0",
    ),
    Case(
        "DeePC",
        "codegen = 'yes'",
        lambda: _ctrl(codegen="yes"),
        TypeError,
        r"codegen must be True or False, got 'yes'",
    ),
    Case(
        "DeePC",
        "polish = 'sometimes'",
        lambda: _ctrl(polish="sometimes"),
        ValueError,
        r"polish must be 'auto', 'always', 'never' or a bool, got 'sometimes'",
    ),
    # ---------------------------------------------------------------- solve / make_step
    Case(
        "solve",
        "u_ini with 2 rows (T_ini = 3)",
        lambda: _solver_ctrl().solve(U[:2], Y[:3], 1.0),
        ValueError,
        r"u_ini must have T_ini = 3 rows \(samples\), got shape \(2, 1\)",
    ),
    Case(
        "solve",
        "u_ini with 2 channels",
        lambda: _solver_ctrl().solve(np.ones((3, 2)), Y[:3], 1),
        ValueError,
        r"u_ini must have 1 channel\(s\) \(columns\), got shape \(3, 2\)",
    ),
    Case(
        "solve",
        "y_ini with NaN (sensor dropout)",
        lambda: _solver_ctrl().solve(U[:3], NAN_Y, 1),
        ValueError,
        r"y_ini contains NaN or inf \(first at row 1, column 0\)",
    ),
    Case(
        "make_step",
        "y_ini with inf",
        lambda: _solver_ctrl().make_step(U[:3], NAN_Y * np.inf, 1),
        ValueError,
        r"y_ini contains NaN or inf",
    ),
    Case(
        "solve",
        "complex y_ini",
        lambda: _solver_ctrl().solve(U[:3], Y[:3] + 1j, 1.0),
        TypeError,
        r"y_ini must be real",
    ),
    Case(
        "solve",
        "y_ref of length 2 (p = 1)",
        lambda: _solver_ctrl().solve(*W_OK, [1.0, 2.0]),
        ValueError,
        r"y_ref must have shape \(1,\) or \(horizon=10, 1\), got \(2,\)",
    ),
    Case(
        "solve",
        "y_ref over 3 steps (horizon 10)",
        lambda: _solver_ctrl().solve(*W_OK, np.ones((3, 1))),
        ValueError,
        r"y_ref must have shape \(1,\) or \(horizon=10, 1\), got \(3, 1\)",
    ),
    Case(
        "solve",
        "y_ref = None",
        lambda: _solver_ctrl().solve(*W_OK, None),
        TypeError,
        r"y_ref is required",
    ),
    Case(
        "solve",
        "y_ref with NaN",
        lambda: _solver_ctrl().solve(*W_OK, np.nan),
        ValueError,
        r"y_ref contains NaN or inf",
    ),
    Case(
        "solve",
        "u_ref of length 2",
        lambda: _solver_ctrl().solve(*W_OK, 1.0, u_ref=[0, 0]),
        ValueError,
        r"u_ref must have shape \(1,\) or \(horizon=10, 1\), got \(2,\)",
    ),
    Case(
        "solve",
        "lambda_g = -1 override",
        lambda: _solver_ctrl().solve(*W_OK, 1.0, lambda_g=-1),
        ValueError,
        r"lambda_g must be a finite number > 0, got -1.0",
    ),
    Case(
        "make_step",
        "lambda_y = NaN override",
        lambda: _solver_ctrl().make_step(*W_OK, 1.0, lambda_y=np.nan),
        ValueError,
        r"lambda_y must be a finite number > 0, got nan",
    ),
    # ---------------------------------------------------------------- simulate
    Case(
        "simulate",
        "steps = 0",
        lambda: _sim(steps=0),
        ValueError,
        r"steps must be an integer >= 1, got 0",
    ),
    Case(
        "simulate",
        "steps = 2.5",
        lambda: _sim(steps=2.5),
        TypeError,
        r"steps must be an integer >= 1, got float",
    ),
    Case(
        "simulate",
        "control_start = -1",
        lambda: _sim(control_start=-1),
        ValueError,
        r"control_start must be an integer >= 0, got -1",
    ),
    Case(
        "simulate",
        "plant of other dimensions",
        lambda: _sim(plant=from_matrices(np.eye(2), np.eye(2), np.eye(2))),
        ValueError,
        r"plant has nu=2, ny=2 but the controller was built for m=1, p=1",
    ),
    Case(
        "simulate",
        "plant is not a Plant",
        lambda: _sim(plant=object()),
        TypeError,
        r"plant must be a plants.Plant .* object lacks step, nx",
    ),
    Case(
        "simulate",
        "reference of 3 channels",
        lambda: _sim(reference=np.zeros((20, 3))),
        ValueError,
        r"reference must be a scalar, a \(1,\) vector",
    ),
    Case(
        "simulate",
        "reference vector of length 3 (p = 1)",
        lambda: _sim(reference=[1.0, 2.0, 3.0]),
        ValueError,
        r"reference must be a scalar, a \(1,\) vector.* got shape \(3,\)",
    ),
    Case(
        "simulate",
        "reference with NaN",
        lambda: _sim(reference=np.nan),
        ValueError,
        r"reference contains NaN or inf \(first at step 0\)",
    ),
    Case(
        "simulate",
        "x0 of 3 states (nx = 2)",
        lambda: _sim(x0=[0.0, 0.0, 0.0]),
        ValueError,
        r"x0 must hold nx = 2 finite numbers",
    ),
    Case(
        "simulate",
        "noise without sample()",
        lambda: _sim(noise=_NoSample()),
        TypeError,
        r"noise must have sample\(n, ny, dt, rng\)",
    ),
    Case(
        "simulate",
        "noise of the wrong shape",
        lambda: _sim(noise=_BadNoise()),
        ValueError,
        r"noise.sample\(20, 1, dt, rng\) must return finite values of shape \(20, 1\)",
    ),
    Case(
        "simulate",
        "tuner without propose()",
        lambda: _sim(tuner=_LazyTuner()),
        TypeError,
        r"tuner must implement .* _LazyTuner lacks propose",
    ),
    Case(
        "simulate",
        "tuner proposing -1",
        lambda: _sim(tuner=_NegativeTuner()),
        ValueError,
        r"tuner proposed lambda_g = -1.0 at step 3",
    ),
    Case(
        "simulate",
        "callback not callable",
        lambda: _sim(callback=3),
        TypeError,
        r"callback must be callable",
    ),
    Case(
        "simulate",
        "seed = 'abc'",
        lambda: _sim(seed="abc"),
        TypeError,
        r"seed must be None, an int or a numpy Generator",
    ),
    Case(
        "simulate",
        "plant diverging to inf",
        lambda: _sim(**UNSTABLE),
        FloatingPointError,
        r"the plant returned a non-finite state or output at step \d+",
    ),
    # ---------------------------------------------------------------- plants, tuners
    Case(
        "from_matrices",
        "A not square",
        lambda: from_matrices(np.ones((2, 3)), B_SYS, C_SYS),
        ValueError,
        r"A must be square",
    ),
    Case(
        "from_matrices",
        "B with 3 rows",
        lambda: from_matrices(A_SYS, np.ones((3, 1)), C_SYS),
        ValueError,
        r"B must have nx = 2 rows",
    ),
    Case(
        "from_matrices",
        "dt = 0",
        lambda: from_matrices(A_SYS, B_SYS, C_SYS, dt=0.0),
        ValueError,
        r"dt must be a positive finite number",
    ),
    Case(
        "from_matrices",
        "u_min > u_max",
        lambda: _plant(u_min=1.0, u_max=0.0),
        ValueError,
        r"u_min must be <= u_max",
    ),
    Case(
        "GaussianNoise",
        "negative variance",
        lambda: GaussianNoise(-1e-3),
        ValueError,
        r"must be >= 0 \(it is a variance\)",
    ),
    Case(
        "FixedTuner",
        "lambda_g = 0",
        lambda: FixedTuner(0.0),
        ValueError,
        r"lambda_g must be a finite number > 0",
    ),
    Case(
        "SarsaTuner",
        "empty action set",
        lambda: SarsaTuner(actions=[]),
        ValueError,
        r"actions must be a non-empty 1-D array",
    ),
    Case(
        "SarsaTuner",
        "epsilon = 2",
        lambda: SarsaTuner(epsilon=2.0),
        ValueError,
        r"epsilon must lie in",
    ),
    Case(
        "HankeRausTuner",
        "mode = 'best'",
        lambda: HankeRausTuner(mode="best"),
        ValueError,
        r"mode must be one of",
    ),
    Case(
        "DeePCHuntTuner",
        "optimizer = 'sgd'",
        lambda: DeePCHuntTuner(_plant(), optimizer="sgd"),
        ValueError,
        r"optimizer must be 'rprop' or 'adam'",
    ),
    Case(
        "DeePCHuntTuner",
        "lr = 0",
        lambda: DeePCHuntTuner(_plant(), lr=0.0),
        ValueError,
        r"lr must be a finite number > 0, got 0.0",
    ),
    Case(
        "DeePCHuntTuner",
        "surrogate is a matrix",
        lambda: DeePCHuntTuner(np.eye(2)),
        TypeError,
        r"surrogate must be a plants.Plant .* ndarray lacks step, nx",
    ),
]


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[f"{c.entry}: {c.bad}" for c in BAD_INPUTS])
def test_bad_input_gets_a_clear_error(case):
    with pytest.raises(case.exc, match=case.match):
        case.call()


def test_solve_still_works_after_refused_calls():
    # a refused call leaves nothing half-done: the next good call is checked and solved
    ctrl = _solver_ctrl()
    for bad in (NAN_Y, Y[:2]):
        with pytest.raises(ValueError):
            ctrl.solve(U[:3], bad, 1.0)
    sol = ctrl.solve(U[:3], Y[:3], 1.0)
    ref = reference_deepc(
        U,
        Y,
        3,
        10,
        U[:3],
        Y[:3],
        [1.0],
        Q=100.0,
        R=1.0,
        lambda_g=1e-3,
        lambda_y=1e4,
        reg_g="l2",
        reg_y="l1",
    )
    assert sol.solved
    assert abs(sol.cost - ref["cost"]) <= 1e-6 * max(1.0, abs(ref["cost"]))


# ====================================================================== solver faults
BOUNDS = dict(u_min=-1.5, u_max=1.5, y_min=-4.0, y_max=4.0)
#: faults after which nothing can be certified: the step must not be "solved"
UNRECOVERABLE = {"raise", "nan", "malformed"}
_REF_CACHE: dict = {}


def _reference(reg_g, u_ini, y_ini, y_ref):
    key = (reg_g, u_ini.tobytes(), y_ini.tobytes(), float(y_ref))
    if key not in _REF_CACHE:
        _REF_CACHE[key] = reference_deepc(
            U,
            Y,
            3,
            8,
            u_ini,
            y_ini,
            [y_ref],
            Q=10.0,
            R=1.0,
            lambda_g=0.05,
            lambda_y=1e3,
            reg_g=reg_g,
            reg_y="l2",
            **BOUNDS,
        )
    return _REF_CACHE[key]


def _fault_ctrl(reg_g, polish):
    return DeePC(
        U,
        Y,
        T_ini=3,
        horizon=8,
        Q=10.0,
        R=1.0,
        lambda_g=0.05,
        lambda_y=1e3,
        reg_g=reg_g,
        reg_y="l2",
        polish=polish,
        **BOUNDS,
    )


def _assert_checked(sol, ctrl, reg_g, u_ini, y_ini, y_ref):
    """A "solved" answer is the true optimum; any other carries a reason."""
    if not sol.solved:
        assert sol.status.startswith(("solver:", "inaccurate:")), sol.status
        return
    ref = _reference(reg_g, u_ini, y_ini, y_ref)
    assert abs(sol.cost - ref["cost"]) <= 1e-6 * max(1.0, abs(ref["cost"])), sol.info
    np.testing.assert_allclose(sol.u, ref["u"], atol=1e-5)
    assert np.all(sol.u >= BOUNDS["u_min"]) and np.all(sol.u <= BOUNDS["u_max"])
    np.testing.assert_allclose(ctrl.spec.Up @ sol.g, u_ini.ravel(), atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("polish", ["always", "never"])
@pytest.mark.parametrize("which", ["primary", "both"])
@pytest.mark.parametrize("reg_g", ["l1", "l2"])
@pytest.mark.parametrize("kind", sorted(FAULTS))
def test_fault_never_gives_an_unchecked_plan(kind, reg_g, which, polish):
    ctrl = _fault_ctrl(reg_g, polish)
    w0, w1 = (U[10:13], Y[10:13]), (U[11:14], Y[11:14])
    first = ctrl.make_step(*w0, 1.0)
    assert ctrl.last_step_status == "solved"
    plan = ctrl.last_solution.u.copy()
    fbs = inject(ctrl, {0: kind}, which="primary" if which == "primary" else "both")
    u_now = ctrl.make_step(*w1, 1.0)
    sol = ctrl.last_solution
    assert sum(fb.n_injected for fb in fbs) >= 1
    _assert_checked(sol, ctrl, reg_g, *w1, 1.0)
    if "primary" in sol.info:
        # the primary failed its checks: its reason is kept next to the fallback's answer
        assert sol.info["primary"]["status"] != "solved"
    if which == "both" and kind in UNRECOVERABLE:
        assert not sol.solved
    if sol.solved:
        np.testing.assert_array_equal(u_now, sol.u[0])
    else:
        # the documented fallback: previous plan shifted by one step, clipped to the bounds
        assert ctrl.last_step_status == f"{sol.status} -> fallback"
        np.testing.assert_array_equal(u_now, np.clip(plan[1], -1.5, 1.5))
    assert np.isfinite(first).all() and np.isfinite(u_now).all()
    # after the fault the loop recovers: the next step is solved and correct again
    ctrl.make_step(*w1, 1.0)
    assert ctrl.last_step_status == "solved"
    _assert_checked(ctrl.last_solution, ctrl, reg_g, *w1, 1.0)


def test_real_iteration_limit_is_not_solved():
    ctrl = DeePC(
        U,
        Y,
        **{**BASE, "reg_g": "l1"},
        solver="osqp",
        solver_options={"max_iter": 1, "polishing": False},
        polish="never",
        fallback_solver=None,
    )
    sol = ctrl.solve(U[:3], Y[:3], 1.0)
    assert not sol.solved and sol.status.startswith("solver:")
    assert "maximum iterations" in sol.status


def test_fallback_plan_then_safe_input_over_a_long_outage():
    lo, hi = 0.05, 1.5
    ctrl = _fault_ctrl("l2", "always")
    ctrl = DeePC(
        U,
        Y,
        T_ini=3,
        horizon=8,
        Q=10.0,
        R=1.0,
        lambda_g=0.05,
        reg_g="l2",
        reg_y="l2",
        u_min=lo,
        u_max=hi,
    )
    ctrl.make_step(U[:3], Y[:3], 1.0)
    plan = ctrl.last_solution.u.copy()
    inject(ctrl, lambda k: "raise", which="both")  # every call from now on fails
    applied = [ctrl.make_step(U[:3], Y[:3], 1.0) for _ in range(11)]
    # steps 1..7 replay the plan (clipped), then the safe input 0 clipped to [lo, hi]
    for k, u_k in enumerate(applied, start=1):
        expect = np.clip(plan[k], lo, hi) if k < 8 else np.clip(np.zeros(1), lo, hi)
        np.testing.assert_array_equal(u_k, expect)
    assert ctrl.last_step_status.startswith("solver: raised RuntimeError: injected")
    assert ctrl.last_step_status.endswith("-> fallback")


def _replay_fallback(res, sols, start, lo, hi):
    """Check every step of a run against the documented rule, from the solutions alone."""
    plan, age = None, 0
    for t in range(start, len(res.status)):
        sol = sols[t]
        if res.status[t] == "solved":
            assert sol.solved
            np.testing.assert_array_equal(res.u[t], sol.u[0])
            plan, age = sol.u, 0
        else:
            assert res.status[t] == f"{sol.status} -> fallback" and not sol.solved
            age += 1
            fallback = plan[age] if plan is not None and age < len(plan) else np.zeros(1)
            np.testing.assert_array_equal(res.u[t], np.clip(fallback, lo, hi))


def test_simulate_records_faults_and_applies_the_fallback():
    plant = _plant()
    ctrl = _fault_ctrl("l1", "always")
    # single faults, then the bounds "tightened" for 12 calls (longer than the horizon 8):
    # the plan runs out and the safe input takes over, then the loop recovers
    faulty = {4: "raise", 5: "nan", 9: "wrong", 10: "malformed"}
    faulty |= dict.fromkeys(range(20, 32), "infeasible")
    inject(ctrl, faulty.get, which="both")
    sols = {}
    res = simulate(
        plant,
        ctrl,
        steps=50,
        reference=1.0,
        x0=[0.5, -0.2],
        seed=1,
        noise=GaussianNoise(1e-6),
        callback=lambda t, s: sols.__setitem__(t, s),
    )
    _replay_fallback(res, sols, 3, -1.5, 1.5)
    assert res.status[3 + 4].startswith("solver: raised RuntimeError: injected")
    assert res.status[3 + 5] == "solver: non-finite solution -> fallback"
    assert res.fallback.sum() == res.n_failed >= 14
    assert res.fallback[23:35].all()  # steps 23..34 are the "tightened" calls 20..31
    assert np.all(res.u[31:35] == 0.0)  # the plan of step 22 is used up after 7 steps
    assert res.status[-1] == "solved"


@pytest.mark.slow
@pytest.mark.parametrize("reg_g", ["l1", "l2", "projection"])
@pytest.mark.parametrize("solver", ["proxqp", "osqp", "daqp"])
def test_infeasible_output_bounds_every_step(reg_g, solver):
    # y held at exactly 3 needs the steady input 0.3 (x1 = 3, x2 = 1.5): out of |u| <= 0.1,
    # for whatever initial state the slack σ_y lets the prediction assume
    ctrl = DeePC(
        U,
        Y,
        T_ini=3,
        horizon=8,
        reg_g=reg_g,
        reg_y="l2",
        lambda_g=0.05,
        u_min=-0.1,
        u_max=0.1,
        y_min=3.0,
        y_max=3.0,
        solver=solver,
    )
    sols = {}
    res = simulate(
        _plant(),
        ctrl,
        steps=12,
        reference=3.0,
        x0=[0.3, 0.0],
        callback=lambda t, s: sols.__setitem__(t, s),
    )
    assert all(s.endswith("-> fallback") for s in res.status[3:]), res.status
    _replay_fallback(res, sols, 3, -0.1, 0.1)
    np.testing.assert_array_equal(res.u, 0.0)  # never a plan: the safe input, 0 clipped


# ====================================================================== long runs
def _load_soak():
    spec = importlib.util.spec_from_file_location("soak", ROOT / "benchmarks" / "soak.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_soak_memory_does_not_grow():
    soak = _load_soak()
    out = soak.run(steps=2000, fault_rate=0.05, sample_every=250, warmup=500, seed=3, trace=True)
    assert out["steps"] == 2000
    assert out["faults"] > 50 and out["fallback_steps"] >= 5
    assert out["solved_steps"] > 0.9 * 2000
    # the Python heap after warm-up stays flat up to the bounded caches (the polisher keeps 8
    # KKT factorizations of varying size): a leak of one 100-float array per step would add
    # 1.2 MB over these 1500 steps
    assert out["traced_growth_bytes"] < 500_000, out["traced"]


# ====================================================================== files
def test_atomic_write_replaces_whole_file_or_nothing(tmp_path):
    p = tmp_path / "results.csv"
    atomic_write_text(p, "a,b\n1,2\n")
    with pytest.raises(RuntimeError, match="disk full"), atomic_open(p, "w") as f:
        f.write("a,b\n9,")
        raise RuntimeError("disk full")
    assert p.read_text() == "a,b\n1,2\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["results.csv"]  # no temp left
    atomic_write_bytes(p, b"\x00\x01")
    assert p.read_bytes() == b"\x00\x01"
    assert oct(p.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    with pytest.raises(TypeError, match="text must be a str"):
        atomic_write_text(p, b"x")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        atomic_write_text(tmp_path / "nope" / "x.txt", "x")


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_sarsa_save_failure_keeps_previous_table(tmp_path, monkeypatch):
    t = SarsaTuner(bins=3, actions=[0.01, 0.1], ranges=(1.0, 1.0))
    t.q[:] = 1.5
    path = tmp_path / "q.npz"
    t.save(path)
    before = path.read_bytes()
    t.q[:] = -2.0

    def broken(*a, **k):
        raise OSError("no space left on device")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError, match="no space"):
        t.save(path)
    assert path.read_bytes() == before
    assert [x.name for x in tmp_path.iterdir()] == ["q.npz"]
    monkeypatch.undo()
    np.testing.assert_array_equal(SarsaTuner.load(path).q, 1.5)
    path.write_bytes(before[: len(before) // 2])  # truncated by a crash of another writer
    with pytest.raises(ValueError, match="truncated or corrupt"):
        SarsaTuner.load(path)


needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler on this machine")


def _probe_fn(name="cg_rel_probe"):
    x = ca.SX.sym("x", 3)
    return ca.Function(name, [x], [ca.vertcat(2 * x, ca.exp(x[1]))])


def _entry(tmp_path, fn):
    entries = [p for p in tmp_path.iterdir() if not p.name.startswith(".")]
    assert len(entries) == 1
    return entries[0] / f"{fn.name()}.so"


def _check_probe(cf):
    cf.arg[:] = [0.5, 1.0, 2.0]
    np.testing.assert_allclose(cf(), [1.0, 2.0, 4.0, np.exp(1.0)], rtol=1e-15)


def _damage_truncate(lib):
    lib.write_bytes(lib.read_bytes()[:1000])


def _damage_garbage(lib):
    lib.write_bytes(b"\x7fELF but not really")


def _damage_other_function(lib):
    # a valid library of another function, with a manifest that matches its hash
    import json

    from deepc_casadi.fileio import sha256_file

    fake = ca.Function("cg_rel_probe", [ca.SX.sym("x", 3)], [ca.SX.zeros(4)])
    built = compile_function(fake, use_cache=False)  # its folder lives as long as it does
    lib.write_bytes(built.library.read_bytes())
    meta = json.loads((lib.parent / MANIFEST).read_text())
    meta["sha256"] = sha256_file(lib)
    (lib.parent / MANIFEST).write_text(json.dumps(meta))


def _damage_manifest(lib):
    (lib.parent / MANIFEST).write_text("{not json")


def _damage_old_format(lib):
    import json

    meta = json.loads((lib.parent / MANIFEST).read_text())
    meta["format"] = CACHE_FORMAT - 1
    (lib.parent / MANIFEST).write_text(json.dumps(meta))


def _damage_no_manifest(lib):
    (lib.parent / MANIFEST).unlink()


@pytest.mark.slow
@needs_cc
@pytest.mark.parametrize(
    "damage",
    [
        _damage_truncate,
        _damage_garbage,
        _damage_other_function,
        _damage_manifest,
        _damage_old_format,
        _damage_no_manifest,
    ],
    ids=lambda f: f.__name__.removeprefix("_damage_"),
)
def test_damaged_cache_entry_is_rebuilt_never_loaded(tmp_path, damage):
    fn = _probe_fn()
    _check_probe(compile_function(fn, directory=tmp_path))
    lib = _entry(tmp_path, fn)
    damage(lib)
    cf = compile_function(fn, directory=tmp_path)
    assert cf.compiled and cf.library == lib
    _check_probe(cf)
    assert _entry(tmp_path, fn) == lib  # one entry, consistent again
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no leftovers


@pytest.mark.slow
@needs_cc
def test_two_processes_build_the_same_entry(tmp_path):
    ctx = mp.get_context("spawn")
    n = 3  # processes released together by a barrier: they compile the same entry at once
    barrier, queue = ctx.Barrier(n), ctx.Queue()
    procs = [
        ctx.Process(target=build_in_cache, args=(str(tmp_path), barrier, queue)) for _ in range(n)
    ]
    for pr in procs:
        pr.start()
    results = [queue.get(timeout=180) for _ in range(n)]
    for pr in procs:
        pr.join(timeout=60)
        assert pr.exitcode == 0
    want = [0.3, 0.6, 0.9, 1.2, np.sin(0.1) + 0.16]
    for compiled, values, _ in results:
        assert compiled
        np.testing.assert_allclose(values, want, rtol=1e-14)
    entries = [p for p in tmp_path.iterdir()]
    assert len(entries) == 1, entries  # one entry, no temporary or stale folders left
    files = sorted(p.name for p in entries[0].iterdir())
    assert files == sorted(["race_probe.c", "race_probe.h", "race_probe.so", MANIFEST])
    # and it is a valid entry: one more build loads it without recompiling
    mtime = (entries[0] / "race_probe.so").stat().st_mtime_ns
    compiled, values, _ = build_in_cache(str(tmp_path))
    assert compiled and (entries[0] / "race_probe.so").stat().st_mtime_ns == mtime


# ====================================================================== code base hygiene
def _python_files():
    for folder in ("deepc_casadi", "plants", "tuners", "tests", "benchmarks"):
        yield from (ROOT / folder).rglob("*.py")


def test_no_bare_except_in_the_code_base():
    bare = []
    for path in _python_files():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ExceptHandler) and node.type is None:
                bare.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not bare, bare


# ====================================================================== docs tables
def _normalise(text: str) -> str:
    # machine-dependent parts: the list of installed solvers and solver-reported figures
    text = re.sub(r"available on this machine: [^;|]*", "available on this machine: …", text)
    return re.sub(r"\d\.\d+e[+-]\d+", "#", text)


def bad_input_rows() -> list[str]:
    rows = ["| entry point | bad input | exception | message |", "|---|---|---|---|"]
    for c in BAD_INPUTS:
        try:
            c.call()
            msg, exc = "(no error)", "—"
        except Exception as err:  # noqa: BLE001 - the table shows whatever was raised
            msg, exc = str(err), type(err).__name__
        msg = msg.replace("|", "\\|").replace("\n", " ")
        rows.append(f"| `{c.entry}` | {c.bad} | `{exc}` | {msg} |")
    return rows


def fault_rows() -> list[str]:
    """One row per fault (primary only, then both solvers), on the l1 controller."""
    rows = [
        "| fault | injected in | primary solver's status | step status | what the loop did |",
        "|---|---|---|---|---|",
    ]
    for kind in sorted(FAULTS):
        for which in ("primary", "both"):
            ctrl = _fault_ctrl("l1", "always")
            ctrl.make_step(U[10:13], Y[10:13], 1.0)
            inject(ctrl, {0: kind}, which=which)
            ctrl.make_step(U[11:14], Y[11:14], 1.0)
            sol = ctrl.last_solution
            primary = sol.info.get("primary", {}).get("status", sol.status)
            if not sol.solved:
                did = "applied the previous plan, shifted by one step, clipped"
            elif "primary" in sol.info:
                did = f"fallback solver ({sol.info['fallback_solver']}) verified, plan applied"
            elif sol.info.get("polished"):
                did = "active-set polish of the faulty answer verified, plan applied"
            else:
                did = "answer verified, plan applied"
            rows.append(
                f"| `{kind}`: {FAULTS[kind]} | {which} | {primary} | {sol.status} | {did} |"
            )
    return rows


def _section(text: str, tag: str) -> list[str]:
    m = re.search(rf"<!-- {tag}:begin -->\n(.*?)\n<!-- {tag}:end -->", text, re.S)
    assert m, f"docs/reliability.md lacks the {tag} markers"
    return m.group(1).splitlines()


@pytest.mark.slow
def test_docs_tables_are_current():
    text = DOC.read_text(encoding="utf-8")
    for tag, rows in (("bad-inputs", bad_input_rows()), ("faults", fault_rows())):
        got = [_normalise(r) for r in _section(text, tag)]
        assert got == [_normalise(r) for r in rows], (
            f"docs/reliability.md ({tag}) is out of date: PYTHONPATH=. python "
            "tests/test_reliability.py "
            "--write-docs"
        )


def write_docs() -> None:
    text = DOC.read_text(encoding="utf-8")
    for tag, rows in (("bad-inputs", bad_input_rows()), ("faults", fault_rows())):
        begin, end = f"<!-- {tag}:begin -->", f"<!-- {tag}:end -->"
        head, rest = text.split(begin, 1)
        text = head + begin + "\n" + "\n".join(rows) + "\n" + end + rest.split(end, 1)[1]
    DOC.write_text(text, encoding="utf-8")


if __name__ == "__main__":
    if "--write-docs" in sys.argv:
        write_docs()
    else:
        print("\n".join(bad_input_rows() + [""] + fault_rows()))


# mutation pass 3 (backends, simulate, to_function, export, fileio): each test kills a
# mutant that the suite let through
@pytest.mark.parametrize("mode", ["a", "ab", "r", "w+"])
def test_atomic_open_refuses_other_modes(tmp_path, mode):
    """Kills f04 (append modes accepted): an "append" through a fresh temporary file would
    silently replace the old content, so only "w" and "wb" are allowed."""
    from deepc_casadi.fileio import atomic_open

    p = tmp_path / "keep.txt"
    p.write_text("old\n")
    with pytest.raises(ValueError, match="mode must be 'w' or 'wb'"):
        with atomic_open(p, mode):
            pass
    assert p.read_text() == "old\n" and sorted(tmp_path.iterdir()) == [p]


def test_sha256_file_hashes_the_whole_file(tmp_path):
    """Kills f05 (only the first 1 MiB chunk hashed): two files that differ only after the
    first MiB have different digests, each equal to hashlib's digest of the whole content."""
    import hashlib

    from deepc_casadi.fileio import sha256_file

    head = bytes(range(256)) * 4096 * 2  # 2 MiB
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(head + b"tail-a")
    b.write_bytes(head + b"tail-b")
    assert sha256_file(a) == hashlib.sha256(head + b"tail-a").hexdigest()
    assert sha256_file(b) == hashlib.sha256(head + b"tail-b").hexdigest()
    assert sha256_file(a) != sha256_file(b)


def test_atomic_write_text_honours_newline_and_encoding(tmp_path):
    """Kills f06 (newline ignored) and f07 (encoding ignored) of atomic_write_text."""
    from deepc_casadi.fileio import atomic_write_text

    p = tmp_path / "t.csv"
    atomic_write_text(p, "a\nb\n", newline="\r\n")
    assert p.read_bytes() == b"a\r\nb\r\n"
    atomic_write_text(p, "λ=é\n", encoding="utf-16")
    assert p.read_bytes() == "λ=é\n".encode("utf-16")


def test_current_umask_without_proc(monkeypatch):
    """Kills f11 (the fallback without /proc returning a fixed 0o022): where /proc/self/status
    cannot be read the umask is still the process's own."""
    import builtins
    import os

    from deepc_casadi.fileio import current_umask

    real_open = builtins.open

    def no_proc(path, *args, **kw):
        if str(path).startswith("/proc/"):
            raise OSError("no /proc here")
        return real_open(path, *args, **kw)

    monkeypatch.setattr(builtins, "open", no_proc)
    saved = os.umask(0o077)
    try:
        assert current_umask() == 0o077
        assert os.umask(0o077) == 0o077  # and it is left as it was
    finally:
        os.umask(saved)
