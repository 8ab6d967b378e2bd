"""The S-DeePC tuner: λ_g chosen by a SARSA Q-table (Wang et al., arXiv 2505.24572, §3).

The closed loop is summarised over a window of the last ``n`` samples by two features, the
input energy ``‖u‖₂`` and the tracking RMSE ``M`` of ``y - r``. Their bins form the state, the
λ_g grid the actions, and ``R = -|a‖u‖₂ - b M|`` the reward; the table is learned offline on
a simulator (:meth:`SarsaTuner.train`) and then deployed, optionally still learning.

Choices this module makes where the paper is silent (see DESIGN.md §6, TUNERS.md §3):

* one decision per control step on a sliding window (``decide_every`` changes the period);
* before a full window exists the features use the samples available so far;
* MIMO RMSE is ``sqrt(mean over samples and channels)``;
* bin ranges ``[0, U_max]``, ``[0, M_max]`` are the 99th percentiles of the features seen in
  a first training pass, then fixed;
* the first decision of a run is ε-greedy on the current table (uniformly random on the
  all-zero initial table, since all actions tie).
"""

from __future__ import annotations

import json
import math
import os
import warnings
import zipfile
import zlib
from collections import deque
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from deepc_casadi.fileio import atomic_open
from deepc_casadi.validation import check_integer

if TYPE_CHECKING:
    from deepc_casadi import ClosedLoopHistory, DeePC

__all__ = ["SarsaTuner", "PAPER_ACTIONS"]

#: The paper's action set ``{0.006 j, j = 1..101}`` = ``[0.006, 0.012, ..., 0.606]``.
#: Rounded to 12 decimals so that every value is the double nearest to its decimal (0.03 is
#: the same number as the fixed baseline's 0.03).
PAPER_ACTIONS = np.round(0.006 * np.arange(1, 102), 12)

_FORMAT = "deepc-casadi/sarsa-qtable"
_VERSION = 1
_ARRAYS = ("format", "version", "q", "visits", "u_edges", "m_edges", "actions", "hyper")
_HYPER_KEYS = (
    "window",
    "epsilon",
    "alpha",
    "gamma",
    "a",
    "b",
    "decide_every",
    "explore",
    "learn",
    "seed",
    "reward",
)


