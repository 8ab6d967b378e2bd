"""The general DeePC problem (issue 21) against independent formulations.

Every new term of ``DeePC`` (rate weight ``R_delta`` and limits ``du_min``/``du_max``, soft
output bounds, the ``u_ini`` slack, the hard past window, the second regulariser
``lambda_proj``, terminal steps, per-call time-varying bounds, user cost/constraints) alone
and in combinations, against :func:`reference.reference_general` (cvxpy + a KKT-certified
polish, written from the math of docs/problem.md): the cost to 1e-6 relative and the plans,
which are unique because ``Q, R > 0`` make the objective strictly convex in ``(u, y)``.
The rate terms also against a model-based MPC on noise-free data (Coulson's equivalence),
bad input of each term, and the zoo's coupled masses under their ``|Δu| ≤ 2``.

The quick set (``-m "not slow"``) runs one case per term; the sweep over every term, every
``reg_g × reg_y`` and the three solvers is marked slow.
"""

from __future__ import annotations

import inspect

import casadi as ca
import numpy as np
import pytest

from deepc_casadi import DeePC, simulate

from reference import (
    mpc_reference,
    random_data,
    random_system,
    reference_general,
    window_from_sim,
)

SOLVERS = ("proxqp", "osqp", "daqp")
#: constructor bounds that never bind: the sides the per-call bounds are given on
LOOSE = dict(u_min=-10.0, u_max=10.0, y_min=-100.0, y_max=100.0)
#: s28-gen makes the bounds parameters only with a general term or this flag (not in the
#: issue's table; test_per_call_bounds_on_a_plain_controller asks for the issue's API)
PER_CALL_FLAG = (
    {"per_call_bounds": True}
    if "per_call_bounds" in inspect.signature(DeePC.__init__).parameters
    else {}
)
REGS = [(g, y) for g in ("l1", "l2", "projection") for y in ("l1", "l2")]
T_INI, N = 3, 6
COST_RTOL = 1e-6
PLAN_ATOL = 1e-4  # relative to 1 + max|plan| (the plans' convention in test_controller.py)


# --------------------------------------------------------------------------------------------
# problems
# --------------------------------------------------------------------------------------------


class Problem:
    """A random system, noisy data, a noise-free online window and a steady (u_ref, y_ref)."""

    def __init__(self, seed: int, m: int = 2, p: int = 2, noise: float = 0.02) -> None:
        rng = np.random.default_rng(seed)
        self.rng = rng
        self.sys = random_system(3, m, p, rng)
        A, B, C, D = self.sys
        self.u, self.y = random_data(A, B, C, D, 120, rng, u_std=1.0, noise_std=noise)
        self.u_ini, self.y_ini, self.x_t = window_from_sim(A, B, C, D, T_INI, rng, u_std=0.3)
        self.gain = gain = C @ np.linalg.solve(np.eye(3) - A, B) + D
        self.u_ref = 0.4 * rng.standard_normal(m)
        self.y_ref = gain @ self.u_ref  # a steady pair: terminal steps are reachable
        self.m, self.p = m, p
        self.Nc = self.u.shape[0] - T_INI - N + 1
        self.Q = np.diag(np.linspace(1.0, 3.0, p))


def _extra_terms(pb: Problem):
    """A convex quadratic user cost and two affine user constraints, as CasADi callables for
    the library and as matrices on ``z = [vec(u); vec(y); g]`` for the reference; the first
    constraint is made active (it cuts the unconstrained optimum of the window)."""
    m, p, Nc = pb.m, pb.p, pb.Nc
    nuy = N * (m + p)
    rng = np.random.default_rng(99)
    W = 0.5 * rng.standard_normal((2, nuy))
    d = 0.2 * rng.standard_normal(2)
    q_uy = 0.1 * rng.standard_normal(nuy)
    c_g = 1e-3
    P = np.zeros((nuy + Nc, nuy + Nc))
    P[:nuy, :nuy] = W.T @ W
    P[nuy:, nuy:] = c_g * np.ones((Nc, Nc))
    q = np.concatenate([-2.0 * W.T @ d + q_uy, np.zeros(Nc)])
    c0 = float(d @ d)

    def extra_cost(u, y, g):
        z = ca.vertcat(ca.vec(u.T), ca.vec(y.T))  # time-major vec of (N, m) and (N, p)
        return (
            ca.sumsqr(ca.mtimes(ca.DM(W), z) - ca.DM(d))
            + ca.dot(ca.DM(q_uy), z)
            + (c_g * ca.sum1(ca.vec(g)) ** 2)
        )

    a = np.zeros(nuy)
    a[:m] = 1.0  # u_0 summed over the channels ...
    a[N * m : N * m + p] = 0.5  # ... plus half of y_0 summed
    b_inactive = np.zeros(nuy)
    b_inactive[(N - 1) * m] = 1.0  # u_{N-1}[0] <= 50
    return extra_cost, P, q, c0, a, b_inactive


def _term(name: str, pb: Problem):
    """(constructor kwargs, solve kwargs, reference kwargs) of one term (or a combination,
    names joined by "+")."""
    m, p = pb.m, pb.p
    ctor, call, ref = {}, {}, {}
    parts = name.split("+")
    if "terminal" in parts and len(parts) > 1:
        # a steady end the rate limits and per-call bounds can reach: near the last input
        pb.u_ref = np.clip(pb.u_ini[-1], -0.05, 0.1)
        pb.y_ref = pb.gain @ pb.u_ref
    for part in parts:
        if part == "none":
            pass
        elif part == "rate":
            ctor["R_delta"] = np.diag(np.linspace(0.5, 2.0, m)) if m > 1 else 1.5
        elif part == "rate_limits":
            ctor.update(R_delta=0.2, du_min=-0.15 * np.ones(m), du_max=0.1)
        elif part == "soft_y":  # exact penalty, bounds that cut the plan
            ymax = np.abs(pb.y_ref) * 0.5 + 0.05
            ctor.update(y_bounds="soft", lambda_s=0.3, y_min=-ymax, y_max=ymax)
        elif part == "soft_exact":  # the default λ_s on bounds hard ones meet: as hard
            ymax = np.abs(pb.y_ref) * 0.5 + 0.05
            ctor.update(y_bounds="soft", y_min=-ymax, y_max=ymax)
        elif part == "u_slack_l1":
            ctor.update(lambda_u=0.05, reg_u="l1")  # an exact penalty: small to act
        elif part == "u_slack_l2":
            ctor.update(lambda_u=5.0, reg_u="l2")
        elif part == "hard_past":
            ctor["lambda_y"] = None
        elif part == "proj":
            ctor["lambda_proj"] = 0.5
        elif part == "terminal":
            ctor["terminal_steps"] = 2
        elif part == "per_call":
            lo = -np.linspace(0.6, 0.05, N)[:, None] * np.ones(m)  # (N, m): tightening
            hi = np.linspace(0.1, 1.0, N)[:, None] * np.ones(m)
            yhi = (1.0 if "terminal" in parts else 0.6) * np.abs(pb.y_ref) + 0.05
            call.update(u_min=lo, u_max=hi[0], y_min=-3.0 * np.ones(p), y_max=yhi)
            ctor.update(LOOSE, **PER_CALL_FLAG)
        elif part == "extra":
            extra_cost, P, q, c0, a, b_in = _extra_terms(pb)
            ctor["extra_cost"] = extra_cost
            ref["extra_cost"] = (P, q, c0)
            ref["_extra_rows"] = (a, b_in)
        else:
            raise KeyError(part)
    return ctor, call, ref


