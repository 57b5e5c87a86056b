"""Shared building blocks used by lecture 01: seeding, progress, plotting, evaluation."""

import random

import gymnasium as gym
import matplotlib
import numpy as np
import pytest
import torch
from gymnasium.wrappers import TimeLimit

from rlcourse.blocks.evaluation import evaluate_policy
from rlcourse.blocks.features import TileCoder
from rlcourse.blocks.plotting import plot_curves, plot_tilings
from rlcourse.blocks.progress import progress
from rlcourse.blocks.seeding import seed_everything

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def test_seed_everything_seeds_every_generator():
    def draw():
        return random.random(), np.random.rand(), torch.rand(1).item()  # noqa: NPY002

    rng = seed_everything(7)
    first, g1 = draw(), rng.random()
    rng = seed_everything(7)
    assert draw() == first and rng.random() == g1
    seed_everything(8)
    assert draw() != first


def test_seed_everything_seeds_the_env():
    env = gym.make("CartPole-v1")
    seed_everything(3, env=env)
    obs1, a1 = env.reset()[0], [env.action_space.sample() for _ in range(5)]
    seed_everything(3, env=env)
    obs2, a2 = env.reset()[0], [env.action_space.sample() for _ in range(5)]
    np.testing.assert_array_equal(obs1, obs2)
    assert a1 == a2
    with pytest.raises(ValueError):
        seed_everything(-1)


def test_progress_can_be_switched_off(monkeypatch, capsys):
    monkeypatch.setenv("RLCOURSE_NO_PROGRESS", "1")
    assert list(progress(range(3), desc="x")) == [0, 1, 2]
    assert capsys.readouterr().err == ""
    monkeypatch.setenv("RLCOURSE_NO_PROGRESS", "0")
    assert list(progress(range(3), desc="x")) == [0, 1, 2]
    assert "x" in capsys.readouterr().err


def test_plot_curves_draws_mean_and_spread():
    fig, ax = plt.subplots()
    y = np.array([[1.0, 2.0, 3.0], [3.0, 4.0, 9.0]])
    plot_curves(ax, {"a": y}, spread="minmax")
    (line,) = ax.get_lines()
    np.testing.assert_allclose(line.get_ydata(), [2.0, 3.0, 6.0])
    np.testing.assert_allclose(line.get_xdata(), [1, 2, 3])
    band = ax.collections[0].get_paths()[0].vertices
    assert band[:, 1].min() == 1.0 and band[:, 1].max() == 9.0
    plot_curves(ax, {"b": y}, x=np.array([10, 20, 30]), spread="std")
    band = ax.collections[1].get_paths()[0].vertices
    assert band[:, 1].max() == pytest.approx(6.0 + 3.0)  # mean + std at the last x
    with pytest.raises(ValueError):
        plot_curves(ax, {"c": y[0]})
    with pytest.raises(ValueError):
        plot_curves(ax, {"c": y}, spread="iqr")
    plt.close(fig)


def test_plot_tilings_shades_one_tile_per_tiling():
    fig, ax = plt.subplots()
    plot_tilings(
        ax,
        TileCoder(low=(0.0, 0.0), high=(1.0, 1.0), n_tilings=4, tiles_per_dim=4),
        point=np.array([0.3, 0.6]),
    )
    assert len(ax.patches) == 4 + 1  # 4 active tiles and the box
    for patch in ax.patches[:4]:  # each active tile contains the point
        (x0, y0), (x1, y1) = patch.get_bbox().get_points()
        assert x0 <= 0.3 <= x1 and y0 <= 0.6 <= y1
    plt.close(fig)


class _Countdown(gym.Env):
    """Reward 1 per step; terminates after 3 steps if the action is 1, else never."""

    observation_space = gym.spaces.Discrete(10)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return 0, {}

    def step(self, action):
        self.t += 1
        return self.t, 1.0, bool(action == 1 and self.t >= 3), False, {}


def test_evaluate_policy_stops_on_terminated_or_truncated():
    env = TimeLimit(_Countdown(), max_episode_steps=5)
    np.testing.assert_array_equal(evaluate_policy(env, lambda obs: 1, 4, seed=0), [3, 3, 3, 3])
    np.testing.assert_array_equal(evaluate_policy(env, lambda obs: 0, 2, seed=0), [5, 5])
    with pytest.raises(ValueError):
        evaluate_policy(env, lambda obs: 0, 0, seed=0)