def _unit(value: object, name: str, low_open: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0 or v > 1 or (low_open and v == 0):
        interval = "(0, 1]" if low_open else "[0, 1]"
        raise ValueError(f"{name} must lie in {interval}, got {value!r}")
    return v


def _finite(value: object, name: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


class SarsaTuner:
    """S-DeePC: choose λ_g from a SARSA Q-table over window features of the closed loop.

    At each decision the tuner computes, over the last ``window`` samples of the history,

    * ``‖u‖₂ = sqrt(Σ_t ‖u_t‖²)`` (the 2-norm of the stacked inputs) and
    * ``M = sqrt(mean_{t, i} (y_{t,i} - r_{t,i})²)`` (RMSE over samples *and* channels),

    bins them into the state ``s = (bin(‖u‖₂), bin(M))``, scores the window with the reward
    ``R = reward(‖u‖₂, M)`` (default ``-|a‖u‖₂ - b M|``), picks the next action ``a'``
    ε-greedily from ``Q(s, ·)`` and, when learning, applies the SARSA update to the previous
    decision::

        Q(s_prev, a_prev) += alpha * (R + gamma * Q(s, a') - Q(s_prev, a_prev))

    so the reward of a window is credited to the action chosen at its start (the paper's
    ``Q(x_{k-1}, λ_{g,k})`` update with ``R_k`` and ``Q(x_k, λ_{g,k+1})``).

    Parameters
    ----------
    window : int
        Window length ``n`` in samples (paper: 40).
    epsilon : float
        Exploration probability in [0, 1] (paper: 0.35).
    alpha : float
        Learning rate in (0, 1] (paper: 0.53).
    gamma : float
        Discount factor in [0, 1] (paper: 0.86).
    a, b : float
        Weights of ``‖u‖₂`` and ``M`` in the default reward (paper: 1, 1).
    reward : callable, optional
        ``reward(norm_u, rmse) -> float`` replacing the default ``-|a norm_u - b rmse|``.
    actions : array_like, optional
        The λ_g grid, finite and > 0 (default :data:`PAPER_ACTIONS`, 101 values).
    bins : int or (int, int)
        Number of uniform bins of ``‖u‖₂`` and of ``M`` (default 101 each).
    ranges : (float, float), optional
        ``(U_max, M_max)``: fix the bin ranges ``[0, U_max]`` and ``[0, M_max]`` now instead of
        learning them in :meth:`train`. Values beyond a range fall into its end bin.
    decide_every : int or "window"
        Decide every this many control steps and hold λ_g in between (default 1: every step,
        on a sliding window). ``"window"``: every ``window`` steps, so that each decision's
        window holds exactly the samples since the previous one (non-overlapping windows).
    explore : bool
        ε-greedy when True, greedy when False (ties are always broken uniformly at random).
    learn : bool
        Apply the SARSA update online.
    seed : int, optional
        Seed of the tuner's generator (exploration and tie breaks). :meth:`reset`, called by
        :func:`deepc_casadi.simulate` at the start of each run, re-seeds it, so two runs with
        the same table and seed make the same choices.
    q_init : float
        Initial value of every Q entry (default 0, the paper's implied start). Rewards are
        ``<= 0``, so 0 makes every untried pair optimistic; a value below the typical return
        (e.g. -1) makes the greedy choice prefer tried pairs.
    min_visits : int
        Visits of a state-action pair before its Q-value is trusted by the greedy choice
        (default 0: every value is). The greedy choice is the argmax over the state's
        trusted actions; a state without one chooses uniformly at random (as an all-equal
        row does).
    history : int or None
        How many of the latest decisions (and proposed λ_g) the ``*_history`` diagnostics
        keep (default 100 000; None: all of a run). The learning uses none of them, so memory
        stays bounded over an unbounded deployment.

    Attributes
    ----------
    q : ndarray (bins_u, bins_m, n_actions)
        The Q-table, initially ``q_init``.
    visits : ndarray of int, same shape
        How often each state-action pair was taken at a decision (training and deployment).
    u_edges, m_edges : ndarray or None
        Bin edges (``bins + 1`` values), ``None`` until the ranges are known.
    actions : ndarray
        The λ_g grid.
    training_log : dict or None
        What the last :meth:`train` did (see there).

    Notes
    -----
    Features before a full window exists use the samples available so far (``min(window,
    history.t)`` of them, including open-loop samples before ``control_start``); ``‖u‖₂`` is
    not rescaled, so early windows read as low-effort states. Training and deployment go
    through the same code, so the table has seen such states too.

    The first decision of a run has no previous pair to update; its action is ε-greedy on
    the current table, which on the all-zero initial table is uniformly random (all tie).

    ``‖u‖₂`` is a sum over the window and ``M`` a mean, so their ratio depends on ``window``.
    On the paper's plant regulated near the origin (N(0, 1e-6) noise) ``‖u‖₂ ≈ 0.07`` and
    ``M ≈ 0.002``: with ``a = b = 1`` the reward is essentially ``-‖u‖₂``. Choose ``a``, ``b``
    so that both terms have similar magnitudes if the balance is meant.

    The state grid is large (101² states): most cells are never visited, and unvisited
    states have an all-zero row whose greedy choice is a uniformly random action. Inspect
    ``visits`` before trusting the greedy policy.

    Examples
    --------
    Learn a small table on the paper's plant from the "λ_g stepped over its grid" data set,
    then deploy it greedily:

    >>> import numpy as np
    >>> from deepc_casadi import DeePC, simulate
    >>> from plants import GaussianNoise, collect_data, paper_lti
    >>> from tuners import SarsaTuner
    >>> plant = paper_lti()
    >>> u, y = collect_data(plant, T=600, variance=1e-3, noise=GaussianNoise(1e-6), seed=1)
    >>> ctrl = DeePC(u, y, T_ini=2, horizon=12, reg_g="l1", lambda_g=0.03)
    >>> tuner = SarsaTuner(window=20, actions=[0.006, 0.03, 0.3], bins=11, seed=0)
    >>> log = tuner.train(plant, ctrl, mode="grid", samples_per_action=40,
    ...                   noise=GaussianNoise(1e-6), seed=1, progress=False)
    >>> tuner.explore = tuner.learn = False
    >>> res = simulate(plant, ctrl, tuner, steps=40, noise=GaussianNoise(1e-6), seed=2)
    >>> bool(np.isin(res.lambda_g[2:], tuner.actions).all())
    True
    >>> np.array_equal(tuner.lambda_history, res.lambda_g[2:])
    True
    """

    def __init__(
        self,
        window: int = 40,
        epsilon: float = 0.35,
        alpha: float = 0.53,
        gamma: float = 0.86,
        a: float = 1.0,
        b: float = 1.0,
        *,
        reward: Callable[[float, float], float] | None = None,
        actions: ArrayLike | None = None,
        bins: int | Sequence[int] = 101,
        ranges: Sequence[float] | None = None,
        decide_every: int = 1,
        explore: bool = True,
        learn: bool = True,
        seed: int | None = None,
        q_init: float = 0.0,
        min_visits: int = 0,
        history: int | None = 100_000,
    ) -> None:
        self.window = check_integer(window, "window", 1)
        self.epsilon = _unit(epsilon, "epsilon")
        self.alpha = _unit(alpha, "alpha", low_open=True)
        self.gamma = _unit(gamma, "gamma")
        self.a = _finite(a, "a")
        self.b = _finite(b, "b")
        if reward is not None and not callable(reward):
            raise TypeError(f"reward must be a callable (norm_u, rmse) -> float, got {reward!r}")
        self.reward_fn = reward
        acts = PAPER_ACTIONS.copy() if actions is None else np.array(actions, dtype=float)
        if acts.ndim != 1 or acts.size == 0 or not np.all(np.isfinite(acts)) or acts.min() <= 0:
            raise ValueError(f"actions must be a non-empty 1-D array of finite λ_g > 0, got {acts}")
        self.actions = acts
        nb = (bins, bins) if isinstance(bins, (int, np.integer)) else tuple(bins)
        if len(nb) != 2:
            raise ValueError(f"bins must be an int or a pair of ints, got {bins!r}")
        self.bins = (check_integer(nb[0], "bins", 1), check_integer(nb[1], "bins", 1))
        if isinstance(decide_every, str):
            if decide_every != "window":
                raise ValueError(
                    f"decide_every must be an integer >= 1 or 'window', got {decide_every!r}"
                )
            decide_every = self.window
        self.decide_every = check_integer(decide_every, "decide_every", 1)
        self.q_init = _finite(q_init, "q_init")
        if (
            isinstance(min_visits, bool)
            or not isinstance(min_visits, (int, np.integer))
            or min_visits < 0
        ):
            raise ValueError(f"min_visits must be an integer >= 0, got {min_visits!r}")
        self.min_visits = int(min_visits)
        self.explore = bool(explore)
        self.learn = bool(learn)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise TypeError(f"seed must be an int or None, got {seed!r}")
        self.seed = None if seed is None else int(seed)
        self.history = None if history is None else check_integer(history, "history", 1)

        shape = (*self.bins, self.actions.size)
        self.q = np.full(shape, self.q_init)
        self.visits = np.zeros(shape, dtype=np.int64)
        self.u_edges: np.ndarray | None = None
        self.m_edges: np.ndarray | None = None
        if ranges is not None:
            if len(ranges) != 2:
                raise ValueError(f"ranges must be (U_max, M_max), got {ranges!r}")
            self._set_ranges(*ranges)
        self.training_log: dict | None = None
        # training internals: a seed override per episode and a recorder that bypasses the table
        self._run_seed: Any = None
        self._collect: list | None = None
        self._behaviour: int | None = None
        self.reset()

    # ------------------------------------------------------------------ Tuner protocol
    def reset(self) -> None:
        """Start a new run: forget the previous decision and the run's diagnostics, re-seed.

        The table, the visit counts and the bin edges are kept.
        """
        seed = self._run_seed if self._run_seed is not None else self.seed
        self.rng = np.random.default_rng(seed)
        self._prev: tuple[tuple[int, int], int] | None = None
        self._action: int | None = None
        self._n_proposed = 0
        # ring buffers: an unbounded deployment keeps the last `history` decisions only
        self._lam: deque[float] = deque(maxlen=self.history)
        self._steps: deque[int] = deque(maxlen=self.history)
        self._rewards: deque[float] = deque(maxlen=self.history)
        self._features: deque[tuple[float, float]] = deque(maxlen=self.history)
        self._states: deque[tuple[int, int]] = deque(maxlen=self.history)
        self._actions: deque[int] = deque(maxlen=self.history)

    def propose(self, t: int, history: ClosedLoopHistory) -> float:
        """λ_g for step ``t``: a new decision every ``decide_every`` calls, else the last one.

        Parameters
        ----------
        t : int
            Current step.
        history : ClosedLoopHistory
            Signals up to step ``t - 1`` (``history.t == t``).

        Returns
        -------
        float
            A value of :attr:`actions` (> 0).
        """
        if self._n_proposed % self.decide_every == 0:
            norm_u, rmse = self.window_features(history)
            self._steps.append(int(t))
            if self._collect is not None:
                self._action = self._behaviour_action()
                self._collect.append((norm_u, rmse, self._action))
                self._features.append((norm_u, rmse))
                self._actions.append(self._action)
            else:
                self._action = self._decide(norm_u, rmse)
        self._n_proposed += 1
        lam = float(self.actions[self._action])
        self._lam.append(lam)
        return lam

    def observe(self, t: int, history: ClosedLoopHistory) -> None:
        """Nothing to do: SARSA needs the next action, so the update for a window happens at
        the next decision (in :meth:`propose`), when ``a'`` is chosen.

        Parameters
        ----------
        t : int
            Current step.
        history : ClosedLoopHistory
            The run so far (not used).
        """

    # ------------------------------------------------------------------ the learning rule
    def window_features(self, history: ClosedLoopHistory) -> tuple[float, float]:
        """``(‖u‖₂, RMSE of y - r)`` over the last ``min(window, history.t)`` samples.

        Parameters
        ----------
        history : ClosedLoopHistory
            Uses ``u``, ``y`` and ``r`` up to (not including) index ``history.t``.

        Returns
        -------
        norm_u : float
            ``sqrt(Σ u²)`` over the window's samples and input channels.
        rmse : float
            ``sqrt(mean (y - r)²)`` over the window's samples and output channels.

        Examples
        --------
        >>> import numpy as np
        >>> from deepc_casadi import ClosedLoopHistory
        >>> h = ClosedLoopHistory(0.01, y=np.ones((5, 2)), u=np.full((5, 1), 2.0),
        ...                       r=np.zeros((5, 2)), lambda_g=np.zeros(5),
        ...                       Q=np.eye(2), R=np.eye(1), t=4)
        >>> SarsaTuner(window=3).window_features(h)
        (3.4641016151377544, 1.0)
        """
        t = int(history.t)
        n = min(self.window, t)
        if n <= 0:
            return 0.0, 0.0
        u = np.asarray(history.u[t - n : t], dtype=float)
        e = np.asarray(history.y[t - n : t], dtype=float) - np.asarray(history.r[t - n : t])
        return float(np.sqrt(np.sum(u * u))), float(np.sqrt(np.mean(e * e)))

    def reward(self, norm_u: float, rmse: float) -> float:
        """Reward of a window: ``reward(norm_u, rmse)`` if given, else ``-|a norm_u - b rmse|``.

        Parameters
        ----------
        norm_u, rmse : float
            Window features (see :meth:`window_features`).

        Returns
        -------
        float

        Examples
        --------
        >>> SarsaTuner(a=1.0, b=2.0).reward(0.5, 0.1)
        -0.3
        """
        if self.reward_fn is not None:
            return float(self.reward_fn(norm_u, rmse))
        return -abs(self.a * norm_u - self.b * rmse)

    def state(self, norm_u: float, rmse: float) -> tuple[int, int]:
        """Bin indices of the features; values outside the ranges go to the end bins.

        Bins are half-open ``[e_i, e_{i+1})``.

        Parameters
        ----------
        norm_u, rmse : float
            Window features (see :meth:`window_features`).

        Returns
        -------
        (int, int)
            ``(i_u, i_m)``, each in ``[0, bins)``.

        Raises
        ------
        RuntimeError
            While the bin ranges are unknown (before training, loading or ``ranges=``).

        Examples
        --------
        >>> SarsaTuner(bins=10, ranges=(1.0, 0.1)).state(0.25, 5.0)
        (2, 9)
        """
        if self.u_edges is None or self.m_edges is None:
            raise RuntimeError(
                "SarsaTuner has no bin ranges yet: call train() first, load a trained table, "
                "or pass ranges=(U_max, M_max)"
            )
        iu = int(np.searchsorted(self.u_edges[1:-1], norm_u, side="right"))
        im = int(np.searchsorted(self.m_edges[1:-1], rmse, side="right"))
        return iu, im

    def greedy_action(self, state: tuple[int, int]) -> int:
        """Index of a maximiser of ``Q(state, ·)`` over the trusted actions (``min_visits``),
        ties broken uniformly at random.

        Parameters
        ----------
        state : (int, int)
            Bin indices ``(i_u, i_m)``.

        Returns
        -------
        int
            An index into :attr:`actions`.
        """
        row = self.q[state]
        if self.min_visits > 0:
            # untrusted pairs cannot win; a state with none trusted is chosen at random
            row = np.where(self.visits[state] >= self.min_visits, row, -np.inf)
            if not np.isfinite(row.max()):
                return int(self.rng.integers(row.size))
        best = np.flatnonzero(row == row.max())
        return int(best[0] if best.size == 1 else self.rng.choice(best))

    def select_action(self, state: tuple[int, int]) -> int:
        """ε-greedy action index (greedy when ``explore`` is False).

        Parameters
        ----------
        state : (int, int)
            Bin indices ``(i_u, i_m)``.

        Returns
        -------
        int
            An index into :attr:`actions`: uniformly random with probability ``epsilon``,
            else :meth:`greedy_action`.
        """
        if self.explore and self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.actions.size))
        return self.greedy_action(state)

    def update(
        self,
        state: tuple[int, int],
        action: int,
        reward: float,
        next_state: tuple[int, int],
        next_action: int,
    ) -> float:
        """One SARSA update ``Q(s,a) += alpha (R + gamma Q(s',a') - Q(s,a))``.

        Parameters
        ----------
        state, next_state : (int, int)
            Bin indices ``(i_u, i_m)`` of ``s`` and ``s'``.
        action, next_action : int
            Action indices of ``a`` and ``a'``.
        reward : float
            ``R`` observed after taking ``a`` in ``s``.

        Returns
        -------
        float
            The new ``Q(s, a)``.
        """
        if not math.isfinite(reward):
            raise ValueError(f"reward must be finite, got {reward!r} (diverged closed loop?)")
        sa = (*state, action)
        target = reward + self.gamma * self.q[(*next_state, next_action)]
        self.q[sa] += self.alpha * (target - self.q[sa])
        return float(self.q[sa])

    def decide(self, norm_u: float, rmse: float, action: int | None = None) -> float:
        """Feed the features of the window just observed; return the λ_g to apply next.

        This is the whole per-decision step of :meth:`propose` without a history: bin,
        score, choose ``a'`` (or take ``action``, an index, if given), update the previous
        decision when ``learn`` is on, count the visit.

        Parameters
        ----------
        norm_u, rmse : float
            Window features (see :meth:`window_features`).
        action : int, optional
            Force this action index instead of the ε-greedy choice.

        Returns
        -------
        float
        """
        self._action = self._decide(norm_u, rmse, action)
        return float(self.actions[self._action])

    def _decide(self, norm_u: float, rmse: float, forced: int | None = None) -> int:
        s = self.state(norm_u, rmse)
        r = self.reward(norm_u, rmse)
        if not math.isfinite(r):
            raise ValueError(
                f"the reward of the window (norm_u={norm_u!r}, rmse={rmse!r}) is {r!r}; "
                "it must be finite (diverged closed loop?)"
            )
        a = self.select_action(s) if forced is None else int(forced)
        if self.learn and self._prev is not None:
            self.update(self._prev[0], self._prev[1], r, s, a)
        self.visits[(*s, a)] += 1
        self._prev = (s, a)
        self._features.append((norm_u, rmse))
        self._rewards.append(r)
        self._states.append(s)
        self._actions.append(a)
        return a

    def _behaviour_action(self) -> int:
        if self._behaviour is not None:
            return self._behaviour
        return int(self.rng.integers(self.actions.size))

    def _set_ranges(self, u_max: float, m_max: float) -> None:
        for name, v in (("U_max", u_max), ("M_max", m_max)):
            if not (math.isfinite(float(v)) and float(v) > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        self.u_edges = np.linspace(0.0, float(u_max), self.bins[0] + 1)
        self.m_edges = np.linspace(0.0, float(m_max), self.bins[1] + 1)

    # ------------------------------------------------------------------ diagnostics
    @property
    def ranges(self) -> tuple[float, float] | None:
        """``(U_max, M_max)``, or None before they are known."""
        if self.u_edges is None or self.m_edges is None:
            return None
        return float(self.u_edges[-1]), float(self.m_edges[-1])

    @property
    def lambda_g(self) -> float | None:
        """The λ_g of the last decision (None before the first)."""
        return None if self._action is None else float(self.actions[self._action])

    @property
    def lambda_history(self) -> np.ndarray:
        """λ_g proposed at each controlled step of the current run."""
        return np.asarray(self._lam, dtype=float)

    @property
    def decision_steps(self) -> np.ndarray:
        """Steps ``t`` at which a decision was made in the current run."""
        return np.asarray(self._steps, dtype=int)

    @property
    def reward_history(self) -> np.ndarray:
        """Reward of the window seen at each decision of the current run."""
        return np.asarray(self._rewards, dtype=float)

    @property
    def feature_history(self) -> np.ndarray:
        """``(‖u‖₂, M)`` at each decision of the current run, shape (k, 2)."""
        return np.asarray(self._features, dtype=float).reshape(-1, 2)

    @property
    def state_history(self) -> np.ndarray:
        """Bin indices ``(i_u, i_m)`` at each decision of the current run, shape (k, 2)."""
        return np.asarray(self._states, dtype=int).reshape(-1, 2)

    @property
    def action_history(self) -> np.ndarray:
        """Action index chosen at each decision of the current run."""
        return np.asarray(self._actions, dtype=int)

    @property
    def hyperparameters(self) -> dict:
        """The settings saved with the table (``reward`` is the name of the reward)."""
        return {
            "window": self.window,
            "epsilon": self.epsilon,
            "alpha": self.alpha,
            "gamma": self.gamma,
            "a": self.a,
            "b": self.b,
            "decide_every": self.decide_every,
            "explore": self.explore,
            "learn": self.learn,
            "seed": self.seed,
            "reward": _reward_name(self.reward_fn),
            "q_init": self.q_init,
            "min_visits": self.min_visits,
        }

    # ------------------------------------------------------------------ offline stage
    def train(
        self,
        plant,
        controller: DeePC,
        *,
        episodes: int | None = None,
        steps: int | None = None,
        reference: Any = 0.0,
        noise: Any = None,
        x0: ArrayLike | Callable[[np.random.Generator], ArrayLike] | None = None,
        seed: int | None = None,
        mode: str = "episodes",
        samples_per_action: int | None = None,
        percentile: float = 99.0,
        control_start: int = 0,
        progress: bool = True,
    ) -> dict:
        """Learn the table offline in closed loop on a simulator (Algorithm 1, offline stage).

        ``mode="episodes"``: ``episodes`` closed-loop runs of ``steps`` samples with ε-greedy
        exploration and learning on. ``mode="grid"``: the paper's data set, "λ_g stepped over
        its grid, N samples per value": for each action one run of ``samples_per_action``
        samples with λ_g held at that value, whose transitions (with ``a' = a``) are fed to
        the SARSA update; ``episodes`` repeats the sweep.

        Bin ranges: if they are not known yet, they are learned from a first pass and then
        fixed: ``U_max``, ``M_max`` = the ``percentile``-th percentile of the window features
        seen at its decisions (the maximum if that is 0, and 1 if all are 0). In "episodes"
        mode the first pass is the first episode, run with uniformly random λ_g; in "grid"
        mode it is the whole first sweep. The transitions of the first pass are then replayed
        through the update in their order, so no simulation is wasted. Known ranges (from
        ``ranges=``, a loaded table or an earlier ``train``) are kept.

        Every run starts from ``x0`` with its own noise and exploration streams drawn from
        ``seed``; the tuner's ``explore``/``learn`` switches are restored afterwards and its
        run diagnostics are cleared.

        Parameters
        ----------
        plant : plants.Plant
            The simulator.
        controller : DeePC
            The controller whose λ_g is tuned.
        episodes : int, optional
            Runs ("episodes", default 20) or sweeps over the grid ("grid", default 1).
        steps : int, optional
            Samples per run in "episodes" mode (default 2200, the paper's run length).
        reference, noise, control_start
            Passed to :func:`deepc_casadi.simulate`.
        x0 : array_like or callable, optional
            Initial state, or ``x0(rng) -> state`` to vary it per run.
        seed : int, optional
            Seed of the whole training.
        mode : {"episodes", "grid"}
        samples_per_action : int, optional
            Samples per λ_g value in "grid" mode (default 1000, the paper's).
        percentile : float
            Percentile in (0, 100] that sets the bin ranges (default 99).
        progress : bool
            Show a tqdm progress bar over the runs.

        Returns
        -------
        dict
            ``mode``, ``runs``, ``ranges`` (U_max, M_max), ``ranges_learned`` (bool),
            ``range_features`` (the ``(‖u‖₂, M)`` of the first pass, or None when the ranges
            were already known), ``mean_reward`` (per run), ``decisions`` (total),
            ``visited_states`` (fraction of states with at least one visit). Also stored as
            :attr:`training_log`.
        """
        from deepc_casadi import simulate

        if mode not in ("episodes", "grid"):
            raise ValueError(f"mode must be 'episodes' or 'grid', got {mode!r}")
        if mode == "episodes":
            if samples_per_action is not None:
                raise ValueError("samples_per_action is for mode='grid'; use steps= here")
            episodes = check_integer(20 if episodes is None else episodes, "episodes", 1)
            run_steps = check_integer(2200 if steps is None else steps, "steps", 1)
        else:
            if steps is not None:
                raise ValueError("steps is for mode='episodes'; use samples_per_action= here")
            episodes = check_integer(1 if episodes is None else episodes, "episodes", 1)
            run_steps = check_integer(
                1000 if samples_per_action is None else samples_per_action, "samples_per_action", 1
            )
        percentile = float(percentile)
        if not 0 < percentile <= 100:
            raise ValueError(f"percentile must lie in (0, 100], got {percentile!r}")
        if mode == "grid":
            runs = self.collect_grid(
                plant,
                controller,
                samples_per_action=run_steps,
                episodes=episodes,
                reference=reference,
                noise=noise,
                x0=x0,
                seed=seed,
                control_start=control_start,
                progress=progress,
            )
            return self.learn_grid(runs, percentile)

        # behaviour per run: None = the live ε-greedy tuner, -1 = uniform random
        plan: list[int | None] = [None] * episodes
        learn_ranges = self.ranges is None
        n_first = 1 if learn_ranges else 0
        if learn_ranges:
            plan[0] = -1

        root = np.random.SeedSequence(seed)
        saved = (self.explore, self.learn)
        pending: list[list] = []
        range_features = None
        mean_reward: list[float] = []
        decisions = 0
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(plan), desc=f"SARSA training ({mode})", unit="run")
        try:
            self.explore, self.learn = True, True
            for k, (behaviour, child) in enumerate(zip(plan, root.spawn(len(plan)), strict=True)):
                s_tuner, s_noise, s_x0 = child.spawn(3)
                start = x0(np.random.default_rng(s_x0)) if callable(x0) else x0
                self._run_seed = s_tuner
                collecting = behaviour is not None
                if collecting:
                    self._collect = []
                    self._behaviour = None if behaviour < 0 else behaviour
                simulate(
                    plant,
                    controller,
                    self,
                    steps=run_steps,
                    reference=reference,
                    noise=noise,
                    x0=start,
                    seed=np.random.default_rng(s_noise),
                    control_start=control_start,
                )
                if collecting:
                    records, self._collect, self._behaviour = self._collect, None, None
                    rewards = [self.reward(nu, m) for nu, m, _ in records]
                    if self.ranges is None:
                        pending.append(records)
                    else:
                        self._replay(records)
                else:
                    rewards = list(self._rewards)
                decisions += len(rewards)
                mean_reward.append(float(np.mean(rewards)) if rewards else float("nan"))
                if learn_ranges and k == n_first - 1:
                    range_features = self._learn_ranges(pending, percentile)
                    for records in pending:
                        self._replay(records)
                    pending = []
                if bar is not None:
                    bar.update()
                    bar.set_postfix(mean_reward=f"{mean_reward[-1]:.3g}")
        finally:
            if bar is not None:
                bar.close()
            self.explore, self.learn = saved
            self._run_seed, self._collect, self._behaviour = None, None, None
            self.reset()
        states_seen = np.count_nonzero(self.visits.sum(axis=2))
        self.training_log = {
            "mode": mode,
            "runs": len(plan),
            "ranges": self.ranges,
            "ranges_learned": learn_ranges,
            "range_features": range_features,
            "mean_reward": np.asarray(mean_reward),
            "decisions": decisions,
            "visited_states": float(states_seen / (self.bins[0] * self.bins[1])),
        }
        return self.training_log

    def collect_grid(
        self,
        plant,
        controller: DeePC,
        *,
        samples_per_action: int | None = None,
        episodes: int | None = None,
        reference: Any = 0.0,
        noise: Any = None,
        x0: ArrayLike | Callable[[np.random.Generator], ArrayLike] | None = None,
        seed: int | None = None,
        control_start: int = 0,
        progress: bool = False,
    ) -> list[np.ndarray]:
        """The simulations of a grid-mode :meth:`train`, without touching the table.

        One closed-loop run per action (``episodes`` sweeps), λ_g held at the action, with
        the noise and initial state streams :meth:`train` draws from ``seed``. What the runs
        record depends on the plant, controller, noise, :attr:`window`, :attr:`decide_every`
        and :attr:`actions` only, not on the reward, the learning rates, the bins or the
        initial Q value: :meth:`learn_grid` turns them into the table of any such choice,
        the same as :meth:`train` with ``mode="grid"``.

        Parameters
        ----------
        plant, controller, reference, noise, x0, seed, control_start
            As in :meth:`train`.
        samples_per_action : int, optional
            Samples per run (default 1000).
        episodes : int, optional
            Sweeps over the grid (default 1).
        progress : bool
            Show a tqdm progress bar over the runs.

        Returns
        -------
        list of ndarray
            Per run, shape (decisions, 3): ``‖u‖₂``, ``M`` and the action index of every
            decision, in the order :meth:`train` makes them.
        """
        from deepc_casadi import simulate

        episodes = check_integer(1 if episodes is None else episodes, "episodes", 1)
        run_steps = check_integer(
            1000 if samples_per_action is None else samples_per_action, "samples_per_action", 1
        )
        plan = list(range(self.actions.size)) * episodes
        root = np.random.SeedSequence(seed)
        runs = []
        saved = (self.explore, self.learn)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(plan), desc="SARSA training (grid)", unit="run")
        try:
            self.explore, self.learn = True, True
            for behaviour, child in zip(plan, root.spawn(len(plan)), strict=True):
                s_tuner, s_noise, s_x0 = child.spawn(3)
                start = x0(np.random.default_rng(s_x0)) if callable(x0) else x0
                self._run_seed = s_tuner
                self._collect, self._behaviour = [], behaviour
                simulate(
                    plant,
                    controller,
                    self,
                    steps=run_steps,
                    reference=reference,
                    noise=noise,
                    x0=start,
                    seed=np.random.default_rng(s_noise),
                    control_start=control_start,
                )
                runs.append(np.asarray(self._collect, dtype=float).reshape(-1, 3))
                self._collect, self._behaviour = None, None
                if bar is not None:
                    bar.update()
        finally:
            if bar is not None:
                bar.close()
            self.explore, self.learn = saved
            self._run_seed, self._collect, self._behaviour = None, None, None
            self.reset()
        return runs

    def learn_grid(self, runs: list, percentile: float = 99.0) -> dict:
        """The table from the runs of :meth:`collect_grid` (the learning half of ``train``).

        Bin ranges that are not known yet are learned from the first sweep (the first
        ``len(actions)`` runs), as :meth:`train` does; then every run is replayed through
        the update in its order.

        Parameters
        ----------
        runs : list of array_like, shape (decisions, 3)
            :meth:`collect_grid`'s records.
        percentile : float
            Percentile in (0, 100] that sets the bin ranges (default 99).

        Returns
        -------
        dict
            The :meth:`train` log (``mode="grid"``); also :attr:`training_log`.
        """
        percentile = float(percentile)
        if not 0 < percentile <= 100:
            raise ValueError(f"percentile must lie in (0, 100], got {percentile!r}")
        records = [[(float(nu), float(m), int(a)) for nu, m, a in np.asarray(r)] for r in runs]
        learn_ranges = self.ranges is None
        range_features = None
        if learn_ranges:
            range_features = self._learn_ranges(records[: self.actions.size], percentile)
        saved = self.learn
        try:
            for rec in records:
                self._replay(rec)
        finally:
            self.learn = saved
            self.reset()
        rewards = [[self.reward(nu, m) for nu, m, _ in rec] for rec in records]
        self.training_log = {
            "mode": "grid",
            "runs": len(records),
            "ranges": self.ranges,
            "ranges_learned": learn_ranges,
            "range_features": range_features,
            "mean_reward": np.asarray([np.mean(r) if r else np.nan for r in rewards], float),
            "decisions": sum(len(r) for r in rewards),
            "visited_states": float(
                np.count_nonzero(self.visits.sum(axis=2)) / (self.bins[0] * self.bins[1])
            ),
        }
        return self.training_log

    def _learn_ranges(self, runs: list[list], percentile: float) -> np.ndarray:
        feats = np.array([(nu, m) for rec in runs for nu, m, _ in rec], dtype=float).reshape(-1, 2)
        highs = []
        for col in feats.T:
            col = col[np.isfinite(col)]
            hi = float(np.percentile(col, percentile)) if col.size else 0.0
            if not hi > 0:
                hi = float(col.max()) if col.size else 0.0
            highs.append(hi if hi > 0 else 1.0)
        self._set_ranges(*highs)
        return feats

    def _replay(self, records: list) -> None:
        # the recorded actions are what was applied, so a' is the next recorded action (SARSA)
        learn, self.learn = self.learn, True
        try:
            self._prev = None
            for norm_u, rmse, a in records:
                self._decide(norm_u, rmse, a)
        finally:
            self.learn = learn

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> str:
        """Write the table and its metadata to a versioned ``.npz`` file, atomically.

        The file holds ``q``, ``visits``, ``u_edges``, ``m_edges``, ``actions``, the
        :attr:`hyperparameters` (as JSON), a format tag and the format version. It is written
        to a temporary file in the same folder and moved over ``path`` with ``os.replace``, so
        a reader never sees a half-written file and a failed write leaves ``path`` untouched.

        Parameters
        ----------
        path : str or PathLike
            Destination, used as given (``.npz`` is the conventional suffix).

        Returns
        -------
        str
            The path written.
        """
        if self.u_edges is None or self.m_edges is None:
            raise ValueError("nothing to save: the bin ranges are unknown (train first)")
        path = os.fspath(path)
        with atomic_open(path, "wb") as f:
            np.savez_compressed(
                f,
                format=np.array(_FORMAT),
                version=np.array(_VERSION),
                q=self.q,
                visits=self.visits,
                u_edges=self.u_edges,
                m_edges=self.m_edges,
                actions=self.actions,
                hyper=np.array(json.dumps(self.hyperparameters)),
            )
        return path

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        *,
        reward: Callable[[float, float], float] | None = None,
        seed: int | None = None,
    ) -> SarsaTuner:
        """Read a table written by :meth:`save`, checking it first.

        Parameters
        ----------
        path : str or PathLike
        reward : callable, optional
            The reward function, if the table was trained with a custom one (callables are not
            stored; a warning is issued when the file names one and none is given).
        seed : int, optional
            Replace the stored seed.

        Returns
        -------
        SarsaTuner

        Raises
        ------
        ValueError
            When the file is truncated or corrupt, is not a SARSA table, has another format
            version, or its arrays do not fit together (shapes, edges, actions).
        """
        path = os.fspath(path)
        data, missing = _read_table_file(path)
        if missing:
            raise ValueError(f"{path!r} is not a SarsaTuner table: missing {', '.join(missing)}")

        if data["format"].shape != () or str(data["format"]) != _FORMAT:
            raise ValueError(f"{path!r} is not a SarsaTuner table (format tag {data['format']!r})")
        try:
            version = int(data["version"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path!r}: unreadable format version {data['version']!r}") from err
        if version != _VERSION:
            raise ValueError(
                f"{path!r} has format version {version}; this library reads version {_VERSION}"
            )
        try:
            hyper = json.loads(str(data["hyper"]))
        except json.JSONDecodeError as err:
            raise ValueError(f"{path!r}: the hyperparameters are not valid JSON ({err})") from err
        if not isinstance(hyper, dict):
            kind = {type(None): "null", list: "array", str: "string", bool: "boolean"}.get(
                type(hyper), "number"
            )
            raise ValueError(
                f"{path!r}: the hyperparameters are a JSON {kind}, not an object of named values"
            )
        missing = [k for k in _HYPER_KEYS if k not in hyper]
        if missing:
            raise ValueError(f"{path!r}: hyperparameters lack {', '.join(missing)}")
        _check_hyper(path, hyper)

        q, visits = data["q"], data["visits"]
        u_edges, m_edges, actions = data["u_edges"], data["m_edges"], data["actions"]
        for name, arr in (("u_edges", u_edges), ("m_edges", m_edges), ("actions", actions)):
            if arr.ndim != 1 or arr.dtype.kind != "f":
                raise ValueError(f"{path!r}: {name} must be a 1-D float array, got {arr.shape}")
        expected = (u_edges.size - 1, m_edges.size - 1, actions.size)
        for name, arr in (("q", q), ("visits", visits)):
            if arr.shape != expected:
                raise ValueError(
                    f"{path!r}: {name} has shape {arr.shape} but the edges and the action grid "
                    f"give {expected}"
                )
        if q.dtype.kind != "f" or not np.all(np.isfinite(q)):
            raise ValueError(f"{path!r}: q must hold finite floats")
        if visits.dtype.kind not in "iu" or (visits.size and visits.min() < 0):
            raise ValueError(f"{path!r}: visits must hold non-negative integers")
        if visits.size and int(visits.max()) > np.iinfo(np.int64).max:
            # a uint64 count beyond int64 would turn negative in the int64 table
            raise ValueError(
                f"{path!r}: a visit count ({int(visits.max())}) exceeds {np.iinfo(np.int64).max}"
            )
        for name, e in (("u_edges", u_edges), ("m_edges", m_edges)):
            if e.size < 2 or not np.all(np.isfinite(e)) or not np.all(np.diff(e) > 0):
                raise ValueError(f"{path!r}: {name} must be finite and strictly increasing")

        name = hyper.pop("reward")
        if name != "default" and reward is None:
            warnings.warn(
                f"{path!r} was trained with the reward {name!r}, which is not stored; "
                "the default -|a‖u‖ - bM| is used (pass reward= to load)",
                stacklevel=2,
            )
        if seed is not None:
            hyper["seed"] = seed
        try:
            tuner = cls(**hyper, reward=reward, actions=actions, bins=expected[:2])
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path!r}: invalid hyperparameters ({err})") from err
        tuner.q = q.astype(float, copy=False)
        tuner.visits = visits.astype(np.int64, copy=False)
        tuner.u_edges, tuner.m_edges = u_edges, m_edges
        return tuner


