"""Evaluate a greedy policy on many episodes at once, one batched policy call per step.

:func:`rlcourse.blocks.evaluation.evaluate_policy` runs episodes one after another and
calls the policy once per observation. Here the ``n_episodes`` episodes run side by side
in a Gymnasium vector env, so a network evaluates all of them in one forward pass per
step: for CartPole's 20 x 500 steps that is 500 forward passes instead of 10,000. The
result is the same criterion (the undiscounted return of each episode, up to the env's
time limit); only the episodes' random starts differ.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np


def evaluate_batched(
    env_id: str, policy: Callable[[np.ndarray], np.ndarray], n_episodes: int, seed: int
) -> np.ndarray:
    """Run the first episode of each of ``n_episodes`` parallel envs; return the returns.

    Args:
        env_id: a registered Gymnasium id (envs with a native vector version, like
            CartPole, use it; others run in a ``SyncVectorEnv``).
        policy: a batch of observations ``(n, ...)`` -> actions ``(n,)``.
        n_episodes: the number of episodes (= parallel envs), >= 1.
        seed: seeds the resets (env i gets seed + i).

    Returns:
        The undiscounted returns, shape ``(n_episodes,)``.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1; got {n_episodes}")
    spec = gym.spec(env_id)
    mode = "vector_entry_point" if spec.vector_entry_point is not None else "sync"
    envs = gym.make_vec(env_id, num_envs=n_episodes, vectorization_mode=mode)
    obs, _ = envs.reset(seed=seed)
    returns = np.zeros(n_episodes)
    running = np.ones(n_episodes, dtype=bool)  # still in its first episode
    while running.any():
        obs, r, terminated, truncated, _ = envs.step(np.asarray(policy(obs)))
        returns += np.where(running, r, 0.0)
        running &= ~(terminated | truncated)  # later episodes (after autoreset) do not count
    envs.close()
    return returns
