"""Lecture 01: the 1000-state random walk, its exact solution and its simulators."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rlcourse.envs import random_walk as rw


@pytest.fixture(scope="module")
def model():
    P, r = rw.transition_model()
    return P, r, rw.true_values(), rw.on_policy_distribution()


def test_step_states_by_hand():
    s_next, r, terminated = rw.step_states(np.array([5, 5, 998, 1, 1000]), np.array([-5, 3, 3, -1, -100]))
    np.testing.assert_array_equal(s_next, [0, 8, 0, 0, 900])
    np.testing.assert_array_equal(r, [-1.0, 0.0, 1.0, -1.0, 0.0])
    np.testing.assert_array_equal(terminated, [True, False, True, True, False])


def test_transition_model_by_hand(model):
    P, r, _, _ = model
    # From state 1 all 100 left jumps terminate (-1 each), the 100 right ones stay.
    assert P[0].sum() == pytest.approx(0.5) and r[0] == pytest.approx(-0.5)
    assert P[0, 1] == pytest.approx(1 / 200) and P[0, 0] == 0.0
    # From 500 every jump stays inside (400..600); from 950 the 50 jumps past 1000 end (+1).
    assert P[499].sum() == pytest.approx(1.0) and r[499] == 0.0
    assert P[949].sum() == pytest.approx(0.75) and r[949] == pytest.approx(0.25)


def test_true_values_solve_the_bellman_equation(model):
    P, r, v, _ = model
    np.testing.assert_allclose(r + P @ v, v, atol=1e-12)
    np.testing.assert_allclose(v, -v[::-1], atol=1e-12)  # v(s) = -v(1001 - s)
    assert np.all(np.diff(v) > 0)  # further right, more likely to leave on the right
    assert -1 < v[0] < -0.9 and 0.9 < v[-1] < 1


def test_dp_and_linear_solve_agree(model):
    np.testing.assert_allclose(rw.true_values_dp(), model[2], atol=1e-9)


def test_on_policy_distribution_matches_simulated_visits(model):
    mu = model[3]
    assert mu.sum() == pytest.approx(1.0) and np.argmax(mu) == 499  # the start state
    states, _ = rw.sample_episodes(np.random.default_rng(0), 4000)
    counts = np.bincount(states.ravel(), minlength=1001)[1:]
    freq = counts / counts.sum()
    # Compare on 10 groups of 100 states (each holds about 10% of the mass, ~3e5 visits).
    np.testing.assert_allclose(freq.reshape(10, 100).sum(1), mu.reshape(10, 100).sum(1), atol=0.006)


def test_sample_episodes_are_well_formed():
    states, rewards = rw.sample_episodes(np.random.default_rng(1), 50)
    assert states.shape == (50, rewards.shape[1] + 1)
    assert np.all(states[:, 0] == 500) and np.all(states[:, -1] == 0)
    for s, r in zip(states, rewards, strict=True):
        T = int((s != 0).sum())
        assert np.all(s[:T] >= 1) and np.all(s[T:] == 0)
        jumps = np.abs(np.diff(s[:T]))
        assert np.all((jumps >= 1) & (jumps <= 100))
        assert np.all(r[: T - 1] == 0) and np.all(r[T:] == 0) and abs(r[T - 1]) == 1
        # Only a state within 100 of an edge can jump off it.
        assert s[T - 1] <= 100 if r[T - 1] < 0 else s[T - 1] >= 901


def test_episode_batches_trim_and_count():
    batches = list(rw.episode_batches(np.random.default_rng(2), n_runs=3, n_episodes=5, chunk=2))
    assert len(batches) == 5
    for states, rewards in batches:
        assert states.shape[0] == 3 and states.shape[1] == rewards.shape[1] + 1
        assert np.all(states[:, -1] == 0) and np.any(states[:, -2] != 0)  # trimmed


def test_env_passes_check_env_and_follows_the_dynamics():
    env = rw.RandomWalkEnv()
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert obs == 500
    total, steps, terminated = 0.0, 0, False
    while not terminated:
        prev = obs
        obs, r, terminated, truncated, _ = env.step(0)
        steps += 1
        assert not truncated
        if not terminated:
            assert 1 <= abs(obs - prev) <= 100 and r == 0.0
        total += r
    assert obs == 0 and total in (-1.0, 1.0)
    with pytest.raises(RuntimeError):
        env.step(0)
    with pytest.raises(ValueError):
        env.reset(seed=0)
        env.step(1)


def test_the_finite_mdp_is_the_transition_model(model):
    P, r, v, mu = model
    mdp = rw.random_walk_mdp()
    assert mdp.P.shape == (1000, 1, 1000) and mdp.gamma == 1.0
    np.testing.assert_array_equal(mdp.P[:, 0], P)
    np.testing.assert_array_equal(mdp.R[:, 0], r)
    assert mdp.mu0[rw.START_STATE - 1] == 1.0 and mdp.mu0.sum() == 1.0
    # The expected episode length is the total number of visits, 83.15 (simulated: 84.0 +- 0.5).
    eta = mdp.discounted_visits(np.ones((1000, 1)))
    np.testing.assert_allclose(eta / eta.sum(), mu, rtol=1e-12)
    assert eta.sum() == pytest.approx(83.15, abs=0.01)