#: limits of a table file: cells of q (and of visits), and bytes of the JSON hyperparameters
MAX_CELLS = 20_000_000
_MAX_TEXT = 1 << 20
_MAX_WINDOW = 10**7
# deflate cannot compress more than ~1032:1: a member claiming more is not what it says
_MAX_RATIO = 1100


def _member_limit(name: str) -> int:
    """The largest uncompressed size (bytes) a member may have, header included."""
    if name in ("q", "visits"):
        return 8 * MAX_CELLS + 4096
    if name == "hyper":
        return 4 * _MAX_TEXT + 4096
    if name in ("u_edges", "m_edges", "actions"):
        return 8 * (MAX_CELLS + 1) + 4096
    return 4096 + 4 * 64  # the format tag and the version: scalars


def _read_table_file(path: str) -> tuple[dict, list[str]]:
    """The arrays of a table file, each checked (size, header, dtype) before it is read.

    Nothing is decompressed before the zip directory's sizes and each member's ``.npy``
    header pass the limits, and a member is read with a byte limit (a lying directory
    cannot make it inflate more); pickled objects are refused.
    """
    try:
        if not zipfile.is_zipfile(path):
            with open(path, "rb") as f:
                try:
                    shape = _npy_header(f)[0]
                except ValueError:
                    shape = None
            if shape is not None:
                # a bare .npy array (np.save of one array), not the archive save() writes
                raise ValueError(
                    f"{path!r} is not a SarsaTuner table: a single array (shape {shape}), "
                    "not the .npz archive SarsaTuner.save writes"
                )
            raise zipfile.BadZipFile("not a zip archive")
        data: dict[str, np.ndarray] = {}
        with zipfile.ZipFile(path) as zf:
            infos = {i.filename.removesuffix(".npy"): i for i in zf.infolist()}
            missing = [k for k in _ARRAYS if k not in infos]
            for k in _ARRAYS:
                info = infos.get(k)
                if info is None:
                    continue
                limit = _member_limit(k)
                if info.file_size > limit:
                    raise ValueError(
                        f"{path!r}: member {k!r} claims {info.file_size} bytes, more than a "
                        f"table of at most {MAX_CELLS} cells needs ({limit})"
                    )
                if info.file_size > _MAX_RATIO * max(info.compress_size, 1) + 4096:
                    raise ValueError(
                        f"{path!r}: member {k!r} claims {info.file_size} bytes from "
                        f"{info.compress_size} compressed (a zip bomb?)"
                    )
                with zf.open(info) as f:
                    data[k] = _read_npy_limited(f, limit, path, k)
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as err:
        # a cut-off zip loses its central directory (BadZipFile); a damaged member fails
        # its CRC or decompression
        if isinstance(err, FileNotFoundError):
            raise
        raise ValueError(f"cannot read {path!r}: the file is truncated or corrupt ({err})") from err
    return data, missing


