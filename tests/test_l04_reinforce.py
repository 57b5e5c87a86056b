"""Lecture 04: REINFORCE on CartPole-v1, a short "does it learn" run and the loop's plumbing."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers.vector import RecordEpisodeStatistics

from rlcourse.algos.policy_gradient import (
    ReinforceConfig,
    collect_episodes,
    greedy_return,
    reward_to_go,
    sample_categorical,
    train_reinforce,
)
from rlcourse.blocks.networks import mlp
from rlcourse.blocks.rollout import make_vector_env

BOTH_MODES = [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP]


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_reinforce_with_baseline_learns_cartpole_quickly():
    cfg = ReinforceConfig(n_batches=20)
    res = train_reinforce(cfg, seed=0, show_progress=False)
    per_batch = res.returns.reshape(cfg.n_batches, -1).mean(1)
    assert per_batch[0] < 40  # a random policy balances ~20 steps
    assert per_batch[-3:].mean() > 150
    assert greedy_return(res, n_episodes=5) > 200


def test_the_loop_uses_the_loss_it_is_given():
    calls = []

    def no_gradient(logp, ret, b=None):
        calls.append(b is not None)
        return 0.0 * logp.sum()

    cfg = ReinforceConfig(n_batches=8)
    res = train_reinforce(cfg, seed=0, loss_fn=no_gradient, show_progress=False)
    assert calls == [True] * 8  # called once per batch, with the baseline
    assert res.returns.mean() < 40  # and with no gradient the policy stays random


def test_same_seed_same_returns():
    cfg = ReinforceConfig(n_batches=3, episodes_per_batch=4)
    a = train_reinforce(cfg, seed=5, show_progress=False).returns
    b = train_reinforce(cfg, seed=5, show_progress=False).returns
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("mode", BOTH_MODES)
def test_collected_batch_holds_whole_episodes_with_their_reward_to_go(mode):
    torch.manual_seed(0)
    env = make_vector_env("CartPole-v1", 3, seed=0, autoreset_mode=mode)
    batch = collect_episodes(env, mlp([4, 8, 2]), None, 0.9, False, np.random.default_rng(0))
    lengths = batch.returns.astype(int)  # +1 per step: the return is the length
    assert len(set(lengths)) > 1  # the envs ended at different steps: the early ones kept stepping
    assert len(batch.obs) == len(batch.act) == lengths.sum() == len(batch.ret)
    # Episode-major: each episode's reward-to-go is that of `length` ones, its first
    # observation that of a fresh reset (CartPole's |s| <= 0.05).
    start = 0
    for length in lengths:
        done = np.zeros(length, bool)
        done[-1] = True
        ret = batch.ret[start : start + length].numpy()
        np.testing.assert_allclose(ret, reward_to_go(np.ones(length), done, 0.9), rtol=1e-6)
        assert batch.obs[start].abs().max() <= 0.05
        start += length


@pytest.mark.parametrize("mode", BOTH_MODES)
def test_bootstrapping_at_truncation_adds_gamma_v_to_the_last_reward(mode):
    # A 3-step time limit: every episode is truncated, so each last G_t is 1 + gamma v(S_T).
    env = make_vector_env("CartPole-v1", 2, seed=0, autoreset_mode=mode, max_episode_steps=3)
    batch = collect_episodes(env, mlp([4, 8, 2]), constant_v(10.0), 0.5, True, np.random.default_rng(0))
    # G_2 = 1 + 0.5 * 10 = 6, G_1 = 1 + 0.5 * 6 = 4, G_0 = 1 + 0.5 * 4 = 3.
    np.testing.assert_allclose(batch.ret.numpy(), [3.0, 4.0, 6.0] * 2)
    np.testing.assert_array_equal(batch.returns, [3.0, 3.0])  # the reported return is the env's


class FallsAtTheTimeLimit(gym.Env):
    """Terminates on its 3rd step, the step on which a 3-step time limit also truncates it."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(4, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(4, np.float32), 1.0, self.t == 3, False, {}


@pytest.mark.parametrize("mode", BOTH_MODES)
def test_no_bootstrapping_where_the_episode_also_terminated(mode):
    # Terminated and truncated at once: S_T is terminal, v(S_T) = 0, whatever v_phi says.
    fns = [lambda: gym.wrappers.TimeLimit(FallsAtTheTimeLimit(), max_episode_steps=3)] * 2
    env = RecordEpisodeStatistics(SyncVectorEnv(fns, autoreset_mode=mode))
    batch = collect_episodes(env, mlp([4, 8, 2]), constant_v(10.0), 0.5, True, np.random.default_rng(0))
    np.testing.assert_allclose(batch.ret.numpy(), [1.75, 1.5, 1.0] * 2)  # not [3, 4, 6]


def constant_v(value: float) -> torch.nn.Module:
    v_net = torch.nn.Sequential(torch.nn.Linear(4, 1))
    torch.nn.init.zeros_(v_net[0].weight)
    torch.nn.init.constant_(v_net[0].bias, value)
    return v_net


def test_sample_categorical_frequencies():
    logits = np.log(np.array([[0.2, 0.8]] * 20_000))
    a = sample_categorical(logits, np.random.default_rng(0))
    assert a.mean() == pytest.approx(0.8, abs=0.01)


def test_config_rejects_bootstrapping_without_a_value_function():
    with pytest.raises(ValueError, match="bootstrap"):
        ReinforceConfig(baseline=False, bootstrap_truncated=True)
