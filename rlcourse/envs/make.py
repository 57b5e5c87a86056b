"""Build an env from its id: plain Gymnasium, or Atari with the DQN paper's preprocessing."""

from __future__ import annotations

from typing import Any

import gymnasium as gym


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """``gym.make(env_id, **kwargs)``; Atari ids (``"ALE/..."``) go through :func:`make_atari_env`.

    >>> make_env("CartPole-v1").spec.max_episode_steps
    500
    """
    if env_id.startswith("ALE/"):
        from rlcourse.envs.atari import make_atari_env  # ale-py is only loaded for Atari

        return make_atari_env(env_id, **kwargs)
    return gym.make(env_id, **kwargs)