def _active_limit(pb: Problem, kw: dict, a: np.ndarray) -> float:
    """A bound on ``a' z`` that the unconstrained optimum of ``kw`` violates."""
    free = reference_general(**kw)
    v = float(a @ np.concatenate([free["u"].ravel(), free["y"].ravel()]))
    return v - 0.05 * (1.0 + abs(v))


_CASES: dict = {}


def _case(name, reg_g, reg_y, seed=0, m=2, p=2):
    """Problem, constructor kwargs, solve kwargs and the reference answer of one case
    (computed once per case: the three solvers share it; read-only)."""
    key = (name, reg_g, reg_y, seed, m, p)
    if key not in _CASES:
        _CASES[key] = _new_case(name, reg_g, reg_y, seed, m, p)
    return _CASES[key]


def _new_case(name, reg_g, reg_y, seed, m, p):
    pb = Problem(seed, m=m, p=p)
    ctor, call, ref = _term(name, pb)
    # λ_y small enough that the ℓ1 slack acts on these noisy data (a hard window differs)
    base = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=0.5, reg_g=reg_g, reg_y=reg_y)
    base.update(ctor)
    skip = ("extra_cost", "extra_constraints", "per_call_bounds")
    rkw = dict(
        u_data=pb.u, y_data=pb.y, T_ini=T_INI, N=N, u_ini=pb.u_ini, y_ini=pb.y_ini,
        y_ref=pb.y_ref, u_ref=pb.u_ref,
    )  # fmt: skip
    rkw.update({k: v for k, v in base.items() if k not in skip})
    rkw.update(call)  # this call's bounds replace the constructor's
    if "extra_cost" in ref:
        rkw["extra_cost"] = ref["extra_cost"]
        a, b_in = ref["_extra_rows"]
        nz = N * (m + p) + pb.Nc
        a_z, b_z = np.zeros(nz), np.zeros(nz)
        a_z[: a.size], b_z[: b_in.size] = a, b_in
        lim = _active_limit(pb, rkw, a)
        rkw["extra_constraints"] = (np.vstack([a_z, b_z]), np.array([-lim, -50.0]))

        def extra_constraints(u, y, g):
            z = ca.vertcat(ca.vec(u.T), ca.vec(y.T))
            return [ca.dot(ca.DM(a), z) - lim, ca.dot(ca.DM(b_in), z) - 50.0]

        base["extra_constraints"] = extra_constraints
    return pb, base, call, reference_general(**rkw)


def _build(name, reg_g, reg_y, solver, seed=0, m=2, p=2):
    """Controller, solve kwargs and the reference answer of one case."""
    pb, base, call, ref = _case(name, reg_g, reg_y, seed=seed, m=m, p=p)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, solver=solver, **base)
    return pb, ctrl, call, ref


def _assert_matches(sol, ref, reg_g):
    assert sol.status == "solved", sol.info
    assert sol.cost == pytest.approx(ref["cost"], rel=COST_RTOL), (sol.cost, ref["cost"])
    for key in ("u", "y"):
        scale = 1.0 + np.abs(ref[key]).max()
        np.testing.assert_allclose(getattr(sol, key), ref[key], atol=PLAN_ATOL * scale)
    if reg_g == "l2":  # strictly convex in g as well
        np.testing.assert_allclose(sol.g, ref["g"], atol=1e-5 * np.abs(ref["g"]).max())


TERMS = [
    "rate",
    "rate_limits",
    "soft_y",
    "soft_exact",
    "u_slack_l1",
    "u_slack_l2",
    "hard_past",
    "proj",
    "terminal",
    "per_call",
    "extra",
]
COMBOS = [
    "rate_limits+soft_y",
    "hard_past+u_slack_l1+proj",
    "rate+terminal+per_call",
    "rate_limits+soft_y+u_slack_l2+proj+terminal+extra",
]
QUICK = [
    ("none", "l1", "l1", "proxqp"),
    ("rate", "l2", "l1", "proxqp"),
    ("rate_limits", "l1", "l2", "daqp"),
    ("soft_y", "projection", "l1", "osqp"),
    ("u_slack_l1", "l2", "l2", "daqp"),
    ("hard_past", "l1", "l1", "proxqp"),
    ("proj", "l1", "l1", "osqp"),
    ("terminal", "l2", "l1", "proxqp"),
    ("per_call", "projection", "l2", "daqp"),
    ("extra", "l2", "l1", "proxqp"),
    ("rate_limits+soft_y+u_slack_l2+proj+terminal+extra", "l1", "l1", "daqp"),
]


@pytest.mark.parametrize("name,reg_g,reg_y,solver", QUICK)
def test_term_matches_reference(name, reg_g, reg_y, solver):
    pb, ctrl, call, ref = _build(name, reg_g, reg_y, solver)
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, **call)
    _assert_matches(sol, ref, reg_g)


#: the ℓ1 problems the Fenchel dual with the plan terms carries (no lambda_proj, no user cost)
DUAL_TERMS = [
    "rate",
    "rate_limits",
    "soft_y",
    "u_slack_l1",
    "u_slack_l2",
    "hard_past",
    "terminal",
    "per_call",
    "rate_limits+soft_y",
    "rate+terminal+per_call",
    "soft_y+per_call",
    "hard_past+u_slack_l1",
    "rate_limits+u_slack_l2+terminal",
    "proj",
    "extra",
    "hard_past+u_slack_l1+proj",
    "rate_limits+soft_y+u_slack_l2+proj+terminal+extra",
]


@pytest.mark.parametrize("name", DUAL_TERMS)
@pytest.mark.parametrize(
    "form,solver",
    [("L1DualTerms", "proxqp"), ("L1DualTerms", "daqp"), ("FullPrimal", "proxqp")],
)
def test_l1_general_forms_match_the_reference(name, form, solver, monkeypatch):
    """ℓ1 with the plan terms is written as the dual with the plan terms; it, and the full
    primal (the registry's last resort, forced here), match the reference."""
    import deepc_casadi.forms as forms

    if form == "FullPrimal":
        monkeypatch.setattr(forms, "GENERAL", [forms.ReducedPrimal, forms.FullPrimal])
    pb, ctrl, call, ref = _build(name, "l1", "l1", solver, seed=4)
    assert type(ctrl.form).__name__ == form
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, **call)
    _assert_matches(sol, ref, "l1")


