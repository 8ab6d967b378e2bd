"""Property-based: on random small systems, data and windows, DeePC.solve either returns a
checked solution whose cost matches the independent reference, or raises a clear error."""

import numpy as np
import pytest
from faults import FAULTS, inject
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from deepc_casadi import DeePC
from deepc_casadi.step import TINY

from reference import block_hankel, numerical_rank, random_data, random_system, reference_deepc


@st.composite
def problems(draw):
    n = draw(st.integers(1, 3))
    m = draw(st.integers(1, 2))
    p = draw(st.integers(1, 2))
    Ti = draw(st.integers(1, 3))
    N = draw(st.integers(2, 6))
    reg_g = draw(st.sampled_from(["l1", "l2", "projection"]))
    reg_y = draw(st.sampled_from(["l1", "l2"]))
    noise = draw(st.sampled_from([0.0, 0.01, 0.1]))
    bounded = draw(st.booleans())
    lam_g = draw(st.floats(1e-3, 10.0))
    seed = draw(st.integers(0, 2**31 - 1))
    return n, m, p, Ti, N, reg_g, reg_y, noise, bounded, lam_g, seed


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_solve_is_checked_and_matches_reference(prob):
    n, m, p, Ti, N, reg_g, reg_y, noise, bounded, lam_g, seed = prob
    rng = np.random.default_rng(seed)
    A, B, C, D = random_system(n, m, p, rng)
    T = (m + 1) * (Ti + N + n) + 20
    u, y = random_data(A, B, C, D, T, rng, noise_std=noise)
    kw = dict(Q=1.0, R=0.1, lambda_g=lam_g, lambda_y=100.0, reg_g=reg_g, reg_y=reg_y)
    if bounded:
        kw.update(u_min=-0.8, u_max=0.9)
    ctrl = DeePC(u, y, T_ini=Ti, horizon=N, **kw)
    k = int(rng.integers(0, T - Ti))
    u_ini, y_ini = u[k : k + Ti], y[k : k + Ti]
    y_ref = rng.normal(size=p)
    sol = ctrl.solve(u_ini, y_ini, y_ref)
    event("solved" if sol.solved else "not solved")
    if not sol.solved:
        # never silently wrong: a reason is given
        assert sol.status.startswith(("solver", "inaccurate")), sol.status
        return
    ref = reference_deepc(u, y, Ti, N, u_ini, y_ini, y_ref, **kw)
    assert abs(sol.cost - ref["cost"]) <= 1e-5 * max(abs(ref["cost"]), 1e-9)
    if bounded:
        assert np.all(sol.u >= -0.8) and np.all(sol.u <= 0.9)
    np.testing.assert_allclose(ctrl.spec.Up @ sol.g, u_ini.ravel(), atol=1e-6)


# ---------------------------------------------------------------------------------------------
# The same property with a misbehaving solver, bad online measurements and bad data. These
# build the controller with codegen=False (CasADi's VM evaluates the same function): a C
# compilation per random system would cost a second per example.

FAULT_KINDS = sorted(FAULTS)
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _small_problem(n, m, p, Ti, N, seed, noise=0.01):
    rng = np.random.default_rng(seed)
    A, B, C, D = random_system(n, m, p, rng)
    T = (m + 1) * (Ti + N + n) + 20
    u, y = random_data(A, B, C, D, T, rng, noise_std=noise)
    return rng, u, y


@pytest.mark.slow
@settings(max_examples=120, **SETTINGS)
@given(
    problems(),
    st.sampled_from(FAULT_KINDS),
    st.sampled_from(["primary", "both"]),
    st.sampled_from(["always", "never"]),
)
def test_faulty_solver_never_gives_an_unchecked_plan(prob, kind, which, polish):
    n, m, p, Ti, N, reg_g, reg_y, noise, bounded, lam_g, seed = prob
    rng, u, y = _small_problem(n, m, p, Ti, N, seed, noise)
    kw = dict(Q=1.0, R=0.1, lambda_g=lam_g, lambda_y=100.0, reg_g=reg_g, reg_y=reg_y)
    if bounded:
        kw.update(u_min=-0.8, u_max=0.9)
    ctrl = DeePC(u, y, T_ini=Ti, horizon=N, codegen=False, polish=polish, **kw)
    inject(ctrl, {0: kind}, which=which, seed=seed)
    k = int(rng.integers(0, u.shape[0] - Ti))
    u_ini, y_ini = u[k : k + Ti], y[k : k + Ti]
    y_ref = rng.normal(size=p)
    u0 = ctrl.make_step(u_ini, y_ini, y_ref)
    sol = ctrl.last_solution
    event(f"{kind}/{which}: {'solved' if sol.solved else 'fallback'}")
    if not sol.solved:
        assert sol.status.startswith(("solver", "inaccurate")), sol.status
        # no earlier plan: the safe input, 0 clipped to the bounds
        np.testing.assert_array_equal(u0, np.clip(np.zeros(m), ctrl.spec.u_min, ctrl.spec.u_max))
        assert ctrl.last_step_status == f"{sol.status} -> fallback"
        return
    if which == "both" and kind in ("raise", "nan", "malformed"):
        # no solver answered: only the ℓ1 limit of a small window (deepc_casadi/tiny.py,
        # no QP solver) may, and its answer is checked against the reference below
        assert sol.info.get("solver") == TINY, sol.info.get("solver")
    ref = reference_deepc(u, y, Ti, N, u_ini, y_ini, y_ref, **kw)
    assert abs(sol.cost - ref["cost"]) <= 1e-5 * max(abs(ref["cost"]), 1e-9)
    np.testing.assert_array_equal(u0, sol.u[0])


