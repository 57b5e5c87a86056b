"""Lecture 04: REINFORCE on CartPole-v1, a short "does it learn" run and the loop's plumbing."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from rlcourse.algos.policy_gradient import (
    ReinforceConfig,
    collect_episodes,
    greedy_return,
    reward_to_go,
    sample_categorical,
    train_reinforce,
)
from rlcourse.blocks.networks import mlp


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


def test_collected_batch_holds_whole_episodes_with_their_reward_to_go():
    torch.manual_seed(0)
    env = gym.make_vec("CartPole-v1", num_envs=3, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    batch = collect_episodes(env, mlp([4, 8, 2]), None, 0.9, False, np.random.default_rng(0))
    lengths = batch.returns.astype(int)  # +1 per step: the return is the length
    assert len(batch.obs) == lengths.sum() == len(batch.ret)
    # Episode-major: the first episode's reward-to-go is that of `lengths[0]` ones.
    done = np.zeros(lengths[0], bool)
    done[-1] = True
    np.testing.assert_allclose(
        batch.ret[: lengths[0]].numpy(), reward_to_go(np.ones(lengths[0]), done, 0.9), rtol=1e-6
    )


def test_bootstrapping_at_truncation_adds_gamma_v_to_the_last_reward():
    # A 3-step time limit: every episode is truncated, so each last G_t is 1 + gamma v(S_T).
    env = gym.make_vec(
        "CartPole-v1", num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=3
    )
    env.reset(seed=0)
    v_net = torch.nn.Sequential(torch.nn.Linear(4, 1))
    torch.nn.init.zeros_(v_net[0].weight)
    torch.nn.init.constant_(v_net[0].bias, 10.0)  # v = 10 everywhere
    batch = collect_episodes(env, mlp([4, 8, 2]), v_net, 0.5, True, np.random.default_rng(0))
    # G_2 = 1 + 0.5 * 10 = 6, G_1 = 1 + 0.5 * 6 = 4, G_0 = 1 + 0.5 * 4 = 3.
    np.testing.assert_allclose(batch.ret.numpy(), [3.0, 4.0, 6.0] * 2)
    np.testing.assert_array_equal(batch.returns, [3.0, 3.0])  # the reported return is the env's


def test_sample_categorical_frequencies():
    logits = np.log(np.array([[0.2, 0.8]] * 20_000))
    a = sample_categorical(logits, np.random.default_rng(0))
    assert a.mean() == pytest.approx(0.8, abs=0.01)


def test_config_rejects_bootstrapping_without_a_value_function():
    with pytest.raises(ValueError, match="bootstrap"):
        ReinforceConfig(baseline=False, bootstrap_truncated=True)
