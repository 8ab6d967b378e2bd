"""DeePC-Hunt: λ tuned offline by gradient descent on closed-loop episodes of a surrogate.

Following Cummins et al. (L4DC 2025), the episode cost of the DeePC closed loop on a
surrogate plant is differentiated with respect to log λ through the QP solutions: each step's
plan derivative comes from :meth:`deepc_casadi.DeePC.sensitivity` (implicit differentiation
of the KKT conditions on the active set), the plant's from CasADi Jacobians of its step
function, and the two are chained forward through the state and the past windows (the
surrogate keeps its own state: "the last output is the state" holds only for y = x).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["DeePCHuntTuner", "HuntEpoch"]

LOG_MIN, LOG_MAX = math.log(1e-5), math.log(1e5)


@dataclass
class HuntEpoch:
    """One training epoch: the weights used, the episode cost and its gradient.

    Parameters
    ----------
    epoch : int
        Epoch number, from 0.
    lambdas : dict
        ``{"lambda_g": ..., "lambda_y": ...}`` used in the epoch's episode.
    cost : float
        Episode cost.
    gradient : dict
        Derivative of the cost with respect to ``log λ`` of each tuned weight.
    seconds : float
        Wall time of the epoch.
    failed_steps : int
        Steps of the episode whose QP was not solved.
    """

    epoch: int
    lambdas: dict
    cost: float
    gradient: dict
    seconds: float
    failed_steps: int = 0


@dataclass
class _Rprop:
    """Rprop as in PyTorch (sign-based steps), here on log λ."""

    lr: float = 0.1
    etas: tuple = (0.5, 1.2)
    step_sizes: tuple = (1e-3, 1.0)
    _step: np.ndarray | None = None
    _prev: np.ndarray | None = None

    def update(self, theta: np.ndarray, grad: np.ndarray) -> np.ndarray:
        if self._step is None:
            self._step = np.full_like(theta, self.lr)
            self._prev = np.zeros_like(theta)
        s = np.sign(grad * self._prev)
        self._step = np.where(
            s > 0, np.minimum(self._step * self.etas[1], self.step_sizes[1]), self._step
        )
        self._step = np.where(
            s < 0, np.maximum(self._step * self.etas[0], self.step_sizes[0]), self._step
        )
        grad = np.where(s < 0, 0.0, grad)
        self._prev = grad
        return theta - self._step * np.sign(grad)


@dataclass
class _Adam:
    lr: float = 0.1
    betas: tuple = (0.9, 0.999)
    eps: float = 1e-8
    _m: np.ndarray | None = None
    _v: np.ndarray | None = None
    _k: int = 0

    def update(self, theta: np.ndarray, grad: np.ndarray) -> np.ndarray:
        if self._m is None:
            self._m, self._v = np.zeros_like(theta), np.zeros_like(theta)
        self._k += 1
        b1, b2 = self.betas
        self._m = b1 * self._m + (1 - b1) * grad
        self._v = b2 * self._v + (1 - b2) * grad**2
        mh = self._m / (1 - b1**self._k)
        vh = self._v / (1 - b2**self._k)
        return theta - self.lr * mh / (np.sqrt(vh) + self.eps)


@dataclass
class DeePCHuntTuner:
    """Offline gradient tuning of λ_g (and optionally λ_y) on a surrogate plant.

    Parameters
    ----------
    surrogate : plants.Plant
        Model used for the training episodes (any plant; it keeps its own state).
    tune : tuple of str
        Which weights to tune: ``("lambda_g",)`` (default) or ``("lambda_g", "lambda_y")``.
    epochs : int
        Gradient steps.
    steps : int
        Closed-loop samples per episode (after ``T_ini`` samples of zero input that fill the
        first window).
    optimizer : {"rprop", "adam"}
        Rprop (DeePC-Hunt's choice, sign-based) or Adam, both on log λ.
    lr : float
        Initial step (Rprop) or learning rate (Adam) in log λ.
    x0 : array_like or callable, optional
        Initial state of each episode, or ``f(rng) -> x0``; default the surrogate's ``x0``.
    reference : array_like, optional
        Output reference ``(p,)`` (default 0).
    seed : int, optional
        Seeds the initial-state sampler and the episode noise.
    noise_variance : float
        Variance of Gaussian output noise in the training episodes (a new fixed realisation
        per epoch). 0 (default) trains on noise-free episodes, which drives λ_g towards the
        lower clamp; the noise the controller will meet is the sensible choice.

    Attributes
    ----------
    history : list of HuntEpoch
        The training curve.
    lambda_g, lambda_y : float
        The result of :meth:`fit`: the last iterate.
    last_episode_failures : int
        Steps of the last episode whose QP was not solved (fallback input, no derivative).
    fit_time : float
        Seconds spent in the last :meth:`fit`.

    Notes
    -----
    The episode cost is ``Σ_k (y_k - r)ᵀQ(y_k - r) + u_kᵀRu_k`` with the controller's own
    ``Q`` and ``R`` (frozen: letting the optimiser move them would lower the loss trivially).
    log λ is clamped to ``[log 1e-5, log 1e5]``.

    Examples
    --------
    >>> import numpy as np
    >>> from deepc_casadi import DeePC
    >>> from plants import collect_data, paper_lti
    >>> plant = paper_lti()
    >>> u, y = collect_data(plant, T=300, variance=1e-3, seed=0)
    >>> ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l2", lambda_g=0.1)
    >>> hunt = DeePCHuntTuner(plant, epochs=2, steps=10, x0=[0.02, 0.0])
    >>> lam = hunt.fit(ctrl)
    >>> lam > 0 and len(hunt.history) == 2
    True
    """

    surrogate: object
    tune: tuple = ("lambda_g",)
    epochs: int = 20
    steps: int = 40
    optimizer: str = "rprop"
    lr: float = 0.1
    x0: object = None
    reference: object = None
    seed: int | None = None
    noise_variance: float = 0.0
    # results of fit (documented under Attributes), not constructor arguments
    history: list = field(default_factory=list, init=False)
    lambda_g: float | None = field(default=None, init=False)
    lambda_y: float | None = field(default=None, init=False)
    fit_time: float = field(default=0.0, init=False)
    last_episode_failures: int = field(default=0, init=False)
    #: λ_g proposed at each controlled step of the current run (:attr:`lambda_history`)
    proposed: list = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        bad = set(self.tune) - {"lambda_g", "lambda_y"}
        if bad or not self.tune:
            raise ValueError(f"tune must name 'lambda_g' and/or 'lambda_y', got {self.tune!r}")
        if self.optimizer not in ("rprop", "adam"):
            raise ValueError(f"optimizer must be 'rprop' or 'adam', got {self.optimizer!r}")
        for nm in ("epochs", "steps"):
            v = getattr(self, nm)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{nm} must be an integer >= 1, got {v!r}")
        if not (isinstance(self.lr, (int, float)) and math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"lr must be a finite number > 0, got {self.lr!r}")
        nv = self.noise_variance
        if not (isinstance(nv, (int, float)) and math.isfinite(nv) and nv >= 0):
            raise ValueError(f"noise_variance must be a finite number >= 0, got {nv!r}")
        plant = self.surrogate
        lacking = [a for a in ("step", "nx", "nu", "ny") if not hasattr(plant, a)]
        if lacking:
            raise TypeError(
                f"surrogate must be a plants.Plant (step, nx, nu, ny); "
                f"{type(plant).__name__} lacks {', '.join(lacking)}"
            )
        xs, us = ca.MX.sym("x", plant.nx), ca.MX.sym("u", plant.nu)
        xn, yk = plant.step(xs, us)
        self._jac = ca.Function(
            "surrogate_jac",
            [xs, us],
            [
                xn,
                yk,
                ca.jacobian(xn, xs),
                ca.jacobian(xn, us),
                ca.jacobian(yk, xs),
                ca.jacobian(yk, us),
            ],
        )

    # ---------------------------------------------------------------- Tuner protocol
    def reset(self) -> None:
        """Forget the proposals of a previous run (the fit is kept)."""
        self.proposed = []

    @property
    def lambda_history(self) -> np.ndarray:
        """λ_g proposed at each controlled step."""
        return np.asarray(self.proposed)

    def propose(self, t: int, history) -> float:
        """The tuned λ_g (recorded in :attr:`lambda_history`).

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
            raise RuntimeError("DeePCHuntTuner.propose called before fit()")
        self.proposed.append(self.lambda_g)
        return self.lambda_g

    def observe(self, t: int, history) -> None:
        """Offline tuner: nothing to learn online.

        Parameters
        ----------
        t : int
            Current step.
        history : ClosedLoopHistory
            The run so far (not used).
        """

    # ---------------------------------------------------------------- episodes
    def _x0(self, rng: np.random.Generator) -> np.ndarray:
        if callable(self.x0):
            return np.asarray(self.x0(rng), dtype=float).ravel()
        return np.asarray(self.surrogate.x0 if self.x0 is None else self.x0, float).ravel()

    def episode(
        self,
        controller,
        lambdas: dict,
        x0: np.ndarray,
        *,
        gradient: bool = True,
        noise: np.ndarray | None = None,
    ) -> tuple[float, np.ndarray]:
        """Episode cost and its gradient with respect to log λ (order of ``tune``).

        A step whose QP is not solved applies the controller's fallback input
        (:meth:`DeePC.make_step`) and contributes no derivative through the QP; such steps
        are counted in ``last_episode_failures``.

        Parameters
        ----------
        controller : DeePC
            The controller being tuned (its data; ``lambdas`` override its weights).
        lambdas : dict
            ``{"lambda_g": ..., "lambda_y": ...}``.
        x0 : ndarray
            Initial surrogate state.
        gradient : bool
            Skip the sensitivities when False (cost only).
        noise : ndarray (T_ini + steps, p), optional
            Output noise added to the measurements the controller sees and the cost is
            evaluated on (a fixed realisation: the episode stays a deterministic function
            of λ). Without it, noise-free surrogate episodes favour ever smaller λ_g.

        Returns
        -------
        cost : float
            ``Σ_k (y_k - r)ᵀQ(y_k - r) + u_kᵀRu_k`` over the episode.
        gradient : ndarray, shape (len(tune),)
            Its derivative with respect to ``log λ`` (zeros when ``gradient=False``).
        """
        c = controller
        m, p, Ti = c.m, c.p, c.T_ini
        nx = self.surrogate.nx
        r = np.zeros(p) if self.reference is None else np.asarray(self.reference, float)
        Q, R = c.spec.Q, c.spec.R
        nt = len(self.tune)
        x = np.array(x0, dtype=float)
        dx = np.zeros((nx, nt))
        u_win, y_win = np.zeros((Ti, m)), np.zeros((Ti, p))
        du_win, dy_win = np.zeros((Ti, m, nt)), np.zeros((Ti, p, nt))
        v = np.zeros((Ti + self.steps, p)) if noise is None else np.asarray(noise, float)
        if v.shape != (Ti + self.steps, p):
            raise ValueError(
                f"noise must have shape (T_ini + steps, p) = {(Ti + self.steps, p)}, got {v.shape}"
            )
        # fill the first window with zero input (its derivative w.r.t. λ is zero)
        for k in range(Ti):
            xn, yk, *_ = self._jac(x, np.zeros(m))
            y_win[k] = yk.full().ravel() + v[k]
            x = xn.full().ravel()
        J, dJ = 0.0, np.zeros(nt)
        lam_g, lam_y = lambdas["lambda_g"], lambdas["lambda_y"]
        c.reset()
        self.last_episode_failures = 0
        for k in range(self.steps):
            u0 = c.make_step(u_win, y_win, r, lambda_g=lam_g, lambda_y=lam_y)
            solved = c.last_solution.solved
            self.last_episode_failures += not solved
            xn, yk, Fx, Fu, Hx, Hu = (w.full() for w in self._jac(x, u0))
            yk = yk.ravel() + v[Ti + k]
            e = yk - r
            J += float(e @ Q @ e + u0 @ R @ u0)
            if gradient and not solved:
                # the fallback input does not depend on this step's QP
                du = np.zeros((m, nt))
                dy = Hx @ dx + Hu @ du
                dJ += 2 * (e @ Q) @ dy
                dx = Fx @ dx
                du_win = np.concatenate([du_win[1:], du[None]], axis=0)
                dy_win = np.concatenate([dy_win[1:], dy[None]], axis=0)
            elif gradient:
                S = c.sensitivity()
                sl = S["slices"]
                Su = S["u"][:m]
                du = Su[:, sl["u_ini"]] @ du_win.reshape(Ti * m, nt) + Su[
                    :, sl["y_ini"]
                ] @ dy_win.reshape(Ti * p, nt)
                for j, name in enumerate(self.tune):
                    # θ = log λ: ∂/∂θ = λ ∂/∂λ
                    du[:, j] += Su[:, sl[name]].ravel() * lambdas[name]
                dy = Hx @ dx + Hu @ du
                dJ += 2 * (e @ Q) @ dy + 2 * (u0 @ R) @ du
                dx = Fx @ dx + Fu @ du
                du_win = np.concatenate([du_win[1:], du[None]], axis=0)
                dy_win = np.concatenate([dy_win[1:], dy[None]], axis=0)
            u_win = np.vstack([u_win[1:], u0])
            y_win = np.vstack([y_win[1:], yk])
            x = xn.ravel()
        return J, dJ

    # ---------------------------------------------------------------- training
    def fit(self, controller, *, progress: bool = False, callback: Callable | None = None) -> float:
        """Tune on episodes of the surrogate; returns λ_g (also stored, with ``lambda_y``).

        Parameters
        ----------
        controller : DeePC
            Controller whose weights are tuned (its own ``lambda_g``/``lambda_y`` start).
        progress : bool
            Show a progress bar.
        callback : callable, optional
            ``callback(HuntEpoch)`` after each epoch.

        Returns
        -------
        float
            The tuned λ_g (the last iterate; ``lambda_y`` is stored too).

        Raises
        ------
        ValueError
            If the surrogate's input/output dimensions differ from the controller's.
        """
        if controller.m != self.surrogate.nu or controller.p != self.surrogate.ny:
            raise ValueError(
                f"surrogate has nu={self.surrogate.nu}, ny={self.surrogate.ny}; "
                f"the controller m={controller.m}, p={controller.p}"
            )
        rng = np.random.default_rng(self.seed)
        lam = {"lambda_g": controller.lambda_g, "lambda_y": controller.lambda_y}
        theta = np.log([lam[n] for n in self.tune])
        opt = _Rprop(lr=self.lr) if self.optimizer == "rprop" else _Adam(lr=self.lr)
        self.history = []
        t_start = time.perf_counter()
        it = range(self.epochs)
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(it, desc="DeePC-Hunt", unit="epoch")
        for ep in it:
            t0 = time.perf_counter()
            for j, n in enumerate(self.tune):
                lam[n] = float(np.exp(theta[j]))
            v = None
            if self.noise_variance:
                n_v = controller.T_ini + self.steps
                v = rng.normal(0.0, np.sqrt(self.noise_variance), (n_v, controller.p))
            J, dJ = self.episode(controller, lam, self._x0(rng), noise=v)
            rec = HuntEpoch(
                ep,
                dict(lam),
                J,
                dict(zip(self.tune, dJ.tolist(), strict=True)),
                time.perf_counter() - t0,
                self.last_episode_failures,
            )
            self.history.append(rec)
            if callback is not None:
                callback(rec)
            theta = np.clip(opt.update(theta, dJ), LOG_MIN, LOG_MAX)
        # the result is the last iterate: epochs start from different states, so their
        # costs are not comparable enough to pick a "best" one
        for j, n in enumerate(self.tune):
            lam[n] = float(np.exp(theta[j]))
        self.lambda_g, self.lambda_y = lam["lambda_g"], lam["lambda_y"]
        self.fit_time = time.perf_counter() - t_start
        return self.lambda_g
