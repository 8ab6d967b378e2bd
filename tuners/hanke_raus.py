"""Hanke-Raus choice of λ_g: offline, once, from the controller's data.

Dropping the inequality constraints and the initial-condition rows, the DeePC cost
``‖Yf g - r̄‖²_Q̄ + ‖Uf g - ū‖²_R̄ + λ‖L g‖²`` is a Tikhonov problem
``min_h ‖A h - b‖² + λ‖h‖²`` with ``h = L g`` and (Lazar & Verheijen, CDC 2022)::

    A = [Q̄^½ Yf; R̄^½ Uf] L⁺,    b = [Q̄^½ r̄; R̄^½ ū],    Q̄ = I_N ⊗ Q,  R̄ = I_N ⊗ R,

with ``L = I`` for ``‖g‖²`` and ``L = Π⊥ = I - Φ⁺Φ``, ``Φ = [Up; Yp; Uf]``, for ``‖Π⊥ g‖²``
(``L⁺ = L`` for a projector). With ``AAᵀ = U diag(s²) Uᵀ`` and ``c = Uᵀ b`` the scores are

* Hanke-Raus: ``ψ_HR(λ)² = λ² bᵀ(AAᵀ + λI)⁻³ b = Σ λ² c_i² / (s_i² + λ)³``,
* quasi-optimality: ``ψ_QO(λ)² = λ² bᵀ(AAᵀ + λI)⁻⁴ AAᵀ b = Σ λ² s_i² c_i² / (s_i² + λ)⁴``,

so one decomposition serves the whole λ grid.

On DeePC data ``A`` is well posed (its small singular values sit at the noise floor), so ψ
vanishes at both ends of the grid and has one interior maximum: the published rule
(Hanke & Raus 1996: ``λ = argmin ψ``, here ``mode="argmin"``) is undefined — its infimum 0 is
approached at λ → 0 and λ → ∞ and attained nowhere — and raises, naming that reason.

**The default rule, the peak (``mode="peak"``), is a heuristic choice of this package**, not
the published rule; the only source found for it is a comment in the γ-DDPC code of the
data-driven control handbook. The peak sits at about twice the noise floor of ``s²`` and
therefore grows like the noise variance: ``λ_HR ≈ k · 2 Nc σ² q`` for output noise of
variance ``σ²`` and output weight ``Q = q I``, with a factor ``k`` that depends on the data
set. Measured on the paper's plant (``T_ini = 2``, ``N = 12``, ``Q = 100``, ``R = 1``,
``y_ref = (1, 0.5)``, input variance 1e-3, σ² = 1e-6, data seeds 0-4; median [range]):
``k = 0.90 [0.72, 1.16]`` at T = 300, ``1.01 [0.86, 1.23]`` at T = 600, ``1.06 [0.97, 1.09]``
at T = 1200 with ``‖g‖²``, and ``1.30 [1.16, 1.53]`` at T = 600 with ``‖Π⊥ g‖²``
(docs/tuners.md gives the script). Data seed 1 alone gives 0.90, 1.23, 1.06 and 1.53.

Units and scope: the score is derived for the quadratic regularizers ``‖g‖²`` and
``‖Π⊥ g‖²``. Applying its λ to the paper's ``‖g‖₁`` is a heuristic transfer between different
units (``‖g‖₁`` is not ``‖g‖²``), which is why the tuner warns on an ``"l1"`` controller.
The λ also scales with ``Q``, ``R`` and the number of data columns (the effective weight is
``λ/Nc``): refit whenever any of them, or the data, change. Constraints, ``u_ini`` and
``y_ini`` play no part; the score is invariant to the scale of the set-point but not to its
direction.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from deepc_casadi.hankel import as_trajectory
from deepc_casadi.problem import row_space_basis

if TYPE_CHECKING:
    from deepc_casadi import ClosedLoopHistory, DeePC

__all__ = ["HankeRausTuner", "HankeRausWarning", "tikhonov_form", "hr_score"]

MODES = ("peak", "argmin", "min")
SCORES = ("hr", "qo")
REGULARIZERS = ("auto", "l2", "projection")


class HankeRausWarning(UserWarning):
    """Raised as a warning when the Hanke-Raus choice is degenerate or used outside its scope."""


def _sym_sqrt(W: np.ndarray) -> np.ndarray:
    """Symmetric ``F`` with ``FᵀF = W`` (``W`` symmetric PSD, possibly singular)."""
    w, V = np.linalg.eigh(0.5 * (W + W.T))
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def _stacked(ref: ArrayLike | None, N: int, ch: int, name: str) -> np.ndarray:
    """A ``(ch,)`` or ``(N, ch)`` reference stacked time-major into ``(N·ch,)``."""
    if ref is None:
        return np.zeros(N * ch)
    return np.ravel(as_trajectory(ref, N, ch, name))


def _tikhonov(spec, y_ref, u_ref, regularizer: str) -> tuple[np.ndarray, np.ndarray, float]:
    """``(A, b, ρ)``: the Tikhonov form and ``ρ = ‖Q̄^½ Yf Π⊥‖_F / ‖A_I‖_F``, the part of the
    output data not explained by ``[Up; Yp; Uf]`` (0 for noise-free LTI data)."""
    N = spec.N
    FQ = np.kron(np.eye(N), _sym_sqrt(spec.Q))
    FR = np.kron(np.eye(N), _sym_sqrt(spec.R))
    Ay, Au = FQ @ spec.Yf, FR @ spec.Uf
    b = np.concatenate(
        [FQ @ _stacked(y_ref, N, spec.p, "y_ref"), FR @ _stacked(u_ref, N, spec.m, "u_ref")]
    )
    V = row_space_basis(np.vstack([spec.Up, spec.Yp, spec.Uf]), spec.rank_rtol)
    # Π⊥ is applied through the row basis V of Φ; the Nc×Nc projector is never formed
    Ay_perp = Ay - (Ay @ V) @ V.T
    scale = math.hypot(np.linalg.norm(Ay), np.linalg.norm(Au))
    rho = float(np.linalg.norm(Ay_perp) / scale) if scale > 0 else 0.0
    if regularizer == "projection":
        # Uf is a block of Φ, so Uf Π⊥ = 0 exactly: exact zeros, not roundoff-sized rows
        A = np.vstack([Ay_perp, np.zeros_like(Au)])
    else:
        A = np.vstack([Ay, Au])
    return A, b, rho


def tikhonov_form(
    controller: DeePC, y_ref: ArrayLike, u_ref: ArrayLike | None = None, regularizer: str = "l2"
) -> tuple[np.ndarray, np.ndarray]:
    """The Tikhonov form ``(A, b)`` of an unconstrained DeePC problem (module docstring).

    Parameters
    ----------
    controller : DeePC
        Supplies the Hankel blocks and the weights (``controller.spec``).
    y_ref : array_like (p,) or (horizon, p)
        Representative output set-point ``r̄``.
    u_ref : array_like (m,) or (horizon, m), optional
        Input reference ``ū`` (default 0).
    regularizer : {"l2", "projection"}
        ``L = I`` or ``L = Π⊥``.

    Returns
    -------
    A : ndarray ((p + m)·horizon, Nc)
    b : ndarray ((p + m)·horizon,)

    Examples
    --------
    >>> from deepc_casadi import DeePC
    >>> from plants import GaussianNoise, collect_data, paper_lti
    >>> u, y = collect_data(paper_lti(), T=100, noise=GaussianNoise(1e-4), seed=0)
    >>> ctrl = DeePC(u, y, T_ini=2, horizon=4, reg_g="l2", codegen=False)
    >>> A, b = tikhonov_form(ctrl, [1.0, 0.5])
    >>> A.shape, b.shape
    ((16, 95), (16,))
    """
    if regularizer not in ("l2", "projection"):
        raise ValueError(f"regularizer must be 'l2' or 'projection', got {regularizer!r}")
    A, b, _ = _tikhonov(controller.spec, y_ref, u_ref, regularizer)
    return A, b


def _spectrum(A: np.ndarray, b: np.ndarray, rtol: float) -> tuple[np.ndarray, np.ndarray, int]:
    """``(s², c, dropped)`` of ``AAᵀ`` with the components ``s ≤ rtol·s_max`` removed.

    The SVD of ``A`` is used rather than ``eigh(AAᵀ)``: it keeps the small singular values
    accurate to ``eps·s_max`` instead of ``sqrt(eps)·s_max``, which is what separates a
    noise floor from an exact zero. For a wide ``A`` it goes through ``Aᵀ = QR`` and the SVD
    of the small ``Rᵀ`` (same ``U`` and ``s``), several times faster than a direct thin SVD.
    """
    if A.shape[0] <= A.shape[1]:
        R = np.linalg.qr(A.T, mode="r")
        U, s, _ = np.linalg.svd(R.T)
    else:
        U, s, _ = np.linalg.svd(A, full_matrices=False)
    c = U.T @ b
    # components of b outside range(U) (tall A) belong to s² = 0 as well
    keep = s > rtol * s[0] if s.size and s[0] > 0 else np.zeros(s.size, dtype=bool)
    return s[keep] ** 2, c[keep], int(A.shape[0] - keep.sum())


def _psi(s2: np.ndarray, c: np.ndarray, lam: np.ndarray, score: str) -> np.ndarray:
    lam = np.asarray(lam, dtype=float)[:, None]
    d = s2[None, :] + lam
    # written with λ/(s²+λ) ∈ (0, 1] so that no power of λ is formed (no overflow far out)
    w2 = (lam / d) ** 2
    terms = w2 * (c**2)[None, :] / d
    if score == "qo":
        terms = terms * (s2[None, :] / d)
    return np.sqrt(terms.sum(axis=1))


def hr_score(
    A: ArrayLike, b: ArrayLike, lambdas: ArrayLike, score: str = "hr", rtol: float = 1e-8
) -> np.ndarray:
    """ψ_HR (or ψ_QO) of the Tikhonov problem ``min ‖Ax - b‖² + λ‖x‖²`` at ``lambdas``.

    Components of ``AAᵀ`` with ``s_i ≤ rtol·s_max`` are dropped: in ψ_HR they only add the
    monotone term ``c_i²/λ``, which hides the peak (in ψ_QO they add nothing).

    Parameters
    ----------
    A : array_like (n, k)
    b : array_like (n,)
    lambdas : array_like (G,)
        Values of λ (> 0).
    score : {"hr", "qo"}
        Hanke-Raus or quasi-optimality.
    rtol : float
        Relative singular-value tolerance of the drop.

    Returns
    -------
    ndarray (G,)

    Examples
    --------
    >>> A = np.diag([1.0, 0.1]); b = np.array([1.0, 1.0]); lam = 0.5
    >>> inv = np.linalg.inv(A @ A.T + lam * np.eye(2))
    >>> direct = np.sqrt(lam**2 * b @ np.linalg.matrix_power(inv, 3) @ b)
    >>> bool(np.isclose(hr_score(A, b, [lam])[0], direct))
    True
    """
    if score not in SCORES:
        raise ValueError(f"score must be one of {SCORES}, got {score!r}")
    A = np.atleast_2d(np.asarray(A, dtype=float))
    b = np.asarray(b, dtype=float).ravel()
    if b.shape != (A.shape[0],):
        raise ValueError(f"b must have {A.shape[0]} entries, got {b.size}")
    s2, c, _ = _spectrum(A, b, rtol)
    return _psi(s2, c, np.asarray(lambdas, dtype=float).ravel(), score)


def _check_grid(grid: ArrayLike) -> np.ndarray:
    g = np.asarray(grid, dtype=float).ravel()
    if g.size < 3 or not np.all(np.isfinite(g)) or g[0] <= 0 or np.any(np.diff(g) <= 0):
        raise ValueError("grid must hold at least 3 finite, positive, strictly increasing values")
    return g


class HankeRausTuner:
    """λ_g from the Hanke-Raus score of the controller's data, fitted once (TUNERS §4).

    :meth:`fit` maps the unconstrained DeePC problem to Tikhonov form (module docstring),
    evaluates ψ_HR (or ψ_QO) on a log grid of λ through one decomposition and picks λ_g; the
    tuner then proposes that λ_g at every step.

    Parameters
    ----------
    mode : {"peak", "argmin", "min"}
        ``"peak"`` (default, a heuristic: see the module docstring): argmax of ψ over the
        interior of the grid; a maximum on an edge widens the grid on that side by
        ``widen_decades`` and retries, and raises ``RuntimeError`` after ``max_widenings``
        widenings. ``"argmin"``: the published rule, the global argmin of ψ over the grid
        points inside the span ``[min s², max s²]`` of the spectrum (outside it ψ → 0 for any
        data), accepted only when it is interior there; otherwise ``RuntimeError`` saying
        why (the smallest ψ is at an end of the span: no interior minimum; or at an edge of
        a grid that does not cover the span: widen the grid). ``"min"``: the argmin after
        discarding a minimum that sits on the boundary of the remaining grid until one is
        interior (the loop of Sipkens' ``perform_hankeraus.m``; it may return a local
        minimum where the global one is at an edge; ``RuntimeError`` when none is
        interior). On DeePC data both argmin rules raise.
    score : {"hr", "qo"}
        Hanke-Raus (default) or quasi-optimality; both with the same selection rule.
    regularizer : {"auto", "l2", "projection"}
        ``L = I`` (``"l2"``) or ``L = Π⊥`` (``"projection"``). ``"auto"`` follows the
        controller's ``reg_g``, with ``L = I`` for ``"l1"``.
    grid : array_like, optional
        Increasing positive λ values; default ``logspace(-4, 8, 1000)``.
    widen_decades : float
        Decades added at an edge per widening (default 4), at the grid's density.
    max_widenings : int
        Widenings before giving up (default 2).
    rtol : float
        Relative singular-value tolerance: components of ``AAᵀ`` with ``s ≤ rtol·s_max`` are
        dropped, and data whose unexplained output part is below it count as noise-free.
    on_l1 : {"warn", "ignore", "raise"}
        What to do with a controller whose ``reg_g`` is ``"l1"``: the score is derived for
        quadratic regularizers, so its λ on ``‖g‖₁`` is a units mismatch.

    Attributes
    ----------
    lambda_g : float or None
        The fitted λ_g (None before :meth:`fit`).
    curve : tuple of ndarray
        ``(grid, psi)`` of the last fit (the widened grid if it was widened).
    fit_time : float or None
        Seconds spent in the last fit.
    info : dict
        Diagnostics of the last fit: ``regularizer``, ``score``, ``mode``, ``index`` (of
        λ_g in the grid), ``widenings``, ``dropped`` (components removed), ``s2`` and ``c``
        (the retained spectrum), ``noise_ratio`` (unexplained output part, see ``rtol``),
        ``degenerate``, ``Nc`` and ``lambda_per_column`` (``λ_g/Nc``, the effective weight).

    Examples
    --------
    >>> from deepc_casadi import DeePC
    >>> from plants import GaussianNoise, collect_data, paper_lti
    >>> from tuners import HankeRausTuner
    >>> u, y = collect_data(paper_lti(), T=600, noise=GaussianNoise(1e-6), seed=0)
    >>> ctrl = DeePC(u, y, T_ini=2, horizon=12, Q=100.0, R=1.0, reg_g="l2", codegen=False)
    >>> hr = HankeRausTuner(mode="peak")
    >>> lam = hr.fit(ctrl, y_ref=[1.0, 0.5])
    >>> grid, psi = hr.curve
    >>> bool(0.01 < lam < 1.0), hr.propose(0, None) == lam
    (True, True)
    """

    def __init__(
        self,
        mode: str = "peak",
        score: str = "hr",
        regularizer: str = "auto",
        grid: ArrayLike | None = None,
        *,
        widen_decades: float = 4.0,
        max_widenings: int = 2,
        rtol: float = 1e-8,
        on_l1: str = "warn",
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if score not in SCORES:
            raise ValueError(f"score must be one of {SCORES}, got {score!r}")
        if regularizer not in REGULARIZERS:
            raise ValueError(f"regularizer must be one of {REGULARIZERS}, got {regularizer!r}")
        if on_l1 not in ("warn", "ignore", "raise"):
            raise ValueError(f"on_l1 must be 'warn', 'ignore' or 'raise', got {on_l1!r}")
        if not (math.isfinite(widen_decades) and widen_decades > 0):
            raise ValueError(f"widen_decades must be a finite number > 0, got {widen_decades!r}")
        if not isinstance(max_widenings, int) or max_widenings < 0:
            raise ValueError(f"max_widenings must be an integer >= 0, got {max_widenings!r}")
        if not (math.isfinite(rtol) and 0 < rtol < 1):
            raise ValueError(f"rtol must lie in (0, 1), got {rtol!r}")
        self.mode, self.score, self.regularizer = mode, score, regularizer
        self.grid = _check_grid(np.logspace(-4, 8, 1000) if grid is None else grid)
        self.widen_decades = float(widen_decades)
        self.max_widenings = max_widenings
        self.rtol = float(rtol)
        self.on_l1 = on_l1
        self.lambda_g: float | None = None
        self.fit_time: float | None = None
        self.info: dict = {}
        self.history: list[float] = []
        self._curve: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ fitting
    def fit(self, controller: DeePC, y_ref: ArrayLike, u_ref: ArrayLike | None = None) -> float:
        """Fit λ_g to the controller's data; returns it (also kept in ``lambda_g``).

        Parameters
        ----------
        controller : DeePC
            Its Hankel blocks, ``Q``, ``R`` and ``reg_g`` are used.
        y_ref : array_like (p,) or (horizon, p)
            Representative output set-point ``r̄`` (nonzero; only its direction matters).
        u_ref : array_like (m,) or (horizon, m), optional
            Input reference ``ū`` (default 0).

        Returns
        -------
        float
            λ_g.

        Raises
        ------
        RuntimeError
            ``mode="peak"``: the maximum is still on an edge after ``max_widenings``
            widenings; ``mode="argmin"`` / ``"min"``: no interior minimum (the message names
            the reason). The tuner is then unfitted
            (``curve`` holds the last curve, for inspection).
        ValueError
            Both references zero (ψ ≡ 0), references of the wrong shape, or an ``"l1"``
            controller with ``on_l1="raise"``.

        Warns
        -----
        HankeRausWarning
            On an ``"l1"`` controller (``on_l1="warn"``), and on noise-free data (no peak:
            the grid minimum is returned).
        """
        t0 = time.perf_counter()
        # a failed refit must not leave the previous λ_g to be proposed
        self.lambda_g = None
        reg_g = getattr(controller, "reg_g", "l2")
        if reg_g == "l1":
            msg = (
                "the controller regularizes ||g||_1, but the Hanke-Raus score is derived for "
                "||g||^2 / ||Pi_perp g||^2: its lambda_g on ||g||_1 is a heuristic transfer "
                "between different units"
            )
            if self.on_l1 == "raise":
                raise ValueError(msg + " (on_l1='raise')")
            if self.on_l1 == "warn":
                warnings.warn(msg, HankeRausWarning, stacklevel=2)
        reg = self.regularizer
        if reg == "auto":
            reg = "projection" if reg_g == "projection" else "l2"
        spec = controller.spec
        A, b, rho = _tikhonov(spec, y_ref, u_ref, reg)
        if not np.any(b):
            raise ValueError(
                "y_ref and u_ref are both zero, so psi is identically 0: pass a representative "
                "nonzero set-point (psi is invariant to its scale, e.g. ones for regulation)"
            )
        lam = self._fit(A, b, noise_free=rho <= self.rtol)
        self.info.update(
            regularizer=reg, noise_ratio=rho, Nc=spec.Nc, lambda_per_column=lam / spec.Nc
        )
        self.fit_time = time.perf_counter() - t0
        return lam

    def fit_tikhonov(self, A: ArrayLike, b: ArrayLike) -> float:
        """Fit λ for a given Tikhonov problem ``min ‖Ax - b‖² + λ‖x‖²`` (same rules as
        :meth:`fit`, without the DeePC mapping and its noise-free test).

        Parameters
        ----------
        A : array_like, shape (k, n)
            The Tikhonov matrix.
        b : array_like, shape (k,)
            The right-hand side.

        Returns
        -------
        float
            λ (also kept in ``lambda_g``).

        Raises
        ------
        ValueError
            If the shapes do not match or an entry is not finite.
        RuntimeError
            When no λ satisfies the selection rule (as in :meth:`fit`).

        Examples
        --------
        >>> rng = np.random.default_rng(0)
        >>> U, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        >>> A = U * [1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3]
        >>> lam = HankeRausTuner(mode="peak").fit_tikhonov(A, U @ np.ones(6))
        >>> bool(1e-6 < lam < 1e-5)  # 2 × the small s² = 2e-6
        True
        """
        t0 = time.perf_counter()
        self.lambda_g = None
        A = np.atleast_2d(np.asarray(A, dtype=float))
        b = np.asarray(b, dtype=float).ravel()
        if b.shape != (A.shape[0],):
            raise ValueError(f"b must have {A.shape[0]} entries, got {b.size}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("A and b must be finite")
        lam = self._fit(A, b, noise_free=False)
        self.info.update(regularizer=None, noise_ratio=None, Nc=A.shape[1], lambda_per_column=None)
        self.fit_time = time.perf_counter() - t0
        return lam

    def _fit(self, A: np.ndarray, b: np.ndarray, noise_free: bool) -> float:
        s2, c, dropped = _spectrum(A, b, self.rtol)
        self.info = {
            "score": self.score,
            "mode": self.mode,
            "dropped": dropped,
            "s2": s2,
            "c": c,
            "widenings": 0,
            "degenerate": False,
        }
        grid = self.grid
        psi = _psi(s2, c, grid, self.score)
        if noise_free or not np.any(psi > 0):
            self._curve = (grid.copy(), psi)
            self.info.update(degenerate=True, index=0)
            why = (
                "the output data lie in the row space of [Up; Yp; Uf] (noise-free)"
                if noise_free
                else "b has no component on the retained singular directions"
            )
            warnings.warn(
                f"Hanke-Raus score is degenerate ({why}); returning the grid minimum "
                f"lambda_g = {grid[0]:g}",
                HankeRausWarning,
                stacklevel=3,
            )
            return self._store(float(grid[0]))
        if self.mode in ("min", "argmin"):
            # the curve first: when there is no interior minimum it is kept for inspection
            self._curve = (grid.copy(), psi)
            k = _interior_min(psi) if self.mode == "min" else _global_argmin(grid, psi, s2)
            self.info["index"] = k
            return self._store(float(grid[k]))
        for widening in range(self.max_widenings + 1):
            k = int(np.argmax(psi))
            if 0 < k < grid.size - 1:
                self._curve = (grid, psi)
                self.info.update(index=k, widenings=widening)
                return self._store(float(grid[k]))
            if widening == self.max_widenings:
                break
            grid = self._widen(grid, low=k == 0)
            psi = _psi(s2, c, grid, self.score)
        self._curve = (grid, psi)
        side = "lower" if k == 0 else "upper"
        raise RuntimeError(
            f"the maximum of psi_{self.score} is on the {side} edge of the grid "
            f"[{grid[0]:g}, {grid[-1]:g}] after {self.max_widenings} widenings by "
            f"{self.widen_decades:g} decades; pass a grid that covers the peak"
        )

    def _widen(self, grid: np.ndarray, low: bool) -> np.ndarray:
        lo, hi = math.log10(grid[0]), math.log10(grid[-1])
        n = max(2, round((grid.size - 1) / (hi - lo) * self.widen_decades))
        if low:
            return np.concatenate([np.logspace(lo - self.widen_decades, lo, n + 1)[:-1], grid])
        return np.concatenate([grid, np.logspace(hi, hi + self.widen_decades, n + 1)[1:]])

    def _store(self, lam: float) -> float:
        self.lambda_g = lam
        return lam

    # ------------------------------------------------------------------ results
    @property
    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """``(grid, psi)`` of the last fit, for plotting."""
        if self._curve is None:
            raise RuntimeError("HankeRausTuner is not fitted: call fit(controller, y_ref) first")
        return self._curve

    @property
    def lambda_history(self) -> np.ndarray:
        """λ_g proposed at each controlled step."""
        return np.asarray(self.history)

    # ------------------------------------------------------------------ Tuner protocol
    def reset(self) -> None:
        """Forget the proposals of a previous run (the fit is kept)."""
        self.history = []

    def propose(self, t: int, history: ClosedLoopHistory | None) -> float:
        """The fitted λ_g (recorded in :attr:`lambda_history`).

        Parameters
        ----------
        t : int
            Current step.
        history : ClosedLoopHistory
            The run so far (not used).

        Returns
        -------
        float
            :attr:`lambda_g`.

        Raises
        ------
        RuntimeError
            Before :meth:`fit`.
        """
        if self.lambda_g is None:
            raise RuntimeError("HankeRausTuner is not fitted: call fit(controller, y_ref) first")
        self.history.append(self.lambda_g)
        return self.lambda_g

    def observe(self, t: int, history: ClosedLoopHistory | None) -> None:
        """Nothing to learn online: the choice is offline.

        Parameters
        ----------
        t : int
            Current step.
        history : ClosedLoopHistory
            The run so far (not used).
        """


def _interior_min(psi: np.ndarray) -> int:
    """Index of the argmin of ``psi`` after repeatedly discarding an argmin that sits on the
    boundary of the remaining range (the loop of Sipkens' ``perform_hankeraus.m``)."""
    lo, hi = 0, psi.size - 1
    while hi - lo >= 2:
        k = lo + int(np.argmin(psi[lo : hi + 1]))
        if k == lo:
            lo += 1
        elif k == hi:
            hi -= 1
        else:
            return k
    raise RuntimeError(
        "psi has no interior minimum on the grid (every minimum sat on a boundary and was "
        "discarded); on DeePC data this is the rule, use mode='peak'"
    )


def _global_argmin(grid: np.ndarray, psi: np.ndarray, s2: np.ndarray) -> int:
    """Index of the global argmin of ``psi`` over the grid points inside the spectrum's span
    ``[min s², max s²]`` if it is interior there; else ``RuntimeError`` naming why.

    Outside that span ψ → 0 for any data (``ψ² ≈ λ² Σ c²/s⁶`` as λ → 0, ``≈ Σ c²/λ`` as
    λ → ∞), so a minimum out there says nothing about the data.
    """
    lo_s, hi_s = float(s2.min()), float(s2.max())
    inside = np.flatnonzero((grid >= lo_s) & (grid <= hi_s))
    if inside.size < 3:
        raise RuntimeError(
            f"the grid [{grid[0]:g}, {grid[-1]:g}] holds fewer than 3 points inside the span "
            f"[{lo_s:g}, {hi_s:g}] of the squared singular values: pass a grid that covers it"
        )
    sub = psi[inside]
    j = int(np.argmin(sub))
    if 0 < j < sub.size - 1:
        return int(inside[j])
    side = "lower" if j == 0 else "upper"
    # the smallest value sits where the grid, not the span, ends
    if (j == 0 and grid[0] > lo_s) or (j > 0 and grid[-1] < hi_s):
        raise RuntimeError(
            f"the minimum of psi is on the {side} edge of the grid [{grid[0]:g}, "
            f"{grid[-1]:g}], inside the spectrum's span [{lo_s:g}, {hi_s:g}]: psi may still "
            "fall beyond it, pass a grid that covers the span"
        )
    dips = int(np.sum((sub[1:-1] < sub[:-2]) & (sub[1:-1] < sub[2:])))
    peak = int(inside[int(np.argmax(sub))])
    raise RuntimeError(
        f"psi has no interior minimum on the spectrum's span [{lo_s:g}, {hi_s:g}]: it is "
        f"smallest at the {side} end (psi = {float(sub[j]):.3g}, peak {float(psi[peak]):.3g} "
        f"at lambda = {grid[peak]:g}, {dips} local minima inside) and psi -> 0 as lambda -> 0 "
        "and as lambda -> inf for any data, so the published argmin rule is undefined on "
        "these data; use mode='peak' (a heuristic)"
    )
