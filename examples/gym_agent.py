"""A small reinforcement-learning agent for λ_g, trained through the Gymnasium API and
compared with the paper's tuners in ``compare``'s table.

The agent is tabular Q-learning on :class:`deepc_casadi.gym.LambdaTuningEnv` (no RL library
needed): the state is the bin of the window's ‖u‖₂ and RMSE, the action one of five λ_g
values. Its registry entry ``ENTRY`` trains it during ``compare``'s training stage (budget:
episodes) and deploys the greedy policy through :class:`deepc_casadi.gym.GymPolicyTuner`.

Run from the repository root: ``python examples/gym_agent.py [--steps 400 --episodes 3]``;
or put it in the command line's comparison (from the examples folder)::

    deepc-casadi compare --quick --tuners fixed,hanke --tuner gym_agent:ENTRY
"""

from __future__ import annotations

import argparse

import numpy as np

from deepc_casadi.experiments import RunOptions, TunerEntry, compare
from deepc_casadi.gym import GymPolicyTuner, LambdaTuningEnv

GRID = [0.01, 0.03, 0.1, 0.3, 1.0]
U_EDGES = np.array([0.3, 1.0, 3.0, 10.0])  # ‖u‖₂ over the window
M_EDGES = np.array([0.003, 0.03, 0.3])  # RMSE of y - r over the window


def state(obs: np.ndarray) -> int:
    """The table row of an observation ``[‖u‖₂, M, last λ]``."""
    return int(
        np.searchsorted(U_EDGES, obs[0]) * (M_EDGES.size + 1) + np.searchsorted(M_EDGES, obs[1])
    )


N_STATES = (U_EDGES.size + 1) * (M_EDGES.size + 1)


def q_learning(env: LambdaTuningEnv, episodes: int, seed: int = 0) -> np.ndarray:
    """ε-greedy tabular Q-learning; one episode is one closed-loop run."""
    rng = np.random.default_rng(seed)
    Q = np.zeros((N_STATES, len(GRID)))
    alpha, gamma = 0.3, 0.9
    for ep in range(episodes):
        eps = max(0.05, 0.5 * (1 - ep / max(episodes, 1)))
        obs, _ = env.reset(seed=1000 + ep)
        s, done = state(obs), False
        while not done:
            a = int(rng.integers(len(GRID))) if rng.random() < eps else int(np.argmax(Q[s]))
            obs, reward, terminated, truncated, _ = env.step(a)
            s2 = state(obs)
            Q[s, a] += alpha * (reward + gamma * Q[s2].max() * (not terminated) - Q[s, a])
            s, done = s2, terminated or truncated
    return Q


def train(ctx) -> dict:
    """The registry trainer: ``ctx.budget`` episodes on the scenario, the table saved."""
    env = LambdaTuningEnv(ctx.scenario, action="grid", grid=GRID, controller=ctx.controller)
    Q = q_learning(env, ctx.budget, seed=ctx.seed)
    path = ctx.path + ".npy"
    np.save(path, Q)
    return {"path": path, "visited_states": int(np.count_nonzero(Q.any(axis=1)))}


def build(ctx) -> GymPolicyTuner:
    """The greedy policy of the saved table, as a tuner for one run."""
    Q = np.load(ctx.info["path"])
    return GymPolicyTuner(
        lambda obs: int(np.argmax(Q[state(obs)])),
        window=ctx.scenario.window,
        action="grid",
        grid=GRID,
        initial_lambda=ctx.scenario.baseline_lambda,
    )


ENTRY = TunerEntry(
    "qagent",
    "Q-learning agent (Gymnasium)",
    build,
    color="tab:purple",
    train=train,
    budgets={"quick": 3, "default": 10, "full": 40},
    budget_name="episodes",
)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--out", default="gym_agent_results")
    args = parser.parse_args()
    opts = RunOptions(out=args.out, size="quick", steps=args.steps, seeds=1)
    summary = compare(
        "gaussian", ("fixed", "hanke", ENTRY), opts, budgets={"qagent": args.episodes}
    )
    table = [ln for ln in summary.read_text().splitlines() if ln.startswith("|")]
    print("\n".join(table))
