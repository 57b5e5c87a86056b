"""The experiments of lecture 03 around :func:`rlcourse.algos.dqn.train_dqn`.

- :func:`train_until_solved`: train, evaluate the greedy policy every few thousand steps
  with the course's evaluation harness (the benchmark's too), and stop once solved: the
  threshold met at two consecutive evaluations. Evaluation time is kept out of the
  training time.
- :func:`overestimation`: the Q-network's estimate max_a Q(s_t, a) along greedy
  trajectories against the discounted return that actually followed s_t.
- :func:`run_variants`: several configs on several seeds (the ablation).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

from rlcourse.algos.dqn import Agent, DQNConfig, TargetFn, TrainResult, td_target, train_dqn
from rlcourse.blocks.evaluation import EvaluationHarness, eval_mode
from rlcourse.blocks.progress import progress
from rlcourse.blocks.returns import reward_to_go


@dataclass
class SolveRun:
    """One training run with periodic greedy evaluations.

    Attributes:
        result: what :func:`train_dqn` returned.
        eval_steps: env steps at each evaluation.
        eval_returns: the greedy mean return at each evaluation.
        eval_train_s: training wall seconds (evaluations excluded) at each evaluation.
        solved_step: env steps at the evaluation that completed the solve, the second of
            two in a row that met the threshold (None: never).
        solved_s: training wall seconds up to then (None: never).
    """

    result: TrainResult
    eval_steps: np.ndarray
    eval_returns: np.ndarray
    eval_train_s: np.ndarray
    solved_step: int | None
    solved_s: float | None

    @property
    def solved(self) -> bool:
        return self.solved_step is not None


def train_until_solved(
    env_id: str,
    config: DQNConfig,
    seed: int,
    threshold: float,
    every: int = 2_000,
    n_episodes: int = 20,
    stop: bool = True,
    target_fn: TargetFn = td_target,
) -> SolveRun:
    """Train; every ``every`` steps evaluate the greedy policy on ``n_episodes`` episodes.

    Solved means a greedy mean return of at least ``threshold`` (CartPole-v1: 475 over 20
    episodes) at two consecutive evaluations (see
    :class:`rlcourse.blocks.evaluation.EvaluationHarness`). With ``stop`` training ends
    there; otherwise it runs the full ``config.total_steps``. ``target_fn`` is passed on
    to :func:`train_dqn`.
    """
    harness = EvaluationHarness(env_id, threshold, n_episodes=n_episodes, stop=stop)
    result = train_dqn(
        env_id, config, seed, lambda t, agent: harness(t, agent.greedy_actions), every, target_fn=target_fn
    )
    return SolveRun(
        result,
        np.array(harness.steps),
        np.array(harness.returns),
        np.array(harness.train_s),
        harness.solved_step,
        harness.solved_s,
    )


def run_variants(
    variants: dict[str, DQNConfig],
    seeds: list[int],
    env_id: str = "CartPole-v1",
    threshold: float = 475.0,
    every: int = 2_000,
    n_episodes: int = 20,
    stop: bool = True,
) -> dict[str, list[SolveRun]]:
    """:func:`train_until_solved` for every variant and seed (with a progress bar)."""
    runs = [(name, seed) for name in variants for seed in seeds]
    out: dict[str, list[SolveRun]] = {name: [] for name in variants}
    for name, seed in progress(runs, desc=f"{len(runs)} runs"):
        out[name].append(train_until_solved(env_id, variants[name], seed, threshold, every, n_episodes, stop))
    return out


@torch.inference_mode()
def overestimation(
    agent: Agent, gamma: float, n_episodes: int = 20, seed: int = 0, horizon: int = 500
) -> tuple[float, float]:
    """Mean max_a Q(s_t, a) and mean discounted return-to-go G_t over greedy CartPole states.

    The greedy policy runs ``n_episodes`` episodes with the time limit raised to
    ``2 * horizon``, and only states with t < horizon are scored. So every G_t sums at least
    ``horizon`` rewards, and the part cut off by the time limit is below
    gamma^horizon / (1 - gamma) (0.66 for gamma = 0.99): G_t is the true discounted return
    of the greedy policy from s_t to within that.

    Returns:
        (mean estimate, mean measured return) over all scored states.
    """
    envs = gym.make_vec(
        "CartPole-v1",
        num_envs=n_episodes,
        vectorization_mode="vector_entry_point",
        max_episode_steps=2 * horizon,
    )
    obs, _ = envs.reset(seed=seed)
    q_max, rewards, alive = [], [], []
    running = np.ones(n_episodes, dtype=bool)
    with eval_mode(agent.q):
        for _ in range(2 * horizon):
            q = agent.q_values(torch.as_tensor(obs))
            q_max.append(q.max(dim=1).values.numpy())
            alive.append(running.copy())
            obs, r, terminated, truncated, _ = envs.step(q.argmax(dim=1).numpy())
            rewards.append(np.where(running, r, 0.0))
            running &= ~(terminated | truncated)
            if not running.any():
                break
    envs.close()
    q_max, rewards, alive = np.array(q_max), np.array(rewards), np.array(alive)  # (T, n)
    # Rewards after an episode's end are already 0, so no reset is needed inside the sum.
    g = reward_to_go(rewards, np.zeros(rewards.shape, dtype=bool), gamma)
    scored = alive.copy()
    scored[horizon:] = False
    return float(q_max[scored].mean()), float(g[scored].mean())
