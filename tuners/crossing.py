"""An online λ_g rule after Breschi, Fabris, Formentin and Chiuso (IFAC WC 2023).

Their rule is for γ-DDPC (the LQ form ``H/√Nc = L Q`` of the data, variables
``γ = [γ1; γ2; γ3]``, regularizer ``β‖γ‖²``): at every feedback step, scan a grid of β from
large to small and take the β where the whitened tracking error ``num(β)`` crosses the scaled
norm ``den(β) = (N/Nc)·‖[γ1; γ2](β)‖²`` of the solution, interpolating the crossing linearly;
optionally average the choices over time.

**The adaptation to DeePC's λ_g** (ours, not the paper's), at step ``t`` and for each grid
value λ, from the DeePC solution ``g(λ)``, ``ŷ(λ)`` of the current window:

* ``num(λ) = Σ_k Σ_i (ŷ_{k,i}(λ) − r_{k,i})² / σ̂_i²`` — the predicted tracking error over the
  horizon, whitened by the output-noise variances ``σ̂²``. The paper whitens with the
  estimated innovation model ``(Ĥ_s (I ⊗ Λ))⁻¹``; here the innovation is taken as white
  measurement noise (``Ĥ_s = I``, ``Λ = diag(σ̂²)``), so no model is identified.
* ``den(λ) = N·‖g(λ)‖²`` — with ``H = √Nc L Q`` the DeePC trajectory ``H g`` is ``L γ`` for
  ``γ = √Nc Q g``, so ``(N/Nc)‖γ‖² = N‖Q g‖²``, and for the ``‖g‖²`` regularizer the optimal
  ``g`` lies in the row space of ``H`` (``‖Q g‖ = ‖g‖``). The paper's ``den`` keeps only
  ``[γ1; γ2]`` (past and future inputs); DeePC's ``g`` does not split that way, so the
  whole of ``g`` enters. For the ``ℓ1`` or projection regularizers ``‖g‖²`` is only a proxy.
* the crossing: with ``f = num − den`` (positive at large λ, where ``g`` is small and the
  tracking poor), the first sign change from the largest λ down is interpolated linearly in
  ``log λ``; no sign change: the smallest λ if ``f > 0`` everywhere, the largest if
  ``f ≤ 0`` everywhere. Grid values whose solve is not certified are left out.

Each step costs one QP per grid value on top of the step's own solve.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from deepc_casadi import ClosedLoopHistory, DeePC

__all__ = ["CrossingTuner", "crossing"]


def crossing(lambdas: ArrayLike, num: ArrayLike, den: ArrayLike) -> float:
    """The λ where ``num(λ)`` crosses ``den(λ)``, scanning from the largest λ down.

    Parameters
    ----------
    lambdas : array_like, shape (n,)
        Grid of λ (> 0, any order).
    num, den : array_like, shape (n,)
        The two curves on the grid; NaN entries (e.g. failed solves) are left out.

    Returns
    -------
    float
        ``exp`` of the linear interpolation in ``log λ`` of the first sign change of
        ``f = num − den`` from the largest λ down; without one, the smallest λ when
        ``f > 0`` everywhere and the largest when ``f ≤ 0`` everywhere.

    Raises
    ------
    ValueError
        If the shapes differ, a λ is not finite and > 0, or no grid value is left.

    Examples
    --------
    >>> crossing([1.0, 0.1, 0.01], num=[4.0, 2.0, 1.0], den=[1.0, 1.0, 3.0])  # f: 3, 1, -2
    0.046415888336127795
    """
    lam, n, d = (np.asarray(v, dtype=float).ravel() for v in (lambdas, num, den))
    if not lam.shape == n.shape == d.shape:
        raise ValueError(
            f"lambdas, num and den must have one shape, got {lam.shape}, {n.shape}, {d.shape}"
        )
    if not np.all(np.isfinite(lam) & (lam > 0)):
        raise ValueError("lambdas must be finite and > 0")
    keep = np.isfinite(n) & np.isfinite(d)
    if not keep.any():
        raise ValueError("no grid value with finite num and den")
    order = np.argsort(-lam[keep], kind="stable")
    lam, f = lam[keep][order], (n - d)[keep][order]
    for i in range(lam.size - 1):
        if f[i] > 0 >= f[i + 1]:
            a, b = math.log(lam[i]), math.log(lam[i + 1])
            return float(math.exp(a + (b - a) * f[i] / (f[i] - f[i + 1])))
    return float(lam[-1] if f[0] > 0 and np.all(f > 0) else lam[0])


class CrossingTuner:
    """λ_g chosen at every step by the num/den crossing (see the module for the adaptation).

    Parameters
    ----------
    controller : DeePC
        The controller whose QP is solved on the grid (the same data and weights as the one
        in the loop; it may be the loop's own controller).
    noise_var : float or array_like, shape (p,)
        Output-noise variance per channel ``σ̂²`` (> 0), a scalar for every channel.
    grid : array_like, optional
        λ_g values scanned (default ``logspace(-4, 1, 11)``), all > 0.
    running_mean : bool, optional
        ``True``: propose the running mean ``λ_t = ((k − 1) λ_{t−1} + λ*_t)/k`` of the ``k``
        crossings so far (the paper's option); ``False`` (default): the crossing itself.
    default : float, optional
        λ_g proposed while fewer than ``T_ini`` samples exist (default: the grid's geometric
        middle).
    every : int, optional
        Recompute the crossing every ``every`` controlled steps and hold it in between
        (default 1: every step, the paper's rule; a larger value divides the cost, one QP per
        grid value per decision).

    Attributes
    ----------
    num, den : list of ndarray
        The two curves of every step (for diagnosis).

    Raises
    ------
    ValueError
        If a variance or grid value is not finite and > 0, or ``noise_var`` has the wrong
        length.
    """

    def __init__(
        self,
        controller: DeePC,
        noise_var: float | ArrayLike,
        grid: ArrayLike | None = None,
        running_mean: bool = False,
        default: float | None = None,
        every: int = 1,
    ) -> None:
        from deepc_casadi.validation import check_integer

        self.every = check_integer(every, "every", 1)
        self.controller = controller
        var = np.asarray(noise_var, dtype=float)
        var = np.full(controller.p, float(var)) if var.ndim == 0 else var.ravel()
        if var.size != controller.p or not np.all(np.isfinite(var) & (var > 0)):
            raise ValueError(
                f"noise_var must be finite and > 0, a scalar or one per output ({controller.p})"
            )
        self.noise_var = var
        g = np.logspace(-4, 1, 11) if grid is None else np.asarray(grid, dtype=float).ravel()
        if g.size < 2 or not np.all(np.isfinite(g) & (g > 0)):
            raise ValueError("grid must hold at least 2 values, finite and > 0")
        self.grid = np.sort(g)[::-1]
        self.running_mean = bool(running_mean)
        self.default = float(np.sqrt(g.min() * g.max())) if default is None else float(default)
        if not (math.isfinite(self.default) and self.default > 0):
            raise ValueError(f"default must be finite and > 0, got {default!r}")
        self.reset()

    def reset(self) -> None:
        """Forget a previous run."""
        self.history: list[float] = []
        self.num: list[np.ndarray] = []
        self.den: list[np.ndarray] = []
        self._k = 0
        self._mean = math.nan
        self._held: float | None = None
        self._since = 0

    @property
    def lambda_history(self) -> np.ndarray:
        """λ_g proposed at each controlled step."""
        return np.asarray(self.history)

    def curves(self, u_ini, y_ini, y_ref) -> tuple[np.ndarray, np.ndarray]:
        """``num(λ)`` and ``den(λ)`` on the grid for one window.

        Parameters
        ----------
        u_ini : array_like, shape (T_ini, m)
            Past inputs.
        y_ini : array_like, shape (T_ini, p)
            Past outputs.
        y_ref : array_like, shape (horizon, p) or (p,)
            Output reference over the horizon.

        Returns
        -------
        num, den : ndarray, shape (len(grid),)
            On the grid (largest λ first); NaN where the solve was not certified.
        """
        ctrl = self.controller
        N = ctrl.horizon
        r = np.broadcast_to(np.asarray(y_ref, dtype=float), (N, ctrl.p))
        num = np.full(self.grid.size, np.nan)
        den = np.full(self.grid.size, np.nan)
        for i, lam in enumerate(self.grid):
            sol = ctrl.solve(u_ini, y_ini, r, lambda_g=float(lam))
            if sol.solved:
                num[i] = float(np.sum((sol.y - r) ** 2 / self.noise_var))
                den[i] = N * float(np.sum(np.asarray(sol.g) ** 2))
        return num, den

    def propose(self, t: int, history: ClosedLoopHistory) -> float:
        """The crossing λ of this step's window (or its running mean).

        Parameters
        ----------
        t : int
            The step about to be controlled.
        history : ClosedLoopHistory
            The run so far (``u``, ``y`` and the reference ``r``).

        Returns
        -------
        float
            λ_g for the step; ``default`` before ``T_ini`` samples exist or when no grid
            value was certified.
        """
        ctrl = self.controller
        Ti, N = ctrl.T_ini, ctrl.horizon
        if t < Ti:
            self.history.append(self.default)
            return self.default
        if self._held is not None and self._since < self.every:
            self._since += 1
            self.history.append(self._held)
            return self._held
        r = np.asarray(history.r[t : t + N], dtype=float)
        if len(r) < N:  # the reference holds its last value past the end of the run
            r = np.vstack([r, np.repeat(r[-1:], N - len(r), axis=0)])
        num, den = self.curves(history.u[t - Ti : t], history.y[t - Ti : t], r)
        self.num.append(num)
        self.den.append(den)
        if not np.any(np.isfinite(num)):
            lam = self.default if self._k == 0 else self.history[-1]
        else:
            star = crossing(self.grid, num, den)
            self._k += 1
            if self.running_mean:
                prev = star if self._k == 1 else self._mean
                self._mean = ((self._k - 1) * prev + star) / self._k
                lam = self._mean
            else:
                lam = star
        self._held, self._since = float(lam), 1
        self.history.append(float(lam))
        return float(lam)

    def observe(self, t: int, history: ClosedLoopHistory) -> None:
        """Nothing to learn: the rule looks only at the current window.

        Parameters
        ----------
        t : int
            Step just completed.
        history : ClosedLoopHistory
            The run so far.
        """
