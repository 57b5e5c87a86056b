"""Episodic semi-gradient Sarsa with tile coding (Sutton & Barto 2018, section 10.1).

q(s, a, w) = w^T x(s, a), where x(s, a) is a binary tile-coded feature vector of the
state, with a separate block of weights per action. With ``n_tilings`` tilings exactly
``n_tilings`` features are active, so q(s, a, w) is the sum of ``n_tilings`` weights and
grad_w q(s, a, w) = x(s, a) is 1 on those weights and 0 elsewhere.

The update (S&B eq. 10.2), for the transition S, A, R, S', A':

    delta = R + gamma * q(S', A', w) - q(S, A, w)       (q(terminal, ., w) = 0)
    w <- w + alpha * delta * grad_w q(S, A, w)

Exploration comes from optimism (S&B section 10.1): every reward on Mountain Car is -1,
so q = 0 at the start over-estimates every action, and a greedy agent (epsilon = 0)
keeps trying actions that it has not yet found to be bad.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from rlcourse.blocks.exploration import epsilon_greedy
from rlcourse.blocks.features import TileCoder


@dataclass(frozen=True)
class SarsaConfig:
    """Hyperparameters of tile-coded semi-gradient Sarsa."""

    alpha: float = 0.5 / 8
    """Step size alpha on each active weight. S&B quote it per tiling: alpha = a / n_tilings
    with a in 0.1..0.5 (0.5 / 8 is the fastest of Fig. 10.2); a > 1 overshoots the target."""

    gamma: float = 1.0
    """Discount factor gamma; Mountain Car is episodic and undiscounted (1.0)."""

    eps: float = 0.0
    """Probability epsilon of a uniformly random action (epsilon-greedy); 0 to 0.1. With
    q initialised to 0, which is optimistic here, 0 explores enough (S&B section 10.1)."""

    n_tilings: int = 8
    """Number of tilings of the tile coder (8 in S&B; a power of 2, 4 to 32)."""

    tiles_per_dim: int = 8
    """Tiles per state dimension in each tiling (8 in S&B: an 8 x 8 grid; 4 to 16)."""

    max_episode_steps: int = 10_000
    """Time limit T_max of an episode (truncation, not termination). Gymnasium's default
    for MountainCar-v0 is 200, which an agent that has not learned yet almost never beats,
    so every early episode would be cut off after 200 steps and the learning curve could
    not show S&B's first episodes of ~1000+ steps. 10_000 is long enough to reach the goal
    even at the start."""


def make_env(config: SarsaConfig, render_mode: str | None = None) -> gym.Env:
    """MountainCar-v0 with the time limit of ``config`` (see ``max_episode_steps``)."""
    return gym.make("MountainCar-v0", max_episode_steps=config.max_episode_steps, render_mode=render_mode)


def make_tile_coder(env: gym.Env, config: SarsaConfig) -> TileCoder:
    """A tile coder over the env's observation box (position, velocity)."""
    space = env.observation_space
    return TileCoder(
        low=tuple(float(v) for v in space.low),
        high=tuple(float(v) for v in space.high),
        n_tilings=config.n_tilings,
        tiles_per_dim=config.tiles_per_dim,
    )


def q_values(w: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """q(s, a, w) for every action a: the sum of the active tiles' weights.

    Args:
        w: weights, shape ``(n_actions, n_features)``: one block per action.
        idx: the active tiles of s, shape ``(n_tilings,)`` (shared by all actions).

    Returns:
        Shape ``(n_actions,)``.
    """
    return w[:, idx].sum(axis=1)


def semi_gradient_sarsa_update(
    w: np.ndarray,
    idx: np.ndarray,
    a: int,
    r: float,
    idx_next: np.ndarray,
    a_next: int,
    gamma: float,
    alpha: float,
    terminated: bool,
) -> np.ndarray:
    """One episodic semi-gradient Sarsa step (S&B eq. 10.2) with binary tile features.

    Args:
        w: weights, shape ``(n_actions, n_features)``.
        idx: active tiles of S, shape ``(n_tilings,)``.
        a: action A taken in S.
        r: reward R.
        idx_next: active tiles of S' (ignored when ``terminated``).
        a_next: action A' chosen in S' (ignored when ``terminated``).
        gamma: discount factor.
        alpha: step size on each active weight.
        terminated: whether S' is terminal. A truncated S' is not terminal: pass False and
            bootstrap from q(S', A'), since the task itself goes on past a time limit.

    Returns:
        The new weights (a new array; ``w`` is not modified).

    >>> w = np.zeros((2, 4)); w[1, [0, 2]] = 1.0
    >>> semi_gradient_sarsa_update(w, np.array([0, 2]), 1, -1.0, np.array([1, 3]), 0,
    ...                            gamma=1.0, alpha=0.25, terminated=False)[1]
    array([0.25, 0.  , 0.25, 0.  ])
    """
    q_next = 0.0 if terminated else w[a_next, idx_next].sum()
    delta = r + gamma * q_next - w[a, idx].sum()
    w_new = w.copy()
    # The tiles of one state lie in different tilings, so the indices are distinct and
    # the fancy-indexed += touches each active weight once: grad q = x(S, A).
    w_new[a, idx] += alpha * delta
    return w_new


def train(
    config: SarsaConfig, n_episodes: int, seed: int, env: gym.Env | None = None
) -> tuple[np.ndarray, np.ndarray, TileCoder]:
    """Learn Mountain Car with tile-coded semi-gradient Sarsa.

    Args:
        config: hyperparameters.
        n_episodes: number of episodes.
        seed: seeds the env (first reset, start states) and the action choices.
        env: the env to use; by default :func:`make_env` ``(config)``.

    Returns:
        ``(steps, w, coder)``: steps per episode, shape ``(n_episodes,)``, the learned
        weights, shape ``(n_actions, coder.n_features)``, and the tile coder.
    """
    env = make_env(config) if env is None else env
    coder = make_tile_coder(env, config)
    n_actions = int(env.action_space.n)
    w = np.zeros((n_actions, coder.n_features))  # q = 0: optimistic, as all rewards are -1
    rng = np.random.default_rng(seed)
    steps = np.zeros(n_episodes, dtype=np.int64)
    obs, _ = env.reset(seed=seed)
    for episode in range(n_episodes):
        if episode > 0:
            obs, _ = env.reset()
        idx = coder.indices(obs)  # computed once per state, shared by all actions
        a = epsilon_greedy(q_values(w, idx), config.eps, rng)
        while True:
            obs, r, terminated, truncated, _ = env.step(a)
            steps[episode] += 1
            idx_next = coder.indices(obs)
            a_next = epsilon_greedy(q_values(w, idx_next), config.eps, rng)
            w = semi_gradient_sarsa_update(
                w, idx, a, float(r), idx_next, a_next, config.gamma, config.alpha, terminated
            )
            # Stop on either flag, but only termination cut the bootstrap above.
            if terminated or truncated:
                break
            idx, a = idx_next, a_next
    return steps, w, coder


def greedy_policy(w: np.ndarray, coder: TileCoder) -> Callable[[np.ndarray], int]:
    """The greedy policy obs -> argmax_a q(obs, a, w) (ties to the lowest action)."""

    def policy(obs: np.ndarray) -> int:
        return int(np.argmax(q_values(w, coder.indices(obs))))

    return policy