@st.composite
def bad_windows(draw):
    """A valid window and reference, then one defect: (argument name, u_ini, y_ini, y_ref)."""
    m, p = draw(st.integers(1, 2)), draw(st.integers(1, 2))
    Ti, N = draw(st.integers(1, 3)), draw(st.integers(2, 5))
    seed = draw(st.integers(0, 2**31 - 1))
    target = "y_ini" if draw(st.booleans()) else "u_ini"
    defect = draw(
        st.sampled_from(["nan", "inf", "rows", "channels", "complex", "ref_len", "ref_nan"])
    )
    return m, p, Ti, N, seed, defect, target, draw(st.integers(0, 10**6))


@pytest.mark.slow
@settings(max_examples=120, **SETTINGS)
@given(bad_windows())
def test_bad_measurements_get_a_clear_error(case):
    m, p, Ti, N, seed, defect, target, pos = case
    rng, u, y = _small_problem(2, m, p, Ti, N, seed)
    ctrl = DeePC(u, y, T_ini=Ti, horizon=N, reg_g="l2", codegen=False)
    w = {"u_ini": u[:Ti].copy(), "y_ini": y[:Ti].copy()}
    y_ref = np.zeros(p)
    name = target
    a = w[target]
    if defect in ("nan", "inf"):
        a.flat[pos % a.size] = np.nan if defect == "nan" else -np.inf
        pattern = f"{target} contains NaN or inf"
    elif defect == "rows":
        w[target] = np.vstack([a, a[:1]])
        pattern = f"{target} must have T_ini = {Ti} rows"
    elif defect == "channels":
        w[target] = np.hstack([a, a[:, :1]])
        pattern = rf"{target} must have {a.shape[1]} channel\(s\)"
    elif defect == "complex":
        w[target] = a + 1j
        pattern = f"{target} must be real"
    elif defect == "ref_len":
        y_ref, name = np.zeros(p + 1), "y_ref"
        pattern = r"y_ref must have shape"
    else:
        y_ref, name = np.full((N, p), 1.0), "y_ref"
        y_ref[pos % N, pos % p] = np.nan
        pattern = "y_ref contains NaN or inf"
    event(f"{name}: {defect}")
    with pytest.raises((ValueError, TypeError), match=pattern):
        ctrl.solve(w["u_ini"], w["y_ini"], y_ref)
    # the controller is unharmed: the clean window still solves and checks
    assert ctrl.solve(u[:Ti], y[:Ti], np.zeros(p)).solved


@pytest.mark.slow
@settings(max_examples=150, **SETTINGS)
@given(
    st.integers(1, 2),
    st.integers(1, 2),
    st.integers(1, 3),
    st.integers(2, 6),
    st.integers(5, 60),
    st.sampled_from(["gaussian", "sines", "steps"]),
    st.integers(0, 2**31 - 1),
)
def test_data_is_accepted_exactly_when_persistently_exciting(m, p, Ti, N, T, signal, seed):
    # the library's verdict against an independent rank computation (reference.py)
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None]
    if signal == "gaussian":
        u = rng.normal(size=(T, m))
    elif signal == "sines":  # a few frequencies: rank 2 per sine, often too few
        f = rng.uniform(0.05, 0.45, size=(1, m))
        u = np.sin(2 * np.pi * f * t) + (rng.random() < 0.5) * np.cos(2 * np.pi * 1.7 * f * t)
    else:  # piecewise constant: held for several samples
        hold = int(rng.integers(1, 6))
        u = np.repeat(rng.normal(size=(T // hold + 1, m)), hold, axis=0)[:T]
    y = np.cumsum(u[:, :1], axis=0) @ np.ones((1, p)) * 0.1
    L = Ti + N
    long_enough = T >= (m + 1) * L - 1
    exciting = long_enough and numerical_rank(block_hankel(u, L)) == m * L
    event(f"{signal}: {'accepted' if exciting else 'refused'}")
    if exciting:
        ctrl = DeePC(u, y, T_ini=Ti, horizon=N, reg_g="l2", codegen=False)
        assert ctrl.Nc == T - L + 1
    else:
        why = "too long for|exceeds the data length" if not long_enough else "not persistently"
        with pytest.raises(ValueError, match=why):
            DeePC(u, y, T_ini=Ti, horizon=N, reg_g="l2", codegen=False)