@pytest.mark.parametrize("solver", ["proxqp", "daqp"])
def test_l1_user_constraints_on_the_plans_use_the_dual(solver):
    """A user constraint on (u, y) only (not on g) keeps the ℓ1 problem on the dual with the
    plan terms; the constraint binds and the answer matches the reference."""
    from deepc_casadi.forms import L1DualTerms

    pb = Problem(3)
    m, p = pb.m, pb.p
    base = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=0.5, reg_g="l1", reg_y="l1", R_delta=0.5)
    rkw = dict(u_data=pb.u, y_data=pb.y, T_ini=T_INI, N=N, u_ini=pb.u_ini, y_ini=pb.y_ini,
               y_ref=pb.y_ref, u_ref=pb.u_ref, **base)  # fmt: skip
    a = np.zeros(N * (m + p))
    a[0], a[N * m] = 1.0, 0.5  # u_0[0] + y_0[0] / 2
    lim = _active_limit(pb, rkw, a)
    a_z = np.zeros(N * (m + p) + pb.Nc)
    a_z[: a.size] = a
    ref = reference_general(**rkw, extra_constraints=(a_z[None, :], np.array([-lim])))

    def cons(u, y, g):
        return [u[0, 0] + 0.5 * y[0, 0] - lim]

    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, solver=solver, extra_constraints=cons,
                 **base)  # fmt: skip
    assert isinstance(ctrl.form, L1DualTerms)
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref)
    _assert_matches(sol, ref, "l1")
    assert sol.u[0, 0] + 0.5 * sol.y[0, 0] == pytest.approx(lim, abs=1e-7)


#: ℓ1 with the terms that read g itself: lambda_proj, a user cost (quadratic with a linear
#: part), a user constraint on g; all on the dual with the plan terms
G_TERMS = ["proj", "extra", "proj+extra", "rate_limits+proj+extra", "hard_past+proj"]


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("reg_y", ["l1", "l2"])
@pytest.mark.parametrize("seed", [0, 5, 21])
@pytest.mark.parametrize("name", G_TERMS)
def test_l1_terms_on_g_use_the_dual_and_match_the_reference(name, seed, reg_y, solver):
    """``lambda_proj`` and ``extra_cost`` with ``reg_g="l1"`` are carried by the dual with the
    plan terms (``‖K g‖²`` pieces; the cost's linear part absorbed into their offsets, its
    constant into the certificate): cost equal to the reference to 1e-6 on random systems."""
    from deepc_casadi.forms import L1DualTerms

    pb, ctrl, call, ref = _build(name, "l1", reg_y, solver, seed=seed)
    assert isinstance(ctrl.form, L1DualTerms)
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, **call)
    _assert_matches(sol, ref, "l1")


@pytest.mark.parametrize("solver", SOLVERS)
def test_l1_user_terms_with_parameters_on_the_dual(solver):
    """A user cost whose linear part moves with ``params`` (a per-call input target) and a
    user constraint that reads ``g``: the dual with the plan terms, each call equal to the
    reference of its values (the absorbed constant depends on the parameters)."""
    from deepc_casadi.forms import L1DualTerms

    pb = Problem(13)
    m, p, Nc = pb.m, pb.p, pb.Nc
    nz, w = N * (m + p) + Nc, 0.7

    def cost(u, y, g, prm):
        return w * ca.sumsqr(u - prm["target"])

    def cons(u, y, g, prm):
        return [ca.sum1(g) - prm["cap"]]

    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, reg_g="l1", solver=solver)
    defaults = {"target": np.zeros((N, m)), "cap": np.array(10.0)}
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, **kw, extra_cost=cost,
                 extra_constraints=cons, params=defaults)  # fmt: skip
    assert isinstance(ctrl.form, L1DualTerms)
    a = np.zeros(nz)
    a[N * (m + p) :] = 1.0  # Σ g
    P = np.zeros((nz, nz))
    P[: N * m, : N * m] = w * np.eye(N * m)
    rkw = {k: v for k, v in kw.items() if k != "solver"}
    args = (pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref)
    free = reference_general(*args, u_ref=pb.u_ref, **rkw)
    for target, cap in ((0.3 * np.ones((N, m)), free["g"].sum() - 0.05),
                        (np.linspace(-0.4, 0.4, N * m).reshape(N, m), 10.0)):  # fmt: skip
        tv = target.ravel()
        q = np.zeros(nz)
        q[: N * m] = -2 * w * tv
        ref = reference_general(*args, u_ref=pb.u_ref, **rkw, extra_cost=(P, q, w * tv @ tv),
                                extra_constraints=(a[None, :], np.array([-cap])))  # fmt: skip
        sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref,
                         params={"target": target, "cap": cap})  # fmt: skip
        _assert_matches(sol, ref, "l1")


def test_l1_user_cost_the_dual_cannot_carry_uses_the_full_primal():
    """A linear term in ``g`` outside the range of every quadratic's rows (no curvature in
    that direction) cannot be absorbed: the registry picks the full primal, which matches."""
    from deepc_casadi.forms import FullPrimal

    pb = Problem(3)
    c = np.random.default_rng(3).standard_normal(pb.Nc) * 1e-3
    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, reg_g="l1")
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, **kw,
                 extra_cost=lambda u, y, g: ca.dot(ca.DM(c), g))  # fmt: skip
    assert isinstance(ctrl.form, FullPrimal)
    nz = N * (pb.m + pb.p) + pb.Nc
    q = np.concatenate([np.zeros(N * (pb.m + pb.p)), c])
    ref = reference_general(pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref,
                            **kw, extra_cost=(np.zeros((nz, nz)), q, 0.0))  # fmt: skip
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref)
    _assert_matches(sol, ref, "l1")


@pytest.mark.slow
@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("reg_g,reg_y", REGS)
@pytest.mark.parametrize("name", ["none", *TERMS, *COMBOS])
def test_every_term_every_regulariser_every_solver(name, reg_g, reg_y, solver):
    for seed, (m, p) in ((1, (1, 2)), (2, (2, 1))):
        pb, ctrl, call, ref = _build(name, reg_g, reg_y, solver, seed=seed, m=m, p=p)
        sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, **call)
        _assert_matches(sol, ref, reg_g)


# --------------------------------------------------------------------------------------------
# what each term does, beyond the reference's cost
# --------------------------------------------------------------------------------------------


def test_the_reference_without_new_terms_is_the_old_reference():
    """reference_general with none of the new terms = reference_deepc (the tested one)."""
    from reference import reference_deepc

    pb = Problem(3)
    for reg_g, reg_y in REGS:
        kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, reg_g=reg_g, reg_y=reg_y,
                  u_ref=pb.u_ref, u_min=-0.8, u_max=0.8)  # fmt: skip
        a = reference_deepc(pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref, **kw)
        b = reference_general(pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref, **kw)
        assert b["certified"]
        assert b["cost"] == pytest.approx(a["cost"], rel=1e-9)
        np.testing.assert_allclose(b["u"], a["u"], atol=1e-7)


