import warnings

import numpy as np
import pytest

from deepc_casadi import DeePC, Tuner, simulate
from plants import GaussianNoise, NoNoise, collect_data, paper_lti
from tuners import HankeRausTuner
from tuners.hanke_raus import HankeRausWarning, hr_score, tikhonov_form

Y_REF = [1.0, 0.5]


def _paper_controller(noise, reg_g="l2", seed=1):
    """The paper's set-up: T = 600, T_ini = 2, N = 12 (Nc = 587), Q = 100, R = 1."""
    u, y = collect_data(paper_lti(), T=600, variance=1e-3, noise=noise, seed=seed)
    return DeePC(u, y, T_ini=2, horizon=12, Q=100.0, R=1.0, reg_g=reg_g, codegen=False)


@pytest.fixture(scope="module")
def paper_ctrls():
    return {var: _paper_controller(GaussianNoise(var)) for var in (1e-6, 1e-4, 1e-2)}


# ---------------------------------------------------------------- (1) against explicit inverses
@pytest.fixture(scope="module")
def small():
    """A small problem with non-diagonal weights (catches a wrong Kronecker/factor layout)."""
    u, y = collect_data(paper_lti(), T=80, variance=1e-3, noise=GaussianNoise(1e-4), seed=3)
    Q = np.array([[2.0, 0.5], [0.5, 1.0]])
    R = np.array([[1.0, 0.2], [0.2, 0.5]])
    return DeePC(u, y, T_ini=2, horizon=3, Q=Q, R=R, reg_g="l2", codegen=False)


def _direct(ctrl, y_ref, u_ref, regularizer):
    """The Tikhonov form built independently (Cholesky factors, explicit pinv projector)."""
    s = ctrl.spec
    GQ = np.kron(np.eye(s.N), np.linalg.cholesky(s.Q).T)
    GR = np.kron(np.eye(s.N), np.linalg.cholesky(s.R).T)
    A = np.vstack([GQ @ s.Yf, GR @ s.Uf])
    if regularizer == "projection":
        Phi = np.vstack([s.Up, s.Yp, s.Uf])
        A = A @ (np.eye(s.Nc) - np.linalg.pinv(Phi, rcond=1e-10) @ Phi)
    b = np.concatenate([GQ @ np.tile(y_ref, s.N), GR @ np.tile(u_ref, s.N)])
    return A, b


def _direct_scores(A, b, lam):
    M = A @ A.T
    I = np.eye(M.shape[0])
    hr, qo = [], []
    for lm in lam:
        inv = np.linalg.inv(M + lm * I)
        hr.append(np.sqrt(lm**2 * b @ np.linalg.matrix_power(inv, 3) @ b))
        qo.append(np.sqrt(lm**2 * b @ np.linalg.matrix_power(inv, 4) @ M @ b))
    return np.array(hr), np.array(qo)


@pytest.mark.parametrize("regularizer", ["l2", "projection"])
def test_scores_match_explicit_inverses(small, regularizer):
    A, b = _direct(small, Y_REF, [0.0, 0.0], regularizer)
    s2max = np.linalg.norm(A, 2) ** 2
    # explicit inverses are accurate while cond(AAᵀ + λI) ≲ 1e5; this range holds the peak
    lam = np.logspace(np.log10(s2max) - 5, np.log10(s2max) + 2, 30)
    d_hr, d_qo = _direct_scores(A, b, lam)
    At, bt = tikhonov_form(small, Y_REF, None, regularizer)
    np.testing.assert_allclose(hr_score(At, bt, lam), d_hr, rtol=1e-10)
    np.testing.assert_allclose(hr_score(At, bt, lam, "qo"), d_qo, rtol=1e-10)
    # the fitted curve is the same function
    hr = HankeRausTuner(regularizer=regularizer, grid=lam)
    hr.fit(small, Y_REF)
    np.testing.assert_allclose(hr.curve[1], d_hr, rtol=1e-10)
    hq = HankeRausTuner(regularizer=regularizer, score="qo", grid=lam)
    hq.fit(small, Y_REF)
    np.testing.assert_allclose(hq.curve[1], d_qo, rtol=1e-10)


