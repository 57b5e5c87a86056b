"""Atari the way the DQN paper fed it to the network (Mnih et al. 2015, "Methods").

Gymnasium's own wrappers do the work:

- ``AtariPreprocessing``: up to 30 no-op actions at reset (random starts); the agent acts
  every 4th frame and repeats its action in between (frame skip 4); the observation is
  the pixel-wise max of the last two frames (some sprites are drawn only on every other
  frame, so a single frame can miss them); grayscale; resized to 84x84 (uint8);
- ``FrameStackObservation(4)``: the last 4 processed frames stacked, shape (4, 84, 84),
  so that velocities can be read from the observation.

The ALE env itself must not skip frames (``frameskip=1``): the wrapper does it, with the
max over the last two. ``repeat_action_probability=0.25`` (sticky actions, the v5
default) is kept: it makes the emulator stochastic (Machado et al. 2018).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation


def make_atari_env(env_id: str = "ALE/Pong-v5", n_stack: int = 4, **kwargs: Any) -> gym.Env:
    """An ALE env with the DQN preprocessing; observations are uint8 ``(n_stack, 84, 84)``.

    Args:
        env_id: an ALE id, e.g. ``"ALE/Pong-v5"`` or ``"ALE/Breakout-v5"``.
        n_stack: frames per observation (4 in the paper).
        kwargs: passed to ``gym.make`` (e.g. ``render_mode="rgb_array"``).
    """
    import ale_py  # the ROMs ship with ale-py; registering makes the "ALE/..." ids known

    gym.register_envs(ale_py)
    env = gym.make(env_id, frameskip=1, **kwargs)
    env = AtariPreprocessing(env, noop_max=30, frame_skip=4, screen_size=84, grayscale_obs=True)
    return FrameStackObservation(env, stack_size=n_stack)