def test_the_reference_extra_terms_reproduce_its_rate_terms():
    """The reference's matrix user terms, written to be R_delta and the du limits, give the
    reference's own R_delta and du answer (two paths through reference_general)."""
    pb = Problem(4, m=1, p=2)
    nz = N * (pb.m + pb.p) + pb.Nc
    Dd = np.eye(N) - np.eye(N, k=-1)  # m = 1: Δu = Dd u - d0
    d0 = np.zeros(N)
    d0[0] = pb.u_ini[-1, 0]
    Su = np.zeros((N, nz))
    Su[:, :N] = np.eye(N)
    rd = 0.7
    P = rd * (Dd @ Su).T @ (Dd @ Su)
    q = -2 * rd * (Dd @ Su).T @ d0
    c0 = rd * float(d0 @ d0)
    A_c = np.vstack([Dd @ Su, -(Dd @ Su)])
    b_c = np.concatenate([-(0.1 + d0), -(0.15 - d0)])
    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, u_ref=pb.u_ref, reg_g="l2")
    args = (pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref)
    a = reference_general(*args, R_delta=rd, du_min=-0.15, du_max=0.1, **kw)
    b = reference_general(*args, extra_cost=(P, q, c0), extra_constraints=(A_c, b_c), **kw)
    assert a["certified"] and b["certified"]
    assert np.abs(np.diff(np.r_[pb.u_ini[-1, 0], a["u"][:, 0]])).max() > 0.1 - 1e-9  # active
    assert b["cost"] == pytest.approx(a["cost"], rel=1e-9)
    np.testing.assert_allclose(b["u"], a["u"], atol=1e-8)


def test_reference_soft_bounds_are_an_exact_penalty():
    """Soft bounds with a large λ_s on feasible bounds = hard bounds; with a small λ_s the
    slack is positive exactly where the bound is crossed and its cost is λ_s Σ s."""
    pb = Problem(5)
    ymax = 0.5 * np.abs(pb.y_ref) + 0.05
    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, u_ref=pb.u_ref, reg_g="l2",
              y_min=-ymax, y_max=ymax)  # fmt: skip
    args = (pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref)
    hard = reference_general(*args, **kw)
    exact = reference_general(*args, y_bounds="soft", lambda_s=1e4, **kw)
    assert exact["cost"] == pytest.approx(hard["cost"], rel=1e-8)
    assert np.abs(exact["s"]).max() <= 1e-8
    loose = reference_general(*args, y_bounds="soft", lambda_s=0.3, **kw)
    s, y = loose["s"], loose["y"]
    assert s.max() > 1e-3 and s.min() >= -1e-12 and loose["cost"] < hard["cost"]
    viol = np.maximum(y - ymax, -ymax - y).clip(0.0)
    np.testing.assert_allclose(s, viol, atol=1e-8)


@pytest.mark.parametrize("solver", ["proxqp", "daqp"])
def test_soft_bounds_solve_what_hard_bounds_cannot(solver):
    """Noise-free data and a hard past window fix the first plan output y_0 = C x_t; with
    y_max below it hard bounds are infeasible (reported as such), soft ones are solved with
    s_0 > 0, matching the reference."""
    pb = Problem(6, noise=0.0)
    A, B, C, D = pb.sys
    y0 = C @ pb.x_t
    ymax = y0 - 0.1 * (1 + np.abs(y0))  # below y_0 in every channel
    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=None, reg_g="l2", y_max=ymax)
    hard = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, solver=solver, **kw)
    sol = hard.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref)
    assert not sol.solved and "infeasible" in sol.status.lower()
    soft = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, solver=solver, y_bounds="soft", **kw)
    sol = soft.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref)
    ref = reference_general(pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref,
                            u_ref=pb.u_ref, y_bounds="soft", **kw)  # fmt: skip
    assert ref["s"][0].min() > 0.05
    _assert_matches(sol, ref, "l2")


def test_hard_past_window_holds_exactly():
    """lambda_y=None: Yp g = y_ini and Up g = u_ini to the check tolerance, no σ_y."""
    pb = Problem(7)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, Q=pb.Q, R=0.5, lambda_y=None)
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref)
    assert sol.status == "solved", sol.info
    Yp, Up = ctrl.spec.Yp, ctrl.spec.Up
    scale = 1 + np.abs(pb.y_ini).max()
    np.testing.assert_allclose(Yp @ sol.g, pb.y_ini.ravel(), atol=1e-6 * scale)
    np.testing.assert_allclose(Up @ sol.g, pb.u_ini.ravel(), atol=1e-6 * scale)


def test_terminal_steps_pin_the_plan_end():
    pb = Problem(8)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, Q=pb.Q, R=0.5, reg_g="l2",
                 terminal_steps=2)  # fmt: skip
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref)
    assert sol.status == "solved", sol.info
    np.testing.assert_allclose(sol.y[-2:], np.tile(pb.y_ref, (2, 1)), atol=1e-6)
    np.testing.assert_allclose(sol.u[-2:], np.tile(pb.u_ref, (2, 1)), atol=1e-6)


def test_per_call_bounds_change_without_a_rebuild():
    """Three calls on one controller: time-varying bounds, other bounds, none; each equals
    the reference with the bounds of that call (the generated code is not rebuilt)."""
    pb = Problem(9)
    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, reg_g="l2", **LOOSE)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, **kw, **PER_CALL_FLAG)
    form, evaluator = ctrl.form, ctrl.evaluator
    lo = -np.linspace(0.8, 0.1, N)[:, None] * np.ones(pb.m)
    calls = [
        dict(u_min=lo, u_max=np.linspace(0.05, 0.6, N)[:, None] * np.ones(pb.m)),
        dict(
            u_min=np.full(pb.m, -0.2),
            u_max=0.2 * np.ones(pb.m),
            y_max=0.5 * np.abs(pb.y_ref) + 0.05,
        ),
        {},
    ]
    args = (pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref)
    costs = []
    for call in calls:
        sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, **call)
        ref = reference_general(*args, u_ref=pb.u_ref, **{**kw, **call})
        _assert_matches(sol, ref, "l2")
        costs.append(ref["cost"])
        if "u_min" in call:
            assert np.all(sol.u >= np.broadcast_to(call["u_min"], sol.u.shape) - 1e-6)
            assert np.all(sol.u <= np.broadcast_to(call["u_max"], sol.u.shape) + 1e-6)
    assert costs[0] > costs[2] + 1e-3 and costs[1] > costs[2] + 1e-3  # the bounds bite
    assert ctrl.form is form and ctrl.evaluator is evaluator  # the same generated code


@pytest.mark.parametrize("reg_g", ["l2", "l1"])
@pytest.mark.parametrize("ctor", [LOOSE, {}], ids=["bounded-sides", "no-bounds"])
def test_per_call_bounds_on_a_plain_controller(ctor, reg_g):
    """The issue's API: ``solve(..., u_min=, u_max=, y_min=, y_max=)`` on a controller
    built with none of the other terms (and on sides not bounded at construction; ℓ1: the
    dual with the plan terms, whose absent sides are multipliers fixed at 0)."""
    pb = Problem(10)
    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, reg_g=reg_g)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, **kw, **ctor)
    call = dict(u_min=np.full(pb.m, -0.2), u_max=np.linspace(0.05, 0.6, N)[:, None] * np.ones(pb.m),
                y_max=0.5 * np.abs(pb.y_ref) + 0.05)  # fmt: skip
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, **call)
    ref = reference_general(pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref,
                            u_ref=pb.u_ref, **{**kw, **ctor, **call})  # fmt: skip
    _assert_matches(sol, ref, reg_g)
    assert type(ctrl.form).__name__ == {"l1": "L1DualTerms", "l2": "ReducedPrimal"}[reg_g]