def test_projection_drops_exactly_the_input_rows(small):
    """With L = Π⊥, Uf Π⊥ = 0: a nonzero ū adds ‖R̄^½ ū‖²/λ to ψ_HR² (the monotone term that
    hides the peak); the tuner drops exactly that and nothing else. ψ_QO is unaffected."""
    u_ref = np.array([0.3, -0.2])
    A, b = _direct(small, Y_REF, u_ref, "projection")
    lam = np.logspace(-4, 1, 20)
    d_hr, d_qo = _direct_scores(A, b, lam)
    At, bt = tikhonov_form(small, Y_REF, u_ref, "projection")
    o_hr = hr_score(At, bt, lam)
    bu2 = np.sum(b[2 * small.horizon :] ** 2)
    np.testing.assert_allclose((d_hr**2 - o_hr**2) * lam, bu2, rtol=1e-10)
    np.testing.assert_allclose(hr_score(At, bt, lam, "qo"), d_qo, rtol=1e-10)


# ---------------------------------------------------------------- (2) peak follows the noise
@pytest.mark.parametrize("regularizer", ["l2", "projection"])
def test_peak_grows_with_noise_variance(paper_ctrls, regularizer):
    """λ_HR ∝ σ²: the peak sits at ≈ 2× the noise floor Nc·σ²·q of s².

    Measured on seeds 1..12 (L = I and L = Π⊥): the ratio λ(1e-4)/λ(1e-6) was 99..116 and
    λ(1e-2)/λ(1e-4) 96..563 (at σ² = 1e-2 the noise is ~20% of the output and the peak
    sometimes leaves the floor); λ/(2 Nc σ² q) at σ² = 1e-6 and 1e-4 was 0.81..1.53. The bands
    below are a factor ~2-3 wider than that; a λ that did not scale with σ² (ratio ~1) or
    scaled like σ (ratio ~10) fails.
    """
    lam = {}
    for var, ctrl in paper_ctrls.items():
        hr = HankeRausTuner(mode="peak", regularizer=regularizer)
        lam[var] = hr.fit(ctrl, Y_REF)
        assert hr.info["widenings"] == 0 and not hr.info["degenerate"]
    l6, l4, l2 = lam[1e-6], lam[1e-4], lam[1e-2]
    assert l6 < l4 < l2
    assert 50 < l4 / l6 < 250
    assert 30 < l2 / l4 < 1500
    Nc, q = paper_ctrls[1e-6].Nc, 100.0
    for var in (1e-6, 1e-4):
        assert 0.4 < lam[var] / (2 * Nc * var * q) < 3.0


def test_qo_peak_is_about_half_the_hr_peak(paper_ctrls):
    # per component the HR term peaks at λ = 2s², the QO term at λ = s²
    ctrl = paper_ctrls[1e-4]
    lam_hr = HankeRausTuner(score="hr").fit(ctrl, Y_REF)
    lam_qo = HankeRausTuner(score="qo").fit(ctrl, Y_REF)
    assert 0.35 < lam_qo / lam_hr < 0.7


