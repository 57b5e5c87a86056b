"""Lecture 05's exact experiments: V-trace's fixed point and GAE's bias/variance trade-off."""

from __future__ import annotations

import numpy as np

from rlcourse.algos.actor_critic_experiments import (
    gae_bias_variance,
    vtrace_fixed_point,
    vtrace_target_policy,
)
from rlcourse.envs.finite_mdp import random_episodic_mdp


def test_vtrace_fixed_point_is_the_value_of_the_clipped_policy():
    mdp = random_episodic_mdp(3, 2, seed=3, p_end=0.2, gamma=0.9)
    pi = np.array([[0.9, 0.1], [0.2, 0.8], [0.6, 0.4]])
    mu = np.full((3, 2), 0.5)
    for rho_bar, c_bar, n in [(1.0, 1.0, 1), (1.0, 0.5, 2), (1.5, 1.0, 2)]:
        V = vtrace_fixed_point(mdp, pi, mu, rho_bar, c_bar, n_steps=n)
        assert np.allclose(V, mdp.v_pi(vtrace_target_policy(pi, mu, rho_bar)), atol=1e-6)
        assert not np.allclose(V, mdp.v_pi(pi), atol=1e-2)  # control: clipping changes the target policy
    # Without clipping in effect (rho_bar above every ratio) the fixed point is v_pi itself.
    assert np.allclose(vtrace_fixed_point(mdp, pi, mu, 2.0, 2.0), mdp.v_pi(pi), atol=1e-6)


def test_vtrace_on_policy_fixed_point_is_v_pi():
    mdp = random_episodic_mdp(3, 2, seed=1, p_end=0.3, gamma=0.8)
    pi = np.array([[0.3, 0.7], [0.5, 0.5], [0.9, 0.1]])
    assert np.allclose(vtrace_fixed_point(mdp, pi, pi, 1.0, 1.0), mdp.v_pi(pi), atol=1e-6)


def test_gae_bias_falls_variance_rises():
    st = gae_bias_variance([0.0, 1.0], n_episodes=20_000, seed=0)
    assert st.bias[0] > 3 * st.bias_se[0]  # lambda = 0 inherits the critic's error
    assert st.bias[1] < 3 * st.bias_se[1]  # lambda = 1 is unbiased
    assert st.var[1] > st.var[0] + 3 * np.hypot(*st.var_se)