#: per-call bounds in every accepted shape, ±inf entries a side without a bound (issue 21,
#: remainder): a scalar, (m,)/(p,) with an infinite channel, (N, m) with infinite steps
INF_CALLS = {
    "scalar": dict(u_min=-0.2, u_max=0.25),
    "channel-inf": dict(u_min=[-0.2, -np.inf], y_max=[np.inf, 0.1]),
    "steps-inf": dict(
        u_max=np.where(np.arange(N)[:, None] % 2 == 0, 0.15, np.inf) * np.ones((N, 2)),
        y_min=-np.inf,
    ),
}
#: constructor bounds that bind: a per-call ±inf must remove them, not keep them
TIGHT = dict(u_min=-0.1, u_max=0.1, y_max=0.05)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("reg_g", ["l1", "l2", "projection"])
@pytest.mark.parametrize(
    "ctor",
    [{"R_delta": 0.3, **TIGHT}, {}, {"per_call_bounds": True, **TIGHT}],
    ids=["term+tight", "plain", "flag+tight"],
)
@pytest.mark.parametrize("call", list(INF_CALLS), ids=list(INF_CALLS))
def test_per_call_bounds_any_shape_and_inf(call, ctor, reg_g, solver):
    """``solve(..., u_min=0.3)`` (a scalar, as the constructor takes) and ±inf entries (a side
    without a bound in this call, which replaces the constructor's side) equal the reference
    with those bounds, on every form and solver; make_step applies the plan's first input."""
    pb = Problem(10)
    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, reg_g=reg_g, solver=solver, **ctor)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, **kw)
    bounds = {**{k: v for k, v in ctor.items() if k in TIGHT}, **INF_CALLS[call]}
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, **INF_CALLS[call])
    rkw = {k: v for k, v in kw.items() if k not in ("solver", "per_call_bounds", *TIGHT)}
    ref = reference_general(pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref,
                            u_ref=pb.u_ref, **rkw, **bounds)  # fmt: skip
    _assert_matches(sol, ref, reg_g)
    u0 = ctrl.make_step(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, **INF_CALLS[call])
    assert ctrl.last_step_status == "solved"
    np.testing.assert_allclose(u0, ref["u"][0], atol=PLAN_ATOL * (1 + np.abs(ref["u"]).max()))


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_a_per_call_inf_removes_a_binding_constructor_bound():
    """The tight constructor ``y_max`` binds; ``y_max=inf`` per call gives the unbounded
    problem's lower cost, the next call without it the constructor's again (the reused
    active set of the bounded call names rows this call leaves unbounded: no inf reaches
    the polish's KKT solve)."""
    pb = Problem(10)
    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, reg_g="l1", R_delta=0.3)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, y_max=0.05, **kw)
    args = (pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref)
    free = reference_general(*args, u_ref=pb.u_ref, **kw)
    tight = reference_general(*args, u_ref=pb.u_ref, y_max=0.05, **kw)
    assert free["cost"] < tight["cost"] - 1e-3  # the bound binds
    for call, ref in ((dict(y_max=np.inf), free), ({}, tight), (dict(y_max=[np.inf] * 2), free)):
        sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, **call)
        _assert_matches(sol, ref, "l1")


def test_to_function_takes_scalar_and_inf_bounds():
    """The Function's bound inputs are ``(N, m)``/``(N, p)``; a scalar is broadcast by
    CasADi and ±inf entries are sides without a bound, as in solve()."""
    pb = Problem(16)
    for reg_g in ("l1", "l2"):
        ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, Q=pb.Q, R=0.5, lambda_g=0.2,
                     lambda_y=50.0, reg_g=reg_g, R_delta=0.5, **TIGHT)  # fmt: skip
        f = ctrl.to_function()
        y_max = np.tile([np.inf, 0.1], (N, 1))
        sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, u_min=-0.3,
                         u_max=np.inf, y_min=-np.inf, y_max=y_max)  # fmt: skip
        assert sol.solved, sol.status
        out = f(u_ini=pb.u_ini, y_ini=pb.y_ini, y_ref=pb.y_ref, u_ref=pb.u_ref, lambda_g=0.2,
                lambda_y=50.0, u_min=-0.3, u_max=np.inf, y_min=-np.inf, y_max=y_max)  # fmt: skip
        u_plan = np.asarray(out["u_plan"]).reshape(sol.u.shape)
        np.testing.assert_allclose(u_plan, sol.u, atol=1e-5 * (1 + np.abs(sol.u).max()))


# --------------------------------------------------------------------------------------------
# Coulson's equivalence with the rate terms
# --------------------------------------------------------------------------------------------


def _coulson(reg_g: str, lambda_y, solver: str, seed: int = 11):
    rng = np.random.default_rng(seed)
    n, m, p = 3, 1, 2
    A, B, C, D = random_system(n, m, p, rng)
    u, y = random_data(A, B, C, D, 150, rng)
    Ti, Nh = 4, 8
    Q, R, Rd = np.diag([2.0, 1.0]), 0.3, 0.8
    lam = {"l1": 1e-7, "l2": 1e-10, "projection": 1e-6}[reg_g]
    ctrl = DeePC(u, y, T_ini=Ti, horizon=Nh, Q=Q, R=R, lambda_g=lam, lambda_y=lambda_y,
                 reg_g=reg_g, reg_y="l2", order=n, solver=solver, R_delta=Rd,
                 du_min=-0.15, du_max=0.12)  # fmt: skip
    active = 0
    for _ in range(3):
        u_ini, y_ini, x_t = window_from_sim(A, B, C, D, Ti, rng, u_std=0.3)
        y_ref = 2.0 * rng.normal(size=p)
        mpc = mpc_reference(A, B, C, D, x_t, Nh, y_ref, Q, R, R_delta=Rd, du_min=-0.15,
                            du_max=0.12, u_prev=u_ini[-1])  # fmt: skip
        assert mpc["certified"]
        du = np.diff(np.r_[u_ini[-1:], mpc["u"]], axis=0)
        active += int(np.any(np.isclose(du, 0.12, atol=1e-9) | np.isclose(du, -0.15, atol=1e-9)))
        sol = ctrl.solve(u_ini, y_ini, y_ref)
        assert sol.solved, sol.status
        np.testing.assert_allclose(sol.u, mpc["u"], atol=1e-6)
        np.testing.assert_allclose(sol.y, mpc["y"], atol=1e-6)
    assert active >= 2  # the rate limits are what the plans meet