# ---------------------------------------------------------------- (3) "min" mode, edges, degeneracy
def _ill_posed(seed=0, n=40):
    """Classical discrete ill-posed problem: s_i = 10^(-i/4), smooth solution, noise 1e-4."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    W, _ = np.linalg.qr(rng.normal(size=(n, n)))
    s = 10.0 ** (-np.arange(n) / 4)
    A = (U * s) @ W.T
    return A, A @ (W @ np.sqrt(s)) + 1e-4 * rng.normal(size=n)


def test_min_mode_discards_boundary_minima():
    A, b = _ill_posed()
    grid = np.logspace(-14, 6, 500)
    psi = hr_score(A, b, grid)
    assert np.argmin(psi) == grid.size - 1  # the global argmin is the edge to be discarded
    inner = np.flatnonzero((psi[1:-1] < psi[:-2]) & (psi[1:-1] < psi[2:])) + 1
    assert inner.size == 1
    hr = HankeRausTuner(mode="min", grid=grid)
    assert hr.fit_tikhonov(A, b) == grid[inner[0]]
    assert hr.info["index"] == inner[0]


def test_min_mode_fails_on_deepc_data(paper_ctrls):
    # ψ → 0 at both ends, one interior maximum: every minimum is on a boundary
    with pytest.raises(RuntimeError, match="no interior minimum"):
        HankeRausTuner(mode="min").fit(paper_ctrls[1e-6], Y_REF)
    # the failed fit's curve is kept for inspection (as documented), not an earlier fit's
    hr = HankeRausTuner(grid=np.logspace(-6, 2, 50))
    hr.fit(paper_ctrls[1e-6], Y_REF)
    hr.mode, hr.grid = "min", np.logspace(-4, 8, 300)
    with pytest.raises(RuntimeError, match="no interior minimum"):
        hr.fit(paper_ctrls[1e-6], Y_REF)
    grid, psi = hr.curve
    np.testing.assert_array_equal(grid, np.logspace(-4, 8, 300))
    assert np.argmax(psi) not in (0, grid.size - 1)  # the interior maximum that defeats it


def test_peak_on_edge_widens_then_fails(paper_ctrls):
    ctrl = paper_ctrls[1e-6]
    ref = HankeRausTuner().fit(ctrl, Y_REF)
    assert 1e-2 < ref < 1.0
    # the peak is below this grid: one widening by 4 decades reaches it
    hr = HankeRausTuner(grid=np.logspace(1, 4, 250))
    lam = hr.fit(ctrl, Y_REF)
    assert hr.info["widenings"] == 1
    assert abs(np.log10(lam / ref)) < 0.02
    grid, psi = hr.curve
    assert grid[0] < 1e-2 and grid.size > 250 and np.all(np.diff(grid) > 0)
    assert psi.shape == grid.shape
    # above the grid's reach after two widenings: fail loudly
    with pytest.raises(RuntimeError, match="lower edge.*after 2 widenings"):
        HankeRausTuner(grid=np.logspace(1, 4, 250), widen_decades=0.5).fit(ctrl, Y_REF)
    with pytest.raises(RuntimeError, match="upper edge.*after 0 widenings"):
        HankeRausTuner(grid=np.logspace(-6, -3, 50), max_widenings=0).fit(ctrl, Y_REF)
    # a failed refit leaves the tuner unfitted, not proposing the previous λ
    hr.grid, hr.max_widenings = np.logspace(1, 4, 250), 0
    with pytest.raises(RuntimeError, match="lower edge"):
        hr.fit(ctrl, Y_REF)
    with pytest.raises(RuntimeError, match="not fitted"):
        hr.propose(0, None)


@pytest.mark.parametrize("regularizer", ["l2", "projection"])
def test_noise_free_data_returns_grid_minimum(regularizer):
    ctrl = _paper_controller(NoNoise(), reg_g=regularizer)
    hr = HankeRausTuner()
    with pytest.warns(HankeRausWarning, match="degenerate.*noise-free"):
        lam = hr.fit(ctrl, Y_REF)
    assert lam == hr.grid[0]
    assert hr.info["degenerate"] and hr.info["noise_ratio"] < 1e-12


def test_l1_controller_warns_or_raises():
    ctrl = _paper_controller(GaussianNoise(1e-6), reg_g="l1")
    with pytest.warns(HankeRausWarning, match="units"):
        lam = HankeRausTuner().fit(ctrl, Y_REF)
    assert hr_l2_equal(ctrl, lam)
    with pytest.raises(ValueError, match="on_l1='raise'"):
        HankeRausTuner(on_l1="raise").fit(ctrl, Y_REF)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        HankeRausTuner(on_l1="ignore").fit(ctrl, Y_REF)


def hr_l2_equal(ctrl, lam):
    """On an ℓ1 controller "auto" means L = I."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return HankeRausTuner(regularizer="l2").fit(ctrl, Y_REF) == lam


def test_bad_inputs(paper_ctrls):
    ctrl = paper_ctrls[1e-6]
    with pytest.raises(ValueError, match="nonzero set-point"):
        HankeRausTuner().fit(ctrl, [0.0, 0.0])
    with pytest.raises(ValueError, match="y_ref must have shape"):
        HankeRausTuner().fit(ctrl, [1.0, 2.0, 3.0])
    for kw in ({"mode": "max"}, {"score": "gcv"}, {"regularizer": "l1"}, {"grid": [1.0, 0.5, 2]}):
        with pytest.raises(ValueError):
            HankeRausTuner(**kw)
    hr = HankeRausTuner()
    with pytest.raises(RuntimeError, match="not fitted"):
        hr.propose(0, None)
    with pytest.raises(RuntimeError, match="not fitted"):
        hr.curve  # noqa: B018


