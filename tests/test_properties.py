"""Property-based: on random small systems, data and windows, DeePC.solve either returns a
checked solution whose cost matches the independent reference, or raises a clear error."""

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from deepc_casadi import DeePC

from reference import random_data, random_system, reference_deepc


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