def test_reference_rate_terms_equal_the_model_based_mpc():
    """The two references agree (Coulson): reference_general on noise-free data with the hard
    past window and a tiny ℓ2 λ_g = mpc_reference with the same Δu cost and limits."""
    rng = np.random.default_rng(11)
    A, B, C, D = random_system(3, 1, 2, rng)
    u, y = random_data(A, B, C, D, 150, rng)
    u_ini, y_ini, x_t = window_from_sim(A, B, C, D, 4, rng, u_std=0.3)
    y_ref = 2.0 * rng.normal(size=2)
    kw = dict(R_delta=0.8, du_min=-0.15, du_max=0.12)
    mpc = mpc_reference(A, B, C, D, x_t, 8, y_ref, np.diag([2.0, 1.0]), 0.3, u_prev=u_ini[-1],
                        **kw)  # fmt: skip
    ref = reference_general(u, y, 4, 8, u_ini, y_ini, y_ref, Q=np.diag([2.0, 1.0]), R=0.3,
                            lambda_g=1e-10, lambda_y=None, reg_g="l2", **kw)  # fmt: skip
    np.testing.assert_allclose(ref["u"], mpc["u"], atol=1e-6)
    assert ref["cost"] == pytest.approx(mpc["cost"], rel=1e-6)


@pytest.mark.parametrize("reg_g", ["l1", "l2", "projection"])
def test_coulson_equivalence_with_rate_terms(reg_g):
    _coulson(reg_g, None, "proxqp")


@pytest.mark.slow
@pytest.mark.parametrize("solver", SOLVERS)
# an ℓ2 slack moves the plan from the MPC's by O(1/λ_y) (1.2e-6 at λ_y = 1e6 in the
# reference itself), so the soft variant is 1e8
@pytest.mark.parametrize("lambda_y", [None, 1e8], ids=["hard", "l2-1e8"])
@pytest.mark.parametrize("reg_g", ["l1", "l2", "projection"])
def test_coulson_equivalence_with_rate_terms_sweep(reg_g, lambda_y, solver):
    _coulson(reg_g, lambda_y, solver, seed=12)


# --------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    return Problem(0)


BAD_CTOR = [
    ("R_delta", dict(R_delta=np.ones(3))),
    ("R_delta", dict(R_delta=np.nan)),
    ("R_delta", dict(R_delta=-1.0)),
    ("R_delta", dict(R_delta=np.array([[1.0, 2.0], [0.0, 1.0]]))),
    ("du_min", dict(du_min=np.zeros(3))),
    ("du_max", dict(du_max=np.nan)),
    ("du_m", dict(du_min=0.5, du_max=0.1)),
    ("y_bounds", dict(y_bounds="medium")),
    ("lambda_s", dict(y_bounds="soft", lambda_s=-1.0)),
    ("lambda_s", dict(y_bounds="soft", lambda_s=np.nan)),
    ("lambda_u", dict(lambda_u=-1.0)),
    ("lambda_u", dict(lambda_u=np.nan)),
    ("reg_u", dict(lambda_u=1.0, reg_u="l3")),
    ("lambda_y", dict(lambda_y=np.nan)),
    ("lambda_proj", dict(lambda_proj=-1.0)),
    ("lambda_proj", dict(lambda_proj=np.nan)),
    ("terminal_steps", dict(terminal_steps=-1)),
    ("terminal_steps", dict(terminal_steps=N + 1)),
    ("terminal_steps", dict(terminal_steps=1.5)),
    ("extra_cost", dict(extra_cost=3.0)),
    ("extra_cost", dict(extra_cost=lambda u, y, g: -ca.sumsqr(u))),  # concave
    ("extra_cost", dict(extra_cost=lambda u, y, g: ca.sumsqr(u) ** 2)),  # quartic
    ("extra_cost", dict(extra_cost=lambda u, y, g: ca.sin(u[0, 0]))),
    ("extra_cost", dict(extra_cost=lambda u, y, g: u)),  # not a scalar
    ("extra_cost", dict(extra_cost=lambda u, y, g: u[0, 0] * y[0, 0])),  # indefinite
    ("extra_constraints", dict(extra_constraints=5)),
    ("extra_constraints", dict(extra_constraints=lambda u, y, g: [u[0, 0] ** 2 - 1.0])),
    ("extra_constraints", dict(extra_constraints=lambda u, y, g: [ca.fabs(u[0, 0]) - 1.0])),
    ("hankel_rank", dict(hankel_rank=10_000)),
]


@pytest.mark.parametrize("arg,kw", BAD_CTOR, ids=[f"{a}-{i}" for i, (a, _) in enumerate(BAD_CTOR)])
def test_bad_term_is_refused_naming_it(small, arg, kw):
    with pytest.raises((ValueError, TypeError), match=arg):
        DeePC(small.u, small.y, T_ini=T_INI, horizon=N, **kw)


BAD_CALL = [
    ("u_min", dict(u_min=np.zeros((N + 1, 2)))),
    ("u_max", dict(u_max=np.zeros(3))),
    ("y_min", dict(y_min=np.full(2, np.nan))),
    ("y_max", dict(y_max=np.zeros((N, 3)))),
    ("u_m", dict(u_min=1.0, u_max=0.0)),
    ("y_m", dict(y_min=np.ones((N, 2)), y_max=np.zeros((N, 2)))),
    ("u_min", dict(u_min=np.inf)),
    ("y_max", dict(y_max=[0.0, -np.inf])),
    ("u_max", dict(u_max=np.zeros((N, 2, 1)))),
    ("y_min", dict(y_min="low")),
]


@pytest.mark.parametrize("arg,kw", BAD_CALL, ids=[f"{a}-{i}" for i, (a, _) in enumerate(BAD_CALL)])
def test_bad_per_call_bound_is_refused_naming_it(small, arg, kw):
    ctrl = DeePC(small.u, small.y, T_ini=T_INI, horizon=N, reg_g="l2")
    form = ctrl.form
    with pytest.raises((ValueError, TypeError), match=arg):
        ctrl.solve(small.u_ini, small.y_ini, small.y_ref, **kw)
    assert ctrl.form is form  # refused before the controller adds rows for the bounds


# --------------------------------------------------------------------------------------------
# the zoo's coupled masses with the peer's |Δu| <= 2
# --------------------------------------------------------------------------------------------


def _coupled_masses(steps: int, **extra):
    from plants.zoo import coupled_masses

    case = coupled_masses(noisy=True, seed=0, steps=steps)
    ctrl = DeePC(**case.deepc_kwargs(), **extra)
    res = simulate(case.plant, ctrl, steps=steps, reference=case.reference, noise=case.noise,
                   x0=case.x0, seed=1)  # fmt: skip
    return case, res


