"""Lecture 02's neural experiment: the Q-learning target and a short CartPole run."""

from __future__ import annotations

import numpy as np
import torch

import rlcourse.algos.online_q_network as oq
from rlcourse.algos.dqn import td_target
from rlcourse.algos.online_q_network import OnlineQConfig, train_q_network


def test_the_target_is_dqns_and_bootstraps_unless_terminated():
    r = torch.tensor([1.0, 1.0, 0.0])
    q_next = torch.tensor([[2.0, 5.0], [2.0, 5.0], [-1.0, -3.0]])
    terminated = torch.tensor([False, True, False])  # a truncated step is *not* terminated
    y = td_target(r, q_next.max(dim=1).values, 0.9, terminated)
    torch.testing.assert_close(y, torch.tensor([1 + 0.9 * 5, 1.0, 0.9 * -1]))
    assert oq.td_target is td_target  # one Q-learning target in the course
    assert not hasattr(oq, "q_learning_target")


def test_short_runs_are_deterministic_and_record_every_step():
    config = OnlineQConfig(
        total_steps=300, eps_decay_steps=150, replay=True, target_network=True, target_update_every=50
    )
    a, b = train_q_network(config, seed=0), train_q_network(config, seed=0)
    assert a["max_q"].shape == (300,)
    np.testing.assert_array_equal(a["max_q"], b["max_q"])
    assert len(a["returns"]) == len(a["episode_end"]) > 0
    assert a["returns"].sum() <= 300  # +1 per step, and only finished episodes count