def _npy_header(f) -> tuple:
    """``(shape, fortran_order, dtype)`` of the ``.npy`` stream ``f`` (its data not read)."""
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(f)
    if version == (2, 0):
        return np.lib.format.read_array_header_2_0(f)
    raise ValueError(f".npy format version {version} is not read here")


def _read_npy_limited(f, limit: int, path: str, name: str) -> np.ndarray:
    """One ``.npy`` member: header first (dtype, shape, size within ``limit``), then exactly
    the data bytes it announces."""
    try:
        shape, fortran, dtype = _npy_header(f)
    except ValueError as err:
        raise ValueError(f"{path!r}: member {name!r} is not a .npy array ({err})") from err
    if dtype.hasobject or dtype.kind not in "fiuU":
        raise ValueError(f"{path!r}: member {name!r} has dtype {dtype}, not numbers or text")
    count = math.prod(shape)
    nbytes = count * dtype.itemsize
    if nbytes > limit:
        raise ValueError(
            f"{path!r}: member {name!r} has shape {shape} ({nbytes} bytes), more than a table "
            f"of at most {MAX_CELLS} cells"
        )
    raw = f.read(nbytes + 1)
    if len(raw) != nbytes:
        raise ValueError(
            f"{path!r}: member {name!r} holds {len(raw)} data bytes where its header "
            f"announces {nbytes} (truncated or corrupt)"
        )
    arr = np.frombuffer(raw, dtype=dtype, count=count)
    return arr.reshape(shape, order="F" if fortran else "C").copy()


def _check_hyper(path: str, hyper: dict) -> None:
    """Types and ranges of the stored hyperparameters (JSON gives strings, floats, bools)."""

    def bad(key, want):
        return ValueError(f"{path!r}: hyperparameter {key} must be {want}, got {hyper[key]!r}")

    for key in ("window", "decide_every"):
        v = hyper[key]
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= _MAX_WINDOW:
            raise bad(key, f"an integer in [1, {_MAX_WINDOW}]")
    for key in ("epsilon", "alpha", "gamma", "a", "b", "q_init"):
        if key not in hyper:
            continue  # q_init: absent from older files
        v = hyper[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise bad(key, "a finite number")
    v = hyper.get("min_visits", 0)
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise bad("min_visits", "an integer >= 0")
    for key in ("explore", "learn"):
        if not isinstance(hyper[key], bool):
            raise bad(key, "true or false")
    seed = hyper["seed"]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise bad("seed", "null or an integer >= 0")
    if not isinstance(hyper["reward"], str):
        raise bad("reward", "a name (string)")


def _reward_name(fn: Callable | None) -> str:
    if fn is None:
        return "default"
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"
