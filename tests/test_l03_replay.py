"""Lecture 03: the replay buffers and the sum tree behind prioritized replay."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from rlcourse.blocks.chi_square import chi_square_p_value, chi_square_quantile, chi_square_statistic
from rlcourse.blocks.replay import PrioritizedReplayBuffer, ReplayBuffer, SumTree


def test_sum_tree_update_and_prefix_sum_find_hand_computed():
    tree = SumTree(5)  # 8 leaves inside; leaves 5..7 stay empty
    tree.update(np.arange(5), np.array([1.0, 3.0, 0.0, 2.0, 4.0]))
    assert tree.total() == 10.0
    assert tree.nodes[2] == 6.0 and tree.nodes[3] == 4.0  # the root's children: leaves 0-3 and 4-7
    # prefix sums: [0, 1) -> 0, [1, 4) -> 1, leaf 2 is empty, [4, 6) -> 3, [6, 10) -> 4
    assert [tree.find(u) for u in (0.0, 0.99, 1.0, 3.99, 4.0, 5.99, 6.0, 9.99)] == [0, 0, 1, 1, 3, 3, 4, 4]
    tree.update(1, 0.5)  # change one leaf: the sums on its path follow
    assert tree.total() == 7.5
    # now [1, 1.5) -> 1 and [1.5, 3.5) -> 3
    assert tree.find(1.2) == 1 and tree.find(1.6) == 3
    np.testing.assert_array_equal(tree.find(np.array([0.5, 1.2, 1.6, 7.0])), [0, 1, 3, 4])


def test_sum_tree_rejects_bad_input():
    tree = SumTree(3)
    with pytest.raises(IndexError):
        tree.update(3, 1.0)
    with pytest.raises(ValueError):
        tree.update(0, -1.0)


def test_sum_tree_samples_in_proportion_to_priority():
    rng = np.random.default_rng(0)
    p = rng.uniform(0.1, 5.0, size=50)
    tree = SumTree(50)
    tree.update(np.arange(50), p)
    draws = tree.find(rng.uniform(0, tree.total(), size=200_000))
    counts = np.bincount(draws, minlength=50)
    stat = chi_square_statistic(counts, p / p.sum())
    assert stat < chi_square_quantile(49, 0.999), stat
    assert chi_square_p_value(stat, 49) > 1e-3
    # The same test rejects a sampler that ignores the priorities.
    uniform_counts = np.bincount(rng.integers(50, size=200_000), minlength=50)
    assert chi_square_statistic(uniform_counts, p / p.sum()) > chi_square_quantile(49, 0.999)


def test_replay_buffer_ring_and_fields():
    buf = ReplayBuffer(3, (2,))
    for i in range(5):
        buf.add(np.full(2, i), i % 2, float(i), np.full(2, i + 1), terminated=i == 4, truncated=i == 3, n=1)
    assert len(buf) == 3 and sorted(buf.r.tolist()) == [2.0, 3.0, 4.0]
    batch = buf.sample(16, np.random.default_rng(0))
    np.testing.assert_array_equal(batch["next_obs"], batch["obs"] + 1)
    np.testing.assert_array_equal(batch["terminated"], batch["r"] == 4.0)
    np.testing.assert_array_equal(batch["truncated"], batch["r"] == 3.0)  # kept apart from terminated
    assert (batch["weight"] == 1).all()


def test_prioritized_buffer_new_at_max_priority_and_weights():
    rng = np.random.default_rng(0)
    buf = PrioritizedReplayBuffer(4, (1,), alpha=1.0, eps=0.0)
    for i in range(4):
        buf.add(np.array([i]), 0, 0.0, np.array([i]), False, False)
    buf.update_priorities(np.array([0, 1, 2, 3]), np.array([1.0, 1.0, 2.0, -4.0]))  # p = |delta|
    assert buf.tree.total() == pytest.approx(8.0)
    buf.add(np.array([9]), 0, 0.0, np.array([9]), False, False)  # overwrites slot 0 at max p = 4
    assert buf.tree.get(0) == pytest.approx(4.0)
    batch = buf.sample(4, rng, beta=1.0)
    prob = buf.tree.get(batch["idx"]) / buf.tree.total()
    w = 1.0 / (4 * prob)
    np.testing.assert_allclose(batch["weight"], w / w.max(), rtol=1e-6)
    counts = np.bincount(buf.sample(40_000, rng)["idx"], minlength=4)
    np.testing.assert_allclose(counts / 40_000, np.array([4, 1, 2, 4]) / 11, atol=0.01)


def test_default_buffer_keeps_integer_actions():
    # The DQN path: one int64 index per slot, as before action shapes existed.
    buf = ReplayBuffer(5, (2,))
    assert buf.action.shape == (5,) and buf.action.dtype == np.int64
    per = PrioritizedReplayBuffer(5, (2,), 0.6, 1e-6, np.float32)  # DQN's positional call
    assert per.action.shape == (5,) and per.action.dtype == np.int64 and per.alpha == 0.6


@pytest.mark.parametrize("cls", [ReplayBuffer, PrioritizedReplayBuffer])
def test_box_actions_round_trip_as_float32_vectors(cls):
    buf = cls(8, (2,), action_shape=(3,), action_dtype=np.float32)
    for i in range(6):
        # Fractional actions: an int buffer (or a scalar slot) would not give them back.
        buf.add(np.full(2, i), np.array([0.25 * i, -0.5 * i, 0.1]), float(i), np.full(2, i + 1), False, False)
    batch = buf.sample(16, np.random.default_rng(0))
    assert batch["action"].shape == (16, 3) and batch["action"].dtype == np.float32
    i = batch["r"].astype(int)  # each row's reward names the transition it came from
    expected = np.stack([0.25 * i, -0.5 * i, np.full(16, 0.1)], axis=1).astype(np.float32)
    np.testing.assert_array_equal(batch["action"], expected)
    np.testing.assert_array_equal(batch["obs"][:, 0], i)


def test_for_spaces_discrete_and_box():
    obs_space = gym.spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
    buf = ReplayBuffer.for_spaces(10, obs_space, gym.spaces.Discrete(3))
    assert buf.obs.shape == (10, 4) and buf.obs.dtype == np.float32
    assert buf.action.shape == (10,) and buf.action.dtype == np.int64
    # A float64 Box still stores float32 actions; uint8 frames stay uint8.
    frames = gym.spaces.Box(0, 255, (4, 84, 84), dtype=np.uint8)
    buf = ReplayBuffer.for_spaces(10, frames, gym.spaces.Box(-2.0, 2.0, (2,), dtype=np.float64))
    assert buf.obs.shape == (10, 4, 84, 84) and buf.obs.dtype == np.uint8
    assert buf.action.shape == (10, 2) and buf.action.dtype == np.float32
    per = PrioritizedReplayBuffer.for_spaces(10, obs_space, gym.spaces.Box(-1.0, 1.0, (6,)), alpha=0.5)
    assert isinstance(per, PrioritizedReplayBuffer) and per.alpha == 0.5
    assert per.action.shape == (10, 6) and per.action.dtype == np.float32


@pytest.mark.parametrize(
    "action_space", [gym.spaces.MultiDiscrete([2, 3]), gym.spaces.Tuple((gym.spaces.Discrete(2),))]
)
def test_for_spaces_rejects_unsupported_action_spaces(action_space):
    with pytest.raises(ValueError, match="Discrete .* or Box"):
        ReplayBuffer.for_spaces(10, gym.spaces.Box(-1.0, 1.0, (4,)), action_space)


def test_for_spaces_rejects_observation_spaces_without_a_shape():
    obs_space = gym.spaces.Dict({"x": gym.spaces.Box(-1.0, 1.0, (2,))})
    with pytest.raises(ValueError, match="fixed shape"):
        ReplayBuffer.for_spaces(10, obs_space, gym.spaces.Discrete(2))
