"""DeePC-Hunt: λ tuned offline by gradient descent on closed-loop episodes of a surrogate.

Following Cummins et al. (L4DC 2025), the episode cost of the DeePC closed loop on a
surrogate plant is differentiated with respect to log λ through the QP solutions: each step's
plan derivative comes from :meth:`deepc_casadi.DeePC.sensitivity` (implicit differentiation
of the KKT conditions on the active set), the plant's from CasADi Jacobians of its step
function, and the two are chained forward through the state and the past windows (the
surrogate keeps its own state: "the last output is the state" holds only for y = x). The
episode applies the surrogate's actuator limits as :func:`deepc_casadi.simulate` does, so the
loop trained is the loop deployed.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from deepc_casadi import validation
from deepc_casadi.simulate import actuator_limits

__all__ = ["DeePCHuntTuner", "HuntEpoch"]

#: default range of every tuned λ (``bounds``)
DEFAULT_BOUNDS = (1e-5, 1e5)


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
    x0 : array_like, callable or "data", optional
        Initial state of each episode (``nx`` finite numbers), or ``f(rng) -> x0``, or
        ``"data"`` (the start sampled from ``data``, see below); default the surrogate's
        ``x0`` (zeros when it is None).
    reference : float or array_like, optional
        Constant output reference: a scalar or a ``(p,)`` vector (default 0). Trajectories
        are not supported (refused with a ``ValueError``).
    seed : int, optional
        Seeds the initial-state sampler and the episode noise.
    noise_variance : float
        Variance of Gaussian output noise in the training episodes (a new fixed realisation
        per epoch). 0 (default) trains on noise-free episodes, which drives λ_g towards the
        lower bound; the noise the controller will meet is the sensible choice.
    bounds : tuple of float
        ``(lo, hi)`` with ``0 < lo < hi``: every tuned λ is kept in this range (the clamp is
        applied on log λ after each update). Default ``(1e-5, 1e5)``. A start (the
        controller's own weight) outside it is moved to the nearest bound, with a warning.
    data : tuple of array_like, optional
        ``(u, y)`` of shapes ``(T, m)`` and ``(T, p)``: the offline data, for ``x0="data"``.
    data_x0 : array_like, optional
        Surrogate state at the first sample of ``data`` (default: the surrogate's ``x0``).
    batch : int
        Episodes per epoch (default 1); the epoch's cost and gradient are their means.
    starts : sequence, optional
        Multiple starts for λ_g: each entry a float, ``"controller"`` (the controller's own
        λ_g) or ``"hanke_raus"`` (the peak of :class:`~tuners.HankeRausTuner` on the
        controller's data, with ``reference`` as its set-point, or ones when it is 0). Every
        start trains on the same episodes (the ``seed`` stream restarts); the result is the
        run whose final λ has the lowest mean cost on ``eval_episodes`` common evaluation
        episodes (cost cannot be compared across training epochs, which start from
        different states). Default: one start, the controller's own weights.
    eval_episodes : int
        Evaluation episodes per start when ``starts`` is given (default 4).


    Attributes
    ----------
    history : list of HuntEpoch
        The training curve.
    lambda_g : float
        The result of :meth:`fit`: the last iterate.
    lambda_y : float or None
        The tuned λ_y when ``tune`` includes ``"lambda_y"``, else None. As a tuner in
        :func:`deepc_casadi.simulate` it is applied at every step (the optional ``lambda_y``
        attribute of the :class:`~deepc_casadi.Tuner` protocol); None leaves the
        controller's own.
    last_episode_failures : int
        Steps of the last episode whose QP was not solved (fallback input, no derivative).
    fit_time : float
        Seconds spent in the last :meth:`fit`.
    runs : list of dict
        With ``starts``: per start ``start``, ``lambda_g`` (final), ``eval_cost`` and
        ``history``; empty otherwise.

    Notes
    -----
    The episode cost is ``Σ_k (y_k - r)ᵀQ(y_k - r) + u_kᵀRu_k`` with the controller's own
    ``Q`` and ``R`` (frozen: letting the optimiser move them would lower the loss trivially)
    and ``u_k`` the input applied, saturated at the surrogate's ``u_min``/``u_max`` as in
    :func:`deepc_casadi.simulate`. log λ is clamped to ``log bounds``.

    ``x0="data"`` samples each episode's start from the data as the original DeePC-Hunt does:
    a start index ``τ`` uniform in ``[T_ini, T]``, the initial window ``(u, y)[τ − T_ini : τ]``
    of the data (measured outputs) instead of ``T_ini`` open-loop steps, and the surrogate
    state at ``τ`` from running the surrogate on the data's inputs from ``data_x0`` (the
    data's own state when the surrogate is the plant and ``data_x0`` its initial state).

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
    bounds: tuple = DEFAULT_BOUNDS
    data: object = None
    data_x0: object = None
    batch: int = 1
    starts: object = None
    eval_episodes: int = 4
    # results of fit (documented under Attributes), not constructor arguments
    history: list = field(default_factory=list, init=False)
    lambda_g: float | None = field(default=None, init=False)
    lambda_y: float | None = field(default=None, init=False)
    fit_time: float = field(default=0.0, init=False)
    last_episode_failures: int = field(default=0, init=False)
    runs: list = field(default_factory=list, init=False)
    #: λ_g proposed at each controlled step of the current run (:attr:`lambda_history`)
    proposed: list = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        bad = set(self.tune) - {"lambda_g", "lambda_y"}
        if bad or not self.tune:
            raise ValueError(f"tune must name 'lambda_g' and/or 'lambda_y', got {self.tune!r}")
        if self.optimizer not in ("rprop", "adam"):
            raise ValueError(f"optimizer must be 'rprop' or 'adam', got {self.optimizer!r}")
        for nm in ("epochs", "steps", "batch", "eval_episodes"):
            # numpy integers too (e.g. from a grid); bools and floats are refused
            setattr(self, nm, validation.check_integer(getattr(self, nm), nm, 1))
        self.lr = validation.check_positive(self.lr, "lr")
        nv = self.noise_variance
        if isinstance(nv, (bool, np.bool_)) or not isinstance(nv, (int, float, np.number)):
            raise TypeError(f"noise_variance must be a finite number >= 0, got {nv!r}")
        if not (math.isfinite(nv) and nv >= 0):
            raise ValueError(f"noise_variance must be a finite number >= 0, got {nv!r}")
        self.noise_variance = float(nv)
        self.bounds = self._check_bounds(self.bounds)
        plant = self.surrogate
        lacking = [a for a in ("step", "nx", "nu", "ny") if not hasattr(plant, a)]
        if lacking:
            raise TypeError(
                f"surrogate must be a plants.Plant (step, nx, nu, ny); "
                f"{type(plant).__name__} lacks {', '.join(lacking)}"
            )
        # refuse a bad x0 or reference now rather than deep inside the first episode
        if isinstance(self.x0, str):
            if self.x0 != "data":
                raise ValueError(f"x0 must be an array, a callable or 'data', got {self.x0!r}")
            self._data = self._check_data()
        elif self.x0 is not None and not callable(self.x0):
            self._check_x0(self.x0, "x0")
        self._reference()
        self._starts = self._check_starts(self.starts)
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
        """The tuned λ_g (recorded in :attr:`lambda_history`); a tuned λ_y is the
        :attr:`lambda_y` attribute, which :func:`deepc_casadi.simulate` reads after this call.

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

    # ---------------------------------------------------------------- checks
    @staticmethod
    def _check_bounds(bounds) -> tuple[float, float]:
        msg = "bounds must be a pair (lo, hi) of finite numbers with 0 < lo < hi"
        if isinstance(bounds, (str, bytes)) or not hasattr(bounds, "__len__") or len(bounds) != 2:
            raise TypeError(f"{msg}, got {bounds!r}")
        lo = validation.check_positive(bounds[0], "bounds[0]")
        hi = validation.check_positive(bounds[1], "bounds[1]")
        if not lo < hi:
            raise ValueError(f"{msg}, got {bounds!r}")
        return lo, hi

    def _check_x0(self, x0, what: str) -> np.ndarray:
        nx = self.surrogate.nx
        try:
            a = np.asarray(x0, dtype=float).ravel()
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{what} must hold nx = {nx} finite numbers, got {x0!r}") from exc
        if a.size != nx or not np.all(np.isfinite(a)):
            raise ValueError(
                f"{what} must hold nx = {nx} finite numbers (the surrogate's state), got "
                f"{a.size} value(s): {x0!r}"
            )
        return a

    def _check_data(self) -> tuple[np.ndarray, np.ndarray]:
        plant = self.surrogate
        if self.data is None:
            raise ValueError("x0='data' needs data=(u, y), the offline data to sample from")
        if not isinstance(self.data, (tuple, list)) or len(self.data) != 2:
            raise TypeError("data must be a pair (u, y) of arrays")
        u, y = (np.asarray(a, dtype=float) for a in self.data)
        u, y = u.reshape(len(u), -1), y.reshape(len(y), -1)
        if u.shape[1] != plant.nu or y.shape[1] != plant.ny or len(u) != len(y):
            raise ValueError(
                f"data must be (u, y) of shapes (T, {plant.nu}) and (T, {plant.ny}), got "
                f"{u.shape} and {y.shape}"
            )
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
            raise ValueError("data must be finite")
        if self.data_x0 is not None:
            self._check_x0(self.data_x0, "data_x0")
        return u, y

    @staticmethod
    def _check_starts(starts) -> list | None:
        if starts is None:
            return None
        if isinstance(starts, (str, bytes)) or not hasattr(starts, "__iter__"):
            raise TypeError(f"starts must be a sequence of starts, got {starts!r}")
        out = []
        for v in starts:
            if isinstance(v, str):
                if v not in ("controller", "hanke_raus"):
                    raise ValueError(
                        f"a start must be a float, 'controller' or 'hanke_raus', got {v!r}"
                    )
                out.append(v)
            else:
                out.append(validation.check_positive(v, "starts[...]"))
        if not out:
            raise ValueError("starts must hold at least one start")
        return out

    def _reference(self) -> np.ndarray:
        """The constant reference as a ``(p,)`` array (0 when None)."""
        p = self.surrogate.ny
        if self.reference is None:
            return np.zeros(p)
        expected = (
            f"reference must be a scalar or a ({p},) vector: the training episodes track a "
            f"constant set-point"
        )
        if isinstance(self.reference, (str, bytes)) or callable(self.reference):
            raise TypeError(f"{expected}, got {type(self.reference).__name__}")
        try:
            r = np.asarray(self.reference, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"{expected}, got {self.reference!r}") from exc
        if r.ndim == 0:
            r = np.full(p, float(r))
        elif r.shape != (p,):
            raise ValueError(f"{expected} (trajectories are not supported), got shape {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError(f"reference must be finite, got {self.reference!r}")
        return r

    # ---------------------------------------------------------------- episodes
    def _x0(self, rng: np.random.Generator) -> np.ndarray:
        if callable(self.x0):
            return self._check_x0(self.x0(rng), "x0(rng)")
        if self.x0 is None:
            return self._x0_default()
        return self._check_x0(self.x0, "x0")

    def episode(
        self,
        controller,
        lambdas: dict,
        x0: np.ndarray,
        *,
        gradient: bool = True,
        noise: np.ndarray | None = None,
        window: tuple | None = None,
    ) -> tuple[float, np.ndarray]:
        """Episode cost and its gradient with respect to log λ (order of ``tune``).

        The timeline is :func:`deepc_casadi.simulate`'s: ``T_ini`` steps of zero input
        (clipped to the controller's input bounds) fill the first window, then ``steps``
        controlled steps; every applied input is saturated at the surrogate's actuator
        limits (:func:`deepc_casadi.simulate.actuator_limits`), and a saturated channel
        carries no derivative. Noise-free, the cost is the sum of ``simulate``'s
        ``stage_cost`` over the controlled steps of the same run.

        A step whose QP is not solved applies the controller's fallback input
        (:meth:`DeePC.make_step`) and contributes no derivative through the QP; such steps
        are counted in ``last_episode_failures``.

        Parameters
        ----------
        controller : DeePC
            The controller being tuned (its data; ``lambdas`` override its weights).
        lambdas : dict
            ``{"lambda_g": ..., "lambda_y": ...}``; a missing key means the controller's own.
        x0 : array_like
            Initial surrogate state (``nx`` numbers).
        gradient : bool
            Skip the sensitivities when False (cost only).
        noise : ndarray (T_ini + steps, p), optional
            Output noise added to the measurements the controller sees and the cost is
            evaluated on (a fixed realisation: the episode stays a deterministic function
            of λ). Without it, noise-free surrogate episodes favour ever smaller λ_g.
        window : tuple of ndarray, optional
            ``(u_ini, y_ini)`` of shapes ``(T_ini, m)``, ``(T_ini, p)``: the first window,
            e.g. from the data, replacing the ``T_ini`` open-loop steps (``x0`` is then the
            state at its end; the first ``T_ini`` rows of ``noise`` are not used).

        Returns
        -------
        cost : float
            ``Σ_k (y_k - r)ᵀQ(y_k - r) + u_kᵀRu_k`` over the episode.
        gradient : ndarray, shape (len(tune),)
            Its derivative with respect to ``log λ`` (zeros when ``gradient=False``).

        Raises
        ------
        ValueError
            If ``x0`` or ``noise`` has the wrong shape, or ``reference`` is not constant.
        """
        c = controller
        m, p, Ti = c.m, c.p, c.T_ini
        nx = self.surrogate.nx
        r = self._reference()
        Q, R = c.spec.Q, c.spec.R
        nt = len(self.tune)
        x = self._check_x0(x0, "x0").copy()
        lambdas = {"lambda_g": c.lambda_g, "lambda_y": c.lambda_y, **lambdas}
        p_lo, p_hi = actuator_limits(self.surrogate, m)
        # simulate's open-loop input: 0 within the controller's bounds, then the actuators'
        u_open = np.clip(np.clip(np.zeros(m), c.spec.u_min, c.spec.u_max), p_lo, p_hi)
        dx = np.zeros((nx, nt))
        u_win, y_win = np.zeros((Ti, m)), np.zeros((Ti, p))
        du_win, dy_win = np.zeros((Ti, m, nt)), np.zeros((Ti, p, nt))
        v = np.zeros((Ti + self.steps, p)) if noise is None else np.asarray(noise, float)
        if v.shape != (Ti + self.steps, p):
            raise ValueError(
                f"noise must have shape (T_ini + steps, p) = {(Ti + self.steps, p)}, got {v.shape}"
            )
        if window is not None:
            # a window from the data: measured, so fixed with respect to λ
            u_win = np.array(window[0], dtype=float).reshape(Ti, m)
            y_win = np.array(window[1], dtype=float).reshape(Ti, p)
        # else fill the first window open loop (its derivative w.r.t. λ is zero)
        for k in range(Ti if window is None else 0):
            xn, yk, *_ = self._jac(x, u_open)
            u_win[k] = u_open
            y_win[k] = yk.full().ravel() + v[k]
            x = xn.full().ravel()
        J, dJ = 0.0, np.zeros(nt)
        lam_g, lam_y = lambdas["lambda_g"], lambdas["lambda_y"]
        c.reset()
        self.last_episode_failures = 0
        for k in range(self.steps):
            u_c = c.make_step(u_win, y_win, r, lambda_g=lam_g, lambda_y=lam_y)
            solved = c.last_solution.solved
            self.last_episode_failures += not solved
            # the actuators saturate; a clipped channel does not move with λ (a limit
            # reached exactly still passes the derivative: the one-sided one of the clip)
            u0 = np.clip(u_c, p_lo, p_hi)
            free = ((u_c >= p_lo) & (u_c <= p_hi)).astype(float)[:, None]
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
                du = du * free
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
            Controller whose weights are tuned (its own ``lambda_g``/``lambda_y`` start;
            a start outside ``bounds`` is moved to the nearest bound, with a warning).
        progress : bool
            Show a progress bar.
        callback : callable, optional
            ``callback(HuntEpoch)`` after each epoch.

        Returns
        -------
        float
            The tuned λ_g (the last iterate; ``lambda_y`` is stored too when tuned).

        Raises
        ------
        ValueError
            If the surrogate's input/output dimensions differ from the controller's.

        Warns
        -----
        UserWarning
            When a tuned weight of the controller lies outside ``bounds``.
        """
        if controller.m != self.surrogate.nu or controller.p != self.surrogate.ny:
            raise ValueError(
                f"surrogate has nu={self.surrogate.nu}, ny={self.surrogate.ny}; "
                f"the controller m={controller.m}, p={controller.p}"
            )
        lo, hi = self.bounds = self._check_bounds(self.bounds)
        lam = {"lambda_g": controller.lambda_g, "lambda_y": controller.lambda_y}
        for n in self.tune:
            if not lo <= lam[n] <= hi:
                moved = min(max(lam[n], lo), hi)
                warnings.warn(
                    f"DeePCHuntTuner: the controller's {n} = {lam[n]:g} lies outside "
                    f"bounds = ({lo:g}, {hi:g}); training starts from {moved:g}, the nearest "
                    f"bound, and cannot leave the range. Pass bounds=(lo, hi) containing "
                    f"{lam[n]:g} to tune from there.",
                    stacklevel=2,
                )
                lam[n] = moved
        self._states = self._data_states() if isinstance(self.x0, str) else None
        t_start = time.perf_counter()
        self.runs = []
        if self._starts is None:
            lam, self.history = self._train(controller, lam, progress, callback)
        else:
            best = None
            for start in self._starts:
                lam_s = dict(lam, lambda_g=self._start_value(controller, start, lo, hi))
                start_lam = lam_s["lambda_g"]
                lam_s, hist = self._train(controller, lam_s, progress, callback)
                cost = self._evaluate(controller, lam_s)
                run = dict(start=start_lam, lambda_g=lam_s["lambda_g"], eval_cost=cost)
                self.runs.append(dict(run, history=hist))
                if best is None or cost < best[0]:
                    best = (cost, lam_s, hist)
            _, lam, self.history = best
        self.lambda_g = lam["lambda_g"]
        # only a tuned λ_y is handed to simulate (None: the controller's own)
        self.lambda_y = lam["lambda_y"] if "lambda_y" in self.tune else None
        self.fit_time = time.perf_counter() - t_start
        return self.lambda_g

    def _start_value(self, controller, start, lo: float, hi: float) -> float:
        """λ_g of one entry of ``starts``, clamped to the bounds."""
        if start == "controller":
            value = controller.lambda_g
        elif start == "hanke_raus":
            from .hanke_raus import HankeRausTuner

            r = self._reference()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # l1 controllers: a documented transfer
                value = HankeRausTuner(on_l1="ignore").fit(
                    controller, y_ref=r if np.any(r) else np.ones(r.size)
                )
        else:
            value = float(start)
        return min(max(float(value), lo), hi)

    def _data_states(self) -> np.ndarray:
        """Surrogate states ``x_0 .. x_T`` along the data's inputs (for ``x0="data"``)."""
        u, _ = self._data
        x = (
            self._check_x0(self.data_x0, "data_x0")
            if self.data_x0 is not None
            else self._x0_default()
        )
        xs = [x]
        for uk in u:
            x = self._jac(x, uk)[0].full().ravel()
            xs.append(x)
        return np.array(xs)

    def _x0_default(self) -> np.ndarray:
        if getattr(self.surrogate, "x0", None) is None:
            return np.zeros(self.surrogate.nx)
        return self._check_x0(self.surrogate.x0, "surrogate.x0")

    def _start(self, controller, rng: np.random.Generator) -> tuple[np.ndarray, tuple | None]:
        """An episode's initial state and window (None: ``T_ini`` open-loop steps)."""
        if self._states is None:
            return self._x0(rng), None
        u, y = self._data
        Ti = controller.T_ini
        if len(u) < Ti:
            raise ValueError(f"data hold {len(u)} samples, fewer than T_ini = {Ti}")
        tau = int(rng.integers(Ti, len(u) + 1))  # int64: no wrap-around for long data
        return self._states[tau], (u[tau - Ti : tau], y[tau - Ti : tau])

    def _noise(self, controller, rng: np.random.Generator) -> np.ndarray | None:
        if not self.noise_variance:
            return None
        n_v = controller.T_ini + self.steps
        return rng.normal(0.0, np.sqrt(self.noise_variance), (n_v, controller.p))

    def _evaluate(self, controller, lam: dict) -> float:
        """Mean cost of ``lam`` on the common evaluation episodes (their own seed stream)."""
        rng = np.random.default_rng([0 if self.seed is None else self.seed, 1])
        costs = []
        for _ in range(self.eval_episodes):
            v = self._noise(controller, rng)
            x0, window = self._start(controller, rng)
            costs.append(
                self.episode(controller, lam, x0, gradient=False, noise=v, window=window)[0]
            )
        return float(np.mean(costs))

    def _train(self, controller, lam: dict, progress: bool, callback) -> tuple[dict, list]:
        """One training run from ``lam``: the last iterate and the epochs."""
        lam = dict(lam)
        rng = np.random.default_rng(self.seed)
        lo, hi = self.bounds
        theta = np.log([lam[n] for n in self.tune])
        log_lo, log_hi = math.log(lo), math.log(hi)
        opt = _Rprop(lr=self.lr) if self.optimizer == "rprop" else _Adam(lr=self.lr)
        history = []
        it = range(self.epochs)
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(it, desc="DeePC-Hunt", unit="epoch")
        for ep in it:
            t0 = time.perf_counter()
            J, dJ, failed = 0.0, np.zeros(len(self.tune)), 0
            for _ in range(self.batch):
                v = self._noise(controller, rng)
                x0, window = self._start(controller, rng)
                Jb, dJb = self.episode(controller, lam, x0, noise=v, window=window)
                J, dJ = J + Jb / self.batch, dJ + dJb / self.batch
                failed += self.last_episode_failures
            rec = HuntEpoch(
                ep,
                dict(lam),
                J,
                dict(zip(self.tune, dJ.tolist(), strict=True)),
                time.perf_counter() - t0,
                failed,
            )
            history.append(rec)
            if callback is not None:
                callback(rec)
            theta = np.clip(opt.update(theta, dJ), log_lo, log_hi)
            for j, n in enumerate(self.tune):
                # exp(log hi) may round above hi: keep λ itself inside the bounds
                lam[n] = min(max(float(np.exp(theta[j])), lo), hi)
        # the result is the last iterate: epochs start from different states, so their
        # costs are not comparable enough to pick a "best" one
        return lam, history
