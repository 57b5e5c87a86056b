"""Lecture 04: the exact quantities of the tabular MDP, and the policy-gradient theorem on it."""

from __future__ import annotations

from statistics import NormalDist

import numpy as np
import pytest
import torch

from rlcourse.algos.policy_gradient import reward_to_go, softmax_score
from rlcourse.envs.tabular_mdp import (
    TabularMDP,
    closed_form_gradient,
    exact_gradient,
    objective,
    policy,
    random_episodic_mdp,
    sample_episodes,
    score,
    score_function_estimates,
    short_corridor,
    values,
    visits,
)


@pytest.mark.parametrize("p", [0.1, 0.5, 2 - np.sqrt(2), 0.9])
def test_short_corridor_objective_by_hand(p):
    # Solving the three Bellman equations by hand: J(p) = v(s0) = -2 (2 - p) / (p (1 - p)).
    J = objective(short_corridor(), np.log([p, 1 - p])).item()
    assert J == pytest.approx(-2 * (2 - p) / (p * (1 - p)), rel=1e-12)


def test_short_corridor_optimum_is_the_books():
    # Sutton & Barto, Example 13.1: best p about 0.59, J about -11.6. Exactly 2 - sqrt 2, -(6 + 4 sqrt 2).
    mdp, p_star = short_corridor(), 2 - np.sqrt(2)
    ps = np.linspace(0.01, 0.99, 99)
    J = np.array([objective(mdp, np.log([p, 1 - p])).item() for p in ps])
    assert ps[J.argmax()] == pytest.approx(0.59)
    assert objective(mdp, np.log([p_star, 1 - p_star])).item() == pytest.approx(
        -(6 + 4 * np.sqrt(2)), rel=1e-12
    )
    assert np.abs(exact_gradient(mdp, np.log([p_star, 1 - p_star]))).max() < 1e-10  # a stationary point


@pytest.mark.parametrize("seed,gamma", [(0, 1.0), (1, 1.0), (2, 0.9)])
def test_closed_form_gradient_equals_autograd(seed, gamma):
    mdp = random_episodic_mdp(5, 3, seed=seed, gamma=gamma)
    theta = np.random.default_rng(seed).normal(size=mdp.n_params)
    g = exact_gradient(mdp, theta)
    assert np.linalg.norm(g) > 1e-2  # a non-trivial gradient, so the comparison means something
    np.testing.assert_allclose(closed_form_gradient(mdp, theta), g, atol=1e-12)


def test_policy_gradient_theorem_with_mu_and_the_episode_length():
    mdp = random_episodic_mdp(4, 2, seed=3)
    theta = torch.tensor(np.random.default_rng(3).normal(size=mdp.n_params))
    pi = policy(mdp, theta)
    _, q = values(mdp, pi)
    eta = visits(mdp, pi)
    L = eta.sum()
    mu = eta / L
    grad_pi = torch.autograd.functional.jacobian(lambda th: policy(mdp, th), theta)  # (n, k, d)
    pg = torch.einsum("s,sad,sa->d", mu, grad_pi, q)
    np.testing.assert_allclose(L.item() * pg.numpy(), exact_gradient(mdp, theta), atol=1e-10)
    # The constant is the expected episode length: 1 / p_end bounds it.
    assert 1.0 < L.item() < 1 / 0.2


def test_softmax_score_of_the_package_is_the_tabular_score():
    mdp = random_episodic_mdp(3, 4, seed=0)
    theta = np.random.default_rng(0).normal(size=mdp.n_params)
    pi = policy(mdp, theta).numpy()
    s, a = np.array([0, 2, 2, 1]), np.array([3, 0, 1, 1])
    tabular = score(mdp, pi, s, a).reshape(-1, 3, 4)
    for i in range(len(s)):
        np.testing.assert_allclose(
            tabular[i, s[i]], softmax_score(theta.reshape(3, 4)[s[i]], a[i]), atol=1e-12
        )
        assert np.all(np.delete(tabular[i], s[i], axis=0) == 0)  # other states' logits untouched


def test_sampled_episodes_are_contiguous_and_end_once():
    mdp = random_episodic_mdp(4, 2, seed=0)
    ep = sample_episodes(mdp, np.full((4, 2), 0.5), 500, np.random.default_rng(0))
    assert np.all(np.diff(ep.ep) >= 0) and set(ep.ep) == set(range(500))
    assert ep.done.sum() == 500 and np.all(ep.done[np.r_[ep.ep[1:] != ep.ep[:-1], True]])
    assert np.all(ep.terminated == ep.done)


def test_monte_carlo_matches_exact_J_length_and_gradient():
    mdp = random_episodic_mdp(5, 3, seed=0)
    theta = np.random.default_rng(1).normal(size=mdp.n_params)
    pi = policy(mdp, theta)
    v, _ = values(mdp, pi)
    n = 20_000
    ep = sample_episodes(mdp, pi.numpy(), n, np.random.default_rng(2))
    G_t = reward_to_go(ep.r, ep.done, mdp.gamma)
    first = np.r_[True, ep.ep[1:] != ep.ep[:-1]]
    G = G_t[first]
    z = NormalDist().inv_cdf(1 - 0.001 / 2)
    assert abs(G.mean() - objective(mdp, theta).item()) < z * G.std() / np.sqrt(n)
    lengths = np.bincount(ep.ep)
    assert abs(lengths.mean() - visits(mdp, pi).sum().item()) < z * lengths.std() / np.sqrt(n)
    g_exact = exact_gradient(mdp, theta)
    z_d = NormalDist().inv_cdf(1 - 0.001 / (2 * mdp.n_params))
    variances = []
    for w in (G[ep.ep], G_t, G_t - v.numpy()[ep.s]):
        g = score_function_estimates(mdp, pi.numpy(), ep, w)
        se = g.std(0, ddof=1) / np.sqrt(n)
        assert np.all(np.abs(g.mean(0) - g_exact) < z_d * se)
        variances.append(g.var(0, ddof=1).sum())
    assert variances[0] > variances[1] > variances[2]


def test_an_action_dependent_baseline_is_caught_as_biased():
    # The check above has power: subtracting q(S_t, A_t) removes the whole gradient.
    mdp = random_episodic_mdp(5, 3, seed=0)
    theta = np.random.default_rng(1).normal(size=mdp.n_params)
    pi = policy(mdp, theta)
    _, q = values(mdp, pi)
    n = 20_000
    ep = sample_episodes(mdp, pi.numpy(), n, np.random.default_rng(2))
    w = reward_to_go(ep.r, ep.done, mdp.gamma) - q.detach().numpy()[ep.s, ep.a]
    g = score_function_estimates(mdp, pi.numpy(), ep, w)
    se = g.std(0, ddof=1) / np.sqrt(n)
    assert np.any(np.abs(g.mean(0) - exact_gradient(mdp, theta)) > 10 * se)


def test_bad_mdps_and_policies_are_rejected():
    mdp = short_corridor()
    with pytest.raises(ValueError, match="at most 1"):
        TabularMDP(P=mdp.P * 2, R=mdp.R, mu0=mdp.mu0, X=mdp.X)
    with pytest.raises(ValueError, match="mu0"):
        TabularMDP(P=mdp.P, R=mdp.R, mu0=np.array([0.5, 0.0, 0.0]), X=mdp.X)
    with pytest.raises(ValueError, match="theta"):
        objective(mdp, np.zeros(3))
    with pytest.raises(ValueError, match="pi must"):
        sample_episodes(mdp, np.full((2, 2), 0.5), 10, np.random.default_rng(0))
