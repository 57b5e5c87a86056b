"""Evaluate a fixed policy: the returns of a number of episodes."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np


def evaluate_policy(env: gym.Env, policy: Callable[[Any], Any], n_episodes: int, seed: int) -> np.ndarray:
    """Run ``policy`` for ``n_episodes`` episodes and return their undiscounted returns.

    The policy is not changed and should be the one to report (usually greedy). An
    episode ends on ``terminated`` or ``truncated``, whichever comes first: evaluation
    measures what the agent achieves within the env's time limit.

    Args:
        env: the environment (its time limit, if any, applies).
        policy: a function obs -> action.
        n_episodes: number of episodes, >= 1.
        seed: seeds the first reset; later resets continue the env's generator, so the
            episodes differ from each other but the whole evaluation is reproducible.

    Returns:
        The returns, shape ``(n_episodes,)``.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1; got {n_episodes}")
    returns = np.zeros(n_episodes)
    for i in range(n_episodes):
        obs, _ = env.reset(seed=seed if i == 0 else None)
        while True:
            obs, r, terminated, truncated, _ = env.step(policy(obs))
            returns[i] += float(r)
            if terminated or truncated:
                break
    return returns
