"""Lecture 01 control: tile-coded semi-gradient Sarsa (update by hand, truncation, learning)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeLimit

from rlcourse.algos import linear_sarsa as ls
from rlcourse.blocks.exploration import epsilon_greedy


def test_sarsa_update_by_hand():
    w = np.zeros((2, 4))
    w[1, [0, 2]] = 1.0  # q(S, A=1) = 2
    w[0, [1, 3]] = 0.5  # q(S', A'=0) = 1
    idx, idx_next = np.array([0, 2]), np.array([1, 3])
    # delta = -1 + 1 * 1 - 2 = -2; each active weight moves by alpha * delta = -0.5.
    new = ls.semi_gradient_sarsa_update(w, idx, 1, -1.0, idx_next, 0, 1.0, 0.25, False)
    np.testing.assert_allclose(new[1], [0.5, 0.0, 0.5, 0.0])
    np.testing.assert_allclose(new[0], w[0])
    assert w[1, 0] == 1.0  # the input is not modified
    # Terminated: no bootstrap, delta = -1 - 2 = -3.
    new = ls.semi_gradient_sarsa_update(w, idx, 1, -1.0, idx_next, 0, 1.0, 0.25, True)
    np.testing.assert_allclose(new[1], [0.25, 0.0, 0.25, 0.0])


def test_q_values_and_greedy_tie_breaking():
    w = np.arange(12.0).reshape(3, 4)
    np.testing.assert_allclose(ls.q_values(w, np.array([0, 3])), [3.0, 11.0, 19.0])
    rng = np.random.default_rng(0)
    picks = {epsilon_greedy(np.zeros(3), 0.0, rng) for _ in range(50)}
    assert picks == {0, 1, 2}  # ties are broken at random
    assert epsilon_greedy(np.array([0.0, 1.0, 0.0]), 0.0, rng) == 1
    assert ls.epsilon_greedy is epsilon_greedy  # Sarsa acts with the course's one epsilon-greedy


class _Forever(gym.Env):
    """One state, three actions, reward -1 per step, never terminates."""

    observation_space = gym.spaces.Box(0.0, 1.0, shape=(2,))
    action_space = gym.spaces.Discrete(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.full(2, 0.5, dtype=np.float32), {}

    def step(self, action):
        return np.full(2, 0.5, dtype=np.float32), -1.0, False, False, {}


def test_time_limit_is_learned_as_an_infinite_horizon_task():
    # With gamma = 0.9 the value of "-1 forever" is -10. Treating the 5-step time limit as
    # termination would instead pull q towards the truncated return (at most -4.1).
    config = ls.SarsaConfig(gamma=0.9, alpha=0.5 / 8)
    _, w, coder = ls.train(config, n_episodes=300, seed=0, env=TimeLimit(_Forever(), 5))
    q = ls.q_values(w, coder.indices(np.array([0.5, 0.5])))
    assert q.max() == pytest.approx(-10.0, abs=0.3)


def test_sarsa_learns_mountain_car():
    # S&B Fig. 10.2 (alpha = 0.5/8): from over a thousand steps to a few hundred in 30
    # episodes.
    steps, _, _ = ls.train(ls.SarsaConfig(), n_episodes=30, seed=0)
    assert steps[0] > 1000
    assert steps[-10:].mean() < 300


def test_training_is_deterministic():
    a, _, _ = ls.train(ls.SarsaConfig(), n_episodes=2, seed=5)
    b, _, _ = ls.train(ls.SarsaConfig(), n_episodes=2, seed=5)
    np.testing.assert_array_equal(a, b)


def test_env_uses_the_longer_time_limit():
    env = ls.make_env(ls.SarsaConfig(max_episode_steps=10_000))
    assert env.spec.max_episode_steps == 10_000