def test_coupled_masses_with_rate_limits_closed_loop():
    """The peer's |Δu| <= 2 (idle here: this loop moves at most 0.59 per step without it)."""
    case, res = _coupled_masses(140, du_min=-2.0, du_max=2.0)
    controlled = res.status[res.control_start :]
    assert controlled and all(s == "solved" for s in controlled), sorted(set(controlled))
    du = np.diff(res.u[res.control_start - 1 :], axis=0)
    assert np.abs(du).max() <= 2.0 + 1e-6
    assert np.all(np.abs(res.u) <= 5.0 + 1e-9)
    # it still follows the position step (x1 -> 1.0 at t = 100 steps)
    assert abs(res.y_true[-1, 0] - 1.0) < 0.1


@pytest.mark.slow
def test_coupled_masses_peer_run_with_rate_limits():
    """The case's whole 600-step run (both position steps) with |Δu| <= 2."""
    case, res = _coupled_masses(600, du_min=-2.0, du_max=2.0)
    controlled = res.status[res.control_start :]
    assert all(s == "solved" for s in controlled), sorted(set(controlled))
    assert np.abs(np.diff(res.u[res.control_start - 1 :], axis=0)).max() <= 2.0 + 1e-6
    assert abs(res.y_true[-1, 0] + 0.5) < 0.1 and abs(res.y_true[-1, 2] - 0.5) < 0.1


@pytest.mark.parametrize("solver", ["proxqp", "daqp", pytest.param("osqp", marks=pytest.mark.slow)])
def test_coupled_masses_with_binding_rate_limits(solver):
    """|Δu| <= 0.2, a limit the loop meets (24 of the 136 controlled steps): every step
    certified, the limit held, the step still followed."""
    case, res = _coupled_masses(140, du_min=-0.2, du_max=0.2, solver=solver)
    controlled = res.status[res.control_start :]
    assert all(s == "solved" for s in controlled), sorted(set(controlled))
    du = np.abs(np.diff(res.u[res.control_start - 1 :], axis=0))
    assert du.max() <= 0.2 + 1e-6 and int(np.sum(du >= 0.2 - 1e-6)) >= 10
    assert abs(res.y_true[-1, 0] - 1.0) < 0.1


# --------------------------------------------------------------------------------------------
# user-term parameters, sensitivity() and to_function() on the general problem
# --------------------------------------------------------------------------------------------


def test_user_term_parameters_per_call():
    """``params``: a cost ``w‖u - θ_u‖²`` with a per-call target ``θ_u`` (N, m) and an affine
    constraint ``Σ_k u_k[0] <= θ_c``; two calls with other values on one controller, each
    equal to the reference with the matrices of that call's values."""
    pb = Problem(13)
    m, p, Nc = pb.m, pb.p, pb.Nc
    nz = N * (m + p) + Nc
    w = 0.7

    def cost(u, y, g, prm):
        return w * ca.sumsqr(u - prm["target"])

    def cons(u, y, g, prm):
        return [ca.sum1(u[:, 0]) - prm["cap"]]

    defaults = {"target": np.zeros((N, m)), "cap": np.array(10.0)}
    kw = dict(Q=pb.Q, R=0.5, lambda_g=0.2, lambda_y=50.0, reg_g="l2")
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, **kw, extra_cost=cost,
                 extra_constraints=cons, params=defaults)  # fmt: skip
    a = np.zeros(nz)
    a[0 : N * m : m] = 1.0  # Σ_k u_k[0]
    P = np.zeros((nz, nz))
    P[: N * m, : N * m] = w * np.eye(N * m)
    args = (pb.u, pb.y, T_INI, N, pb.u_ini, pb.y_ini, pb.y_ref)
    for target, cap in (
        (0.3 * np.ones((N, m)), -0.5),
        (np.linspace(-0.4, 0.4, N * m).reshape(N, m), 0.2),
    ):
        tv = target.ravel()  # time-major, as vec(u)
        q = np.zeros(nz)
        q[: N * m] = -2 * w * tv
        ref = reference_general(*args, u_ref=pb.u_ref, **kw, extra_cost=(P, q, w * tv @ tv),
                                extra_constraints=(a[None, :], np.array([-cap])))  # fmt: skip
        assert ref["u"][:, 0].sum() == pytest.approx(cap, abs=1e-8)  # the constraint is active
        sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref,
                         params={"target": target, "cap": cap})  # fmt: skip
        _assert_matches(sol, ref, "l2")


@pytest.mark.parametrize("reg_g", ["l2", "l1"])
def test_sensitivity_of_the_general_problem_by_finite_differences(reg_g):
    """``sensitivity()`` of a plan with the rate weight, an active rate limit and a soft
    bound: ∂u/∂y_ref equals central differences of the solved plans (same active set; ℓ1:
    the dual with the plan terms, ``g`` from its row multipliers)."""
    pb = Problem(14)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, Q=pb.Q, R=0.5, lambda_g=0.2,
                 lambda_y=50.0, reg_g=reg_g, R_delta=0.5, du_min=-0.15, du_max=0.1,
                 y_bounds="soft", lambda_s=0.3, y_max=0.5 * np.abs(pb.y_ref) + 0.05)  # fmt: skip
    r = np.tile(pb.y_ref, (N, 1))
    sol = ctrl.solve(pb.u_ini, pb.y_ini, r, u_ref=pb.u_ref)
    assert sol.solved, sol.status
    S = ctrl.sensitivity()
    cols = S["slices"]["y_ref"]
    h = 1e-6
    for j in (0, 3, N * pb.p - 1):
        d = np.zeros(N * pb.p)
        d[j] = h
        up = ctrl.solve(pb.u_ini, pb.y_ini, r + d.reshape(N, -1), u_ref=pb.u_ref)
        dn = ctrl.solve(pb.u_ini, pb.y_ini, r - d.reshape(N, -1), u_ref=pb.u_ref)
        assert up.solved and dn.solved
        fd = (up.u - dn.u).ravel() / (2 * h)
        col = np.asarray(S["u"])[:, cols][:, j]
        np.testing.assert_allclose(col, fd, atol=1e-5 * (1 + np.abs(fd).max()))


def _call_function(f, values: dict) -> dict:
    """Evaluate a CasADi Function by its input names, shaping each value to the input."""
    args = {}
    for name in f.name_in():
        assert name in values, f"to_function input {name!r} not known to the test"
        v = np.asarray(values[name], dtype=float)
        shape = f.size_in(name)
        args[name] = v.reshape(shape) if v.size == shape[0] * shape[1] else v[0].reshape(shape)
    return {k: np.asarray(v) for k, v in f(**args).items()}


def test_to_function_picks_a_solver_by_itself():
    """The issue: ``DeePC(u, y).to_function()`` works (the default ℓ1 problem) and gives
    solve()'s plan."""
    pb = Problem(15)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N)
    f = ctrl.to_function()
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref)
    out = f(pb.u_ini, pb.y_ini, pb.y_ref, ctrl.lambda_g)
    np.testing.assert_allclose(np.asarray(out[0]), sol.u, atol=1e-5 * (1 + np.abs(sol.u).max()))


