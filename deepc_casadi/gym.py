"""λ_g tuning as a Gymnasium environment, and any policy as a :class:`~deepc_casadi.Tuner`.

:class:`LambdaTuningEnv` turns a scenario of :mod:`deepc_casadi.experiments` into a
reinforcement-learning problem: one episode is one closed-loop run (the scenario's plant,
data set, controller, noise and initial state, seeded by ``reset(seed=...)``), one step is
one sample. The observation is the window features of the paper's S-DeePC, ``‖u‖₂`` and
the RMSE ``M`` of ``y − r`` over the last ``window`` samples, and the last λ_g; the action
is λ_g, on a log scale (a ``Box``) or as an index into a grid (``Discrete``, the paper's grid
by default); the reward is minus the paper's window objective ``J = |‖u‖₂ − M|`` or minus
the stage cost.

:class:`GymPolicyTuner` deploys any ``policy(obs) -> action`` (a trained agent of any RL
library) as a tuner in :func:`~deepc_casadi.simulate` and in ``compare``.

This module is part of the wiring layer (with :mod:`deepc_casadi.cli` and
:mod:`deepc_casadi.experiments`); it needs the ``gym`` extra
(``pip install "deepc-casadi[gym]"``).

Examples
--------
>>> from deepc_casadi.gym import LambdaTuningEnv
>>> env = LambdaTuningEnv("gaussian", steps=60, action="grid")
>>> obs, info = env.reset(seed=0)
>>> obs.shape, int(env.action_space.n)
((3,), 101)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.n // 2)
>>> bool(reward <= 0), info["status"]
(True, 'solved')
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - exercised without the extra
    raise ImportError("deepc_casadi.gym needs gymnasium: pip install 'deepc-casadi[gym]'") from exc

from .experiments.scenarios import Scenario, get_scenario
from .simulate import actuator_limits

__all__ = ["GymPolicyTuner", "LambdaTuningEnv", "window_observation"]

REWARDS = ("J", "stage")


def window_observation(y, u, r, t: int, window: int, last_lambda: float) -> np.ndarray:
    """The observation at step ``t``: ``[‖u‖₂, M, λ]`` over the last ``window`` samples.

    Parameters
    ----------
    y, u, r : ndarray (steps, ·)
        Outputs, inputs and references of the run; rows ``0 .. t-1`` are used.
    t : int
        The step about to be decided (the window is ``max(0, t - window) .. t - 1``).
    window : int
        Samples per window.
    last_lambda : float
        The λ_g used at the previous step.

    Returns
    -------
    ndarray (3,)
        ``‖u‖₂`` of the window's inputs (all channels), the RMSE of ``y − r`` over it, and
        ``last_lambda`` (zeros for an empty window).

    Examples
    --------
    >>> import numpy as np
    >>> u = np.ones((5, 1)); y = np.zeros((5, 1))
    >>> window_observation(y, u, y, 5, 4, 0.1).tolist()
    [2.0, 0.0, 0.1]
    """
    lo = max(0, t - window)
    if t <= lo:
        return np.array([0.0, 0.0, float(last_lambda)])
    uu = np.asarray(u[lo:t], float)
    e = np.asarray(y[lo:t], float) - np.asarray(r[lo:t], float)
    return np.array([np.linalg.norm(uu), math.sqrt(float(np.mean(e**2))), float(last_lambda)])


class _Actions:
    """Action <-> λ_g for a log-scale Box or a grid."""

    def __init__(self, kind: str, grid, lambda_range) -> None:
        if kind not in ("continuous", "grid"):
            raise ValueError(f"action must be 'continuous' or 'grid', got {kind!r}")
        self.kind = kind
        if kind == "grid":
            self.grid = np.asarray(grid, float).ravel()
            if self.grid.size < 2 or not np.all(np.isfinite(self.grid) & (self.grid > 0)):
                raise ValueError("grid must hold at least 2 positive, finite λ_g values")
            self.space = spaces.Discrete(self.grid.size)
        else:
            lo, hi = (float(v) for v in lambda_range)
            if not (0 < lo < hi < math.inf):
                raise ValueError(f"lambda_range must be 0 < low < high, got {lambda_range!r}")
            self.log_lo, self.log_hi = math.log10(lo), math.log10(hi)
            self.space = spaces.Box(self.log_lo, self.log_hi, shape=(1,), dtype=np.float64)

    def to_lambda(self, action) -> float:
        if self.kind == "grid":
            a = int(np.asarray(action).reshape(()))
            if not 0 <= a < self.grid.size:
                raise ValueError(f"action {a} is outside 0..{self.grid.size - 1}")
            return float(self.grid[a])
        a = float(np.asarray(action, float).reshape(-1)[0])
        if not math.isfinite(a):
            raise ValueError(f"action must be a finite log10(λ_g), got {action!r}")
        return 10.0 ** min(max(a, self.log_lo), self.log_hi)


class LambdaTuningEnv(gymnasium.Env):
    """One closed-loop run of a scenario as a Gymnasium episode; the action is λ_g.

    Parameters
    ----------
    scenario : str or Scenario
        A key of :data:`~deepc_casadi.experiments.SCENARIOS` or a scenario (e.g. from
        :func:`~deepc_casadi.experiments.load_scenario`).
    action : {"continuous", "grid"}
        ``"continuous"``: ``Box(log10 λ_min, log10 λ_max, (1,))``, λ_g = 10**action;
        ``"grid"``: ``Discrete(len(grid))``, λ_g = ``grid[action]``.
    reward : {"J", "stage"}
        Minus the window objective ``|‖u‖₂ − M|`` after the step (the paper's), or minus
        the stage cost ``(y−r)ᵀQ(y−r) + uᵀRu`` of the step.
    grid : sequence of float, optional
        The λ_g values of the discrete action (default the scenario's S-DeePC grid).
    lambda_range : (float, float)
        λ_g range of the continuous action (default ``(1e-4, 1e2)``).
    window : int, optional
        Samples of the observation's window and of J (default the scenario's).
    steps : int, optional
        Samples per episode (default the scenario's ``steps``).
    data_seed : int
        Seed of the controller's data set (default 1).
    solver : str
        QP solver of the controller (default ``"daqp"``).
    controller : DeePC, optional
        A controller of the scenario to use instead of building one (e.g. the one a
        ``compare`` training gets in its context); it is reset at every episode.

    Raises
    ------
    ValueError
        For an unknown ``action`` or ``reward``, a bad ``grid`` or ``lambda_range``, or an
        episode too short for one decision.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario: str | Scenario = "gaussian",
        *,
        action: str = "continuous",
        reward: str = "J",
        grid: Sequence[float] | None = None,
        lambda_range: tuple[float, float] = (1e-4, 1e2),
        window: int | None = None,
        steps: int | None = None,
        data_seed: int = 1,
        solver: str = "daqp",
        controller=None,
    ) -> None:
        super().__init__()
        sc = scenario if isinstance(scenario, Scenario) else get_scenario(scenario)
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {', '.join(REWARDS)}, got {reward!r}")
        self.scenario = sc if steps is None else sc.with_steps(int(steps))
        self.reward_kind = reward
        self.window = int(window or sc.window)
        self._actions = _Actions(action, sc.action_grid if grid is None else grid, lambda_range)
        self.action_space = self._actions.space
        self.observation_space = spaces.Box(0.0, np.inf, shape=(3,), dtype=np.float64)
        if controller is None:
            controller = self.scenario.make_controller(data_seed, solver=solver)
        self._ctrl = controller
        self._plant = self.scenario.make_plant()
        self._limits = actuator_limits(self._plant, self._ctrl.m)
        self._start = max(self.scenario.control_start, self._ctrl.T_ini)
        if self.scenario.steps <= self._start:
            raise ValueError(
                f"steps={self.scenario.steps} leaves no decision after the first "
                f"{self._start} samples"
            )
        self._t = 0

    def lambda_of(self, action) -> float:
        """λ_g of an action.

        Parameters
        ----------
        action : int or array_like
            An element of :attr:`action_space`.

        Returns
        -------
        float
            The grid value, or 10**action clipped to the range.
        """
        return self._actions.to_lambda(action)

    def _obs(self) -> np.ndarray:
        t = self._t
        return window_observation(self._y, self._u, self._r, t, self.window, self._last_lam)

    def _advance(self, u_t: np.ndarray) -> None:
        t = self._t
        x_next, y_t = self._plant.step(self._x, u_t)
        self._y_true[t] = np.asarray(y_t, float).ravel()
        self._y[t] = self._y_true[t] + self._v[t]
        self._u[t] = u_t
        self._x = np.asarray(x_next, float).ravel()
        self._t = t + 1

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start a closed-loop run; the samples before control starts are open loop.

        Parameters
        ----------
        seed : int, optional
            Seed of the run's noise (the same seed, the same noise); None: a fresh draw.
        options : dict, optional
            Not used.

        Returns
        -------
        observation : ndarray (3,)
            At the first controlled step.
        info : dict
            ``t`` (the step), ``lambda_g`` (the controller's default λ_g, the "last λ").
        """
        super().reset(seed=seed)
        sc, p, m = self.scenario, self._ctrl.p, self._ctrl.m
        steps = sc.steps
        self._v = np.asarray(sc.make_noise().sample(steps, p, sc.dt, self.np_random), float)
        self._y = np.zeros((steps, p))
        self._y_true = np.zeros((steps, p))
        self._u = np.zeros((steps, m))
        self._r = np.broadcast_to(
            np.asarray(sc.reference, float), (steps + self._ctrl.horizon, p)
        ).copy()
        self._x = sc.initial_state()
        self._last_lam = float(self._ctrl.lambda_g)
        self._ctrl.reset()
        self._t = 0
        zero = np.clip(np.zeros(m), self._ctrl.spec.u_min, self._ctrl.spec.u_max)
        while self._t < self._start:
            self._advance(zero)
        return self._obs(), {"t": self._t, "lambda_g": self._last_lam}

    def step(self, action):
        """One closed-loop sample with the λ_g of ``action``.

        Parameters
        ----------
        action : int or array_like
            An element of :attr:`action_space`.

        Returns
        -------
        observation : ndarray (3,)
            Window features after the step, and the λ_g just used.
        reward : float
            Minus J of the window ending at this step, or minus the stage cost.
        terminated : bool
            Always False (the run has no terminal state).
        truncated : bool
            True after the scenario's last sample.
        info : dict
            ``t``, ``lambda_g`` and the controller's ``status`` of the step.
        """
        if self._t >= self.scenario.steps:
            raise RuntimeError("the episode is over: call reset()")
        lam = self.lambda_of(action)
        t, Ti, N = self._t, self._ctrl.T_ini, self._ctrl.horizon
        u_t = self._ctrl.make_step(
            self._u[t - Ti : t], self._y[t - Ti : t], self._r[t : t + N], lambda_g=lam
        )
        status = self._ctrl.last_step_status
        # the plant's actuators saturate, as in simulate()
        self._advance(np.clip(np.asarray(u_t, float), *self._limits))
        self._last_lam = lam
        obs = self._obs()
        if self.reward_kind == "J":
            reward = -abs(obs[0] - obs[1])
        else:
            e = self._y[t] - self._r[t]
            spec = self._ctrl.spec
            reward = -float(e @ spec.Q @ e + self._u[t] @ spec.R @ self._u[t])
        truncated = self._t >= self.scenario.steps
        return obs, float(reward), False, truncated, {"t": t, "lambda_g": lam, "status": status}


class GymPolicyTuner:
    """Any policy ``obs -> action`` as a λ_g tuner (the observation of
    :class:`LambdaTuningEnv`).

    Parameters
    ----------
    policy : callable
        ``policy(observation) -> action``; an object with a ``predict`` method returning
        ``(action, state)`` (the stable-baselines3 convention) is called through it.
    window : int
        Samples of the observation's window (the environment's).
    action : {"continuous", "grid"}
        How to read the action (as the environment's).
    grid : sequence of float, optional
        The grid of a discrete action (required for ``"grid"``).
    lambda_range : (float, float)
        Range of a continuous action (default ``(1e-4, 1e2)``).
    initial_lambda : float
        The "last λ" of the first observation (default 0.03, the paper's baseline).

    Examples
    --------
    >>> t = GymPolicyTuner(lambda obs: 0.0, window=40)  # log10 λ_g = 0: λ_g = 1
    >>> t.reset(); t.propose(0, None)
    1.0
    """

    def __init__(
        self,
        policy: Callable | Any,
        *,
        window: int,
        action: str = "continuous",
        grid: Sequence[float] | None = None,
        lambda_range: tuple[float, float] = (1e-4, 1e2),
        initial_lambda: float = 0.03,
    ) -> None:
        if hasattr(policy, "predict"):
            self._policy = lambda obs: policy.predict(obs, deterministic=True)[0]
        elif callable(policy):
            self._policy = policy
        else:
            raise TypeError(f"policy must be callable or have predict(), got {policy!r}")
        if action == "grid" and grid is None:
            raise ValueError("action='grid' needs the grid of λ_g values")
        self._actions = _Actions(action, grid, lambda_range)
        self.window = int(window)
        self.initial_lambda = float(initial_lambda)
        self.reset()

    def reset(self) -> None:
        """Start a run: the last λ is the initial one."""
        self._last = self.initial_lambda
        self.lambda_history: list[float] = []

    def propose(self, t: int, history) -> float:
        """λ_g of the policy's action for the observation at step ``t``.

        Parameters
        ----------
        t : int
            The step about to be controlled.
        history : ClosedLoopHistory or None
            The run so far (None: an empty window).

        Returns
        -------
        float
            The action's λ_g.
        """
        if history is None:
            obs = np.array([0.0, 0.0, self._last])
        else:
            obs = window_observation(history.y, history.u, history.r, t, self.window, self._last)
        lam = self._actions.to_lambda(self._policy(obs))
        self._last = lam
        self.lambda_history.append(lam)
        return lam

    def observe(self, t: int, history) -> None:
        """Nothing: the policy is deployed as trained.

        Parameters
        ----------
        t : int
            Current step.
        history : ClosedLoopHistory
            The run so far.
        """
