"""A one-state task that only ever ends by a time limit: the test of truncation handling.

Observation Space:
    ``Box(0.0, 1.0, (1,))``: the single state, always ``[1.0]``.

Action Space:
    ``Discrete(2)``: both actions do the same.

Rewards:
    +1 on every step.

Episode End:
    Never ``terminated``. Registered as ``rlcourse/ConstantReward-v0`` with a time limit
    of 10 steps, so every episode is ``truncated`` after 10 steps.

The MDP itself never ends, so q(s, a) = sum_k gamma^k = 1 / (1 - gamma) for both actions
(10 for gamma = 0.9). A learner that treats the time limit as termination sees the
target r = 1 (no bootstrap) on one transition in ten and r + gamma q on the others; with
the squared loss it settles where q = 0.9 (1 + 0.9 q) + 0.1, i.e. q = 1 / 0.19 = 5.3 for
gamma = 0.9: a value that depends on a clock the state does not show.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

ENV_ID = "rlcourse/ConstantReward-v0"
DONE_BUG_ENV_ID = "rlcourse/ConstantRewardDoneBug-v0"


class ConstantRewardEnv(gym.Env):
    """One state, two actions, reward 1, no terminal state (see the module docstring)."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return np.ones(1, dtype=np.float32), {}

    def step(self, action: int):
        return np.ones(1, dtype=np.float32), 1.0, False, False, {}


class TruncationAsTermination(gym.Wrapper):
    """Reports every truncation as a termination too: the pre-1.0 ``done`` flag's bug.

    Kept only to show what the bug does to a learner (lecture 03); never use it.
    """

    def step(self, action: int):
        obs, r, terminated, truncated, info = self.env.step(action)
        return obs, r, terminated or truncated, truncated, info


def _make_done_bug_env() -> gym.Env:
    return TruncationAsTermination(gym.wrappers.TimeLimit(ConstantRewardEnv(), max_episode_steps=10))


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=ConstantRewardEnv, max_episode_steps=10)
if DONE_BUG_ENV_ID not in gym.registry:
    gym.register(DONE_BUG_ENV_ID, entry_point=_make_done_bug_env)