#: one controller per QP form and term family: to_function() with no solver must work on each
FORM_CASES = {
    "l1": {},
    "l2": {"reg_g": "l2"},
    "projection+u_slack": {"reg_g": "projection", "lambda_u": 1.0},
    "l1+rate": {"R_delta": 0.5, "du_min": -0.2, "du_max": 0.2},
    "l1+u_slack": {"lambda_u": 1.0},
    "l1+hard_past+u_slack": {"lambda_y": None, "lambda_u": 1.0},
    "l1+soft_y": {"y_bounds": "soft", "y_max": 1.0},
    "l1+terminal": {"terminal_steps": 2},
    "l1+per_call": {"per_call_bounds": True},
    "l1+proj": {"lambda_proj": 0.5},
    "l1+extra": {"extra_cost": lambda u, y, g: ca.sumsqr(u - 0.1)},
    "l1+full_primal": {"extra_cost": "linear in g"},
}


@pytest.mark.parametrize("case", list(FORM_CASES))
def test_to_function_with_no_solver_works_on_every_form(case):
    """``ctrl.to_function()`` picks a plugin that solves the controller's form (qpoases with
    its working-set limit raised on the ℓ1 duals) and equals ``solve()``; on the dual with the
    plan terms ``osqp`` is refused naming the solver."""
    pb = Problem(15)
    kw = dict(FORM_CASES[case])
    if kw.get("extra_cost") == "linear in g":  # no quadratic carries it: the full primal
        c = np.random.default_rng(3).standard_normal(pb.Nc) * 1e-3
        kw["extra_cost"] = lambda u, y, g: ca.dot(ca.DM(c), g)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, **kw)
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref)
    assert sol.solved, sol.status
    f = ctrl.to_function()
    vals = dict(u_ini=pb.u_ini, y_ini=pb.y_ini, y_ref=pb.y_ref, lambda_g=ctrl.lambda_g,
                lambda_y=ctrl.lambda_y, u_ref=0.0, u_min=-np.inf, u_max=np.inf,
                y_min=-np.inf, y_max=kw.get("y_max", np.inf))  # fmt: skip
    out = f(**{k: vals[k] for k in f.name_in()})
    u_plan = np.asarray(out["u_plan"]).reshape(sol.u.shape)
    np.testing.assert_allclose(u_plan, sol.u, atol=1e-6 * (1 + np.abs(sol.u).max()))
    if type(ctrl.form).__name__ == "L1DualTerms":
        with pytest.raises(ValueError, match="solver='osqp'.*ADMM"):
            ctrl.to_function(solver="osqp", differentiable=False)


def test_to_function_of_the_general_problem_takes_u_ref_lambda_y_and_bounds():
    pb = Problem(16)
    ctrl = DeePC(pb.u, pb.y, T_ini=T_INI, horizon=N, Q=pb.Q, R=0.5, lambda_g=0.2,
                 lambda_y=50.0, reg_g="l2", R_delta=0.5, du_min=-0.15, du_max=0.1,
                 **LOOSE)  # fmt: skip
    f = ctrl.to_function()
    assert {"u_ref", "lambda_y", "u_min", "u_max", "y_min", "y_max"} <= set(f.name_in())
    bounds = dict(u_min=np.full((N, pb.m), -0.3), u_max=np.full((N, pb.m), 0.25),
                  y_min=np.full((N, pb.p), -2.0), y_max=np.full((N, pb.p), 2.0))  # fmt: skip
    sol = ctrl.solve(pb.u_ini, pb.y_ini, pb.y_ref, u_ref=pb.u_ref, lambda_y=80.0, **bounds)
    assert sol.solved, sol.status
    values = dict(
        u_ini=pb.u_ini,
        y_ini=pb.y_ini,
        y_ref=np.tile(pb.y_ref, (N, 1)),
        u_ref=np.tile(pb.u_ref, (N, 1)),
        lambda_g=[0.2],
        lambda_y=[80.0],
        **bounds,
    )
    out = _call_function(f, values)  # fmt: skip
    u_plan = out[f.name_out(0)]
    np.testing.assert_allclose(u_plan.reshape(sol.u.shape), sol.u,
                               atol=1e-5 * (1 + np.abs(sol.u).max()))  # fmt: skip


# --------------------------------------------------------------------------------------------
# the Farkas certificate reads only the hard constraints of this call
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("reg_g", ["l2", "l1"])
@pytest.mark.parametrize("extra", ["per_call", "soft_y", "u_slack"])
def test_infeasibility_is_certified_on_this_calls_hard_constraints(extra, reg_g):
    """A window that is infeasible only under the constructor's hard bounds: with this call's
    looser bounds, with the bounds soft, the solved answer; when every solver fails it is
    not reported infeasible (the certificate once read the constructor's bounds and every
    u_ini row). With a u_ini slack a certificate may not use the u_ini rows."""
    import dataclasses

    from faults import inject

    from deepc_casadi.checks import Outcome
    from plants import zoo

    case = dataclasses.replace(zoo.build("infeasible-3x3"), u_min=4.9, u_max=5.0, y_min=9.9,
                               y_max=10.0)  # fmt: skip
    window = zoo.replay_windows(case, 1, seed=5)[0]
    kw = case.deepc_kwargs(reg_g)
    kw.update({"per_call": {"R_delta": 1e-3}, "soft_y": {"y_bounds": "soft", "lambda_s": 1.0},
               "u_slack": {"lambda_u": 1.0}}[extra])  # fmt: skip
    call = (
        dict(u_min=-np.inf, u_max=np.inf, y_min=-np.inf, y_max=np.inf)
        if extra == "per_call"
        else {}
    )
    ctrl = DeePC(**kw)
    plain = ctrl.solve(*window, **call)
    inject(ctrl, {0: "raise"}, which="both")
    failed = ctrl.solve(*window, **call)
    if extra == "u_slack":  # the bounds alone admit no plan here
        assert plain.outcome is Outcome.INFEASIBLE and failed.outcome is Outcome.INFEASIBLE
        assert "u_ini" not in failed.status.split("rows")[0].split("on the ")[-1]
    else:
        assert plain.status == "solved", plain.status
        assert failed.outcome is not Outcome.INFEASIBLE, failed.status


def test_simulate_with_bounds_given_as_the_per_call_ones_are():
    """The constructor takes the per-call shapes' per-channel forms too (a scalar, ``(m,)``
    with ``±inf`` for a side without a bound): simulate runs them, every step certified and
    the bounded channel's inputs within their bound."""
    from deepc_casadi.presets import PAPER_LTI
    from plants import GaussianNoise, collect_data, paper_lti

    u, y = collect_data(paper_lti(), T=300, variance=1e-3, noise=GaussianNoise(1e-6), seed=0)
    ctrl = DeePC(u, y, **PAPER_LTI, R_delta=1.0, u_min=[-0.02, -np.inf],
                 u_max=[0.02, np.inf], y_max=[np.inf, 0.05], solver="daqp")  # fmt: skip
    res = simulate(paper_lti(), ctrl, steps=40, reference=[0.0, 0.0], x0=[0.1, 0.01], seed=1)
    assert res.n_failed == 0
    u_run = np.asarray(res.u)[res.control_start :]
    assert np.abs(u_run[:, 0]).max() <= 0.02 + 1e-9