# ---------------------------------------------------------------- (4) fit time
def test_fit_time_is_recorded(paper_ctrls):
    hr = HankeRausTuner()
    assert hr.fit_time is None
    hr.fit(paper_ctrls[1e-4], Y_REF)
    assert isinstance(hr.fit_time, float) and hr.fit_time > 0
    assert hr.info["Nc"] == 587
    assert hr.info["lambda_per_column"] == pytest.approx(hr.lambda_g / 587)


# ---------------------------------------------------------------- (5) closed loop
def test_simulate_proposes_the_fitted_lambda(paper_ctrls):
    ctrl = paper_ctrls[1e-6]
    hr = HankeRausTuner()
    lam = hr.fit(ctrl, Y_REF)
    assert isinstance(hr, Tuner)
    res = simulate(
        paper_lti(),
        ctrl,
        hr,
        steps=50,
        reference=[0.0, 0.0],
        noise=GaussianNoise(1e-6),
        x0=[0.02, 0.0],
        seed=5,
    )
    start = res.control_start
    np.testing.assert_array_equal(res.lambda_g[start:], lam)
    assert np.all(np.isnan(res.lambda_g[:start]))
    np.testing.assert_array_equal(hr.lambda_history, lam)
    assert hr.lambda_history.shape == (50 - start,)
    assert res.n_failed == 0
    hr.reset()
    assert hr.lambda_history.size == 0 and hr.lambda_g == lam


# ---------------------------------------------------------------- (3b) the published argmin rule
def test_argmin_mode_is_the_global_interior_minimum():
    A, b = _ill_posed()
    grid = np.logspace(-14, 1, 400)  # stops before psi falls again at large lambda
    psi = hr_score(A, b, grid)
    k = int(np.argmin(psi))
    assert 0 < k < grid.size - 1
    hr = HankeRausTuner(mode="argmin", grid=grid)
    assert hr.fit_tikhonov(A, b) == grid[k] and hr.info["index"] == k
    # the discard loop of mode="min" finds the same point here
    assert HankeRausTuner(mode="min", grid=grid).fit_tikhonov(A, b) == grid[k]


def test_argmin_mode_names_why_it_is_undefined(paper_ctrls):
    A, b = _ill_posed()
    # beyond max s^2 = 1 psi falls to 0 for any data: the span is the range considered, and
    # the dip inside it is found on the wide grid too
    wide = np.logspace(-14, 6, 500)
    k = HankeRausTuner(mode="argmin", grid=wide).fit_tikhonov(A, b)
    assert k == HankeRausTuner(mode="min", grid=wide).fit_tikhonov(A, b)
    # a grid that ends (inside the span) where psi is still falling: widen it
    with pytest.raises(RuntimeError, match="may still fall beyond"):
        HankeRausTuner(mode="argmin", grid=np.logspace(-14, -8, 100)).fit_tikhonov(A, b)
    with pytest.raises(RuntimeError, match="fewer than 3 points inside the span"):
        HankeRausTuner(mode="argmin", grid=np.logspace(2, 6, 100)).fit_tikhonov(A, b)
    # DeePC data: psi rises from both ends of the span to one interior maximum
    hr = HankeRausTuner(mode="argmin")
    with pytest.raises(RuntimeError, match="no interior minimum.*0 local minima.*mode='peak'"):
        hr.fit(paper_ctrls[1e-6], Y_REF)
    assert hr.lambda_g is None


def test_peak_factor_on_the_paper_data(paper_ctrls):
    # lambda_HR = k * 2 Nc sigma^2 q with k of order 1 (data seed 1: k = 1.23, docs/tuners.md)
    ctrl = paper_ctrls[1e-6]
    k = HankeRausTuner().fit(ctrl, Y_REF) / (2 * ctrl.Nc * 1e-6 * 100.0)
    assert 1.1 < k < 1.35
