"""The finite MDP: exact solutions of a policy checked by hand, against each other and by Monte Carlo."""

from __future__ import annotations

from statistics import NormalDist

import numpy as np
import pytest
import torch

from rlcourse.envs.finite_mdp import FiniteMDP, random_episodic_mdp

# --------------------------------------------------------------------------- a 2-state MDP by hand
#
# gamma = 1/2, start in state 0.
#   state 0: action 0 -> state 1, reward 1;     action 1 -> terminate, reward 2.
#   state 1: action 0 -> state 0, reward 0;     action 1 -> stay w.p. 1/2 (else terminate), reward -1.
# pi: 50/50 in state 0, always action 0 in state 1.
#   v1 = 0 + v0 / 2,  v0 = (1 + v1 / 2) / 2 + 2 / 2  =>  v0 = 12/7, v1 = 6/7
#   q(0, .) = (1 + v1 / 2, 2) = (10/7, 2);  q(1, .) = (v0 / 2, -1 + v1 / 4) = (6/7, -11/14)
#   P_pi = [[0, 1/2], [1, 0]];  eta = mu0 + P_pi^T eta / 2  =>  eta0 = 1 + eta1 / 2, eta1 = eta0 / 4
#   =>  eta = (8/7, 2/7), state distribution (4/5, 1/5).


def _hand_mdp() -> FiniteMDP:
    P = np.zeros((2, 2, 2))
    P[0, 0, 1] = 1.0
    P[1, 0, 0] = 1.0
    P[1, 1, 1] = 0.5
    R = np.array([[1.0, 2.0], [0.0, -1.0]])
    return FiniteMDP(P, R, gamma=0.5, mu0=np.array([1.0, 0.0]))


HAND_PI = np.array([[0.5, 0.5], [1.0, 0.0]])


def test_exact_solutions_by_hand():
    mdp = _hand_mdp()
    np.testing.assert_allclose(mdp.P_pi(HAND_PI), [[0.0, 0.5], [1.0, 0.0]])
    np.testing.assert_allclose(mdp.r_pi(HAND_PI), [1.5, 0.0])
    np.testing.assert_allclose(mdp.v_pi(HAND_PI), [12 / 7, 6 / 7], rtol=1e-14)
    np.testing.assert_allclose(mdp.q_pi(HAND_PI), [[10 / 7, 2.0], [6 / 7, -11 / 14]], rtol=1e-14)
    np.testing.assert_allclose(mdp.advantage(HAND_PI), [[-2 / 7, 2 / 7], [0.0, -23 / 14]], atol=1e-14)
    np.testing.assert_allclose(mdp.discounted_visits(HAND_PI), [8 / 7, 2 / 7], rtol=1e-14)
    np.testing.assert_allclose(mdp.state_distribution(HAND_PI), [0.8, 0.2], rtol=1e-14)
    # The same numbers read as the other layout, P[a, s, s'], are another MDP with other values.
    other_layout = FiniteMDP(mdp.P.transpose(1, 0, 2), mdp.R, gamma=0.5)
    assert not np.allclose(other_layout.v_pi(HAND_PI), mdp.v_pi(HAND_PI))


def test_stationary_distribution_by_hand():
    # One action; 0 -> 1 w.p. 0.3, 1 -> 0 w.p. 0.6: balance 0.3 d0 = 0.6 d1, so d = (2/3, 1/3).
    P = np.array([[[0.7, 0.3]], [[0.6, 0.4]]])
    mdp = FiniteMDP(P, np.zeros((2, 1)), gamma=0.9)
    d = mdp.stationary_distribution(np.ones((2, 1)))
    np.testing.assert_allclose(d, [2 / 3, 1 / 3], rtol=1e-12)
    # Not the discounted visits from a start state, which depend on where it starts.
    with_start = FiniteMDP(P, np.zeros((2, 1)), gamma=0.5, mu0=np.array([0.0, 1.0]))
    assert not np.allclose(with_start.state_distribution(np.ones((2, 1))), d, atol=0.1)
    with pytest.raises(ValueError, match="continuing"):
        _hand_mdp().stationary_distribution(HAND_PI)
    two_islands = FiniteMDP(np.eye(2)[:, None, :], np.zeros((2, 1)), gamma=0.9)  # each state stays put
    with pytest.raises(ValueError, match="more than one"):
        two_islands.stationary_distribution(np.ones((2, 1)))


# --------------------------------------------------------------------------- consistency on random MDPs


@pytest.mark.parametrize("seed,gamma", [(0, 1.0), (1, 0.9), (2, 0.5)])
def test_the_exact_solutions_agree_with_each_other(seed, gamma):
    mdp = random_episodic_mdp(5, 3, seed=seed, gamma=gamma)
    pi = np.random.default_rng(seed).dirichlet(np.ones(3), size=5)
    v, q, eta = mdp.v_pi(pi), mdp.q_pi(pi), mdp.discounted_visits(pi)
    np.testing.assert_allclose((pi * q).sum(1), v, atol=1e-12)  # v = sum_a pi q
    np.testing.assert_allclose(q, mdp.R + gamma * mdp.P @ v, atol=1e-12)  # q = R + gamma P v
    np.testing.assert_allclose(v, mdp.r_pi(pi) + gamma * mdp.P_pi(pi) @ v, atol=1e-12)  # Bellman
    np.testing.assert_allclose(eta, mdp.mu0 + gamma * mdp.P_pi(pi).T @ eta, atol=1e-12)
    np.testing.assert_allclose((pi * mdp.advantage(pi)).sum(1), 0.0, atol=1e-12)
    assert eta @ mdp.r_pi(pi) == pytest.approx(mdp.mu0 @ v, rel=1e-12)  # J two ways
    assert mdp.state_distribution(pi).sum() == pytest.approx(1.0)


def test_nothing_is_mutated():
    mdp = random_episodic_mdp(4, 2, seed=0, gamma=0.9)
    P, R, mu0 = mdp.P.copy(), mdp.R.copy(), mdp.mu0.copy()
    pi = np.full((4, 2), 0.5)
    for method in (mdp.P_pi, mdp.r_pi, mdp.v_pi, mdp.q_pi, mdp.advantage, mdp.state_distribution):
        method(pi)
    mdp.sample_episodes(pi, 10, np.random.default_rng(0))
    np.testing.assert_array_equal(pi, 0.5)
    for a, b in ((mdp.P, P), (mdp.R, R), (mdp.mu0, mu0)):
        np.testing.assert_array_equal(a, b)


def test_torch_policies_give_the_same_numbers_and_gradients_through_the_solve():
    mdp = random_episodic_mdp(4, 3, seed=1, gamma=0.9)
    z = torch.tensor(np.random.default_rng(1).normal(size=(4, 3)), requires_grad=True)
    pi = torch.softmax(z, -1)
    pi_np = pi.detach().numpy()
    for name in ("P_pi", "r_pi", "v_pi", "q_pi", "advantage", "discounted_visits", "state_distribution"):
        out = getattr(mdp, name)(pi)
        assert isinstance(out, torch.Tensor) and out.requires_grad, name
        np.testing.assert_allclose(out.detach().numpy(), getattr(mdp, name)(pi_np), atol=1e-12)
    mu0 = torch.as_tensor(mdp.mu0)
    assert torch.autograd.gradcheck(lambda z: mu0 @ mdp.v_pi(torch.softmax(z, -1)), (z,))
    assert torch.autograd.gradcheck(lambda z: mdp.discounted_visits(torch.softmax(z, -1)), (z,))


# --------------------------------------------------------------------------- sampling


def _discounted_returns(ep, gamma: float) -> np.ndarray:
    """G_0 of each episode, by a plain loop (independent of the package's return code)."""
    G = np.zeros(ep.n_episodes)
    k = np.zeros(ep.n_episodes, dtype=int)
    for e, r in zip(ep.ep, ep.r, strict=True):
        G[e] += gamma ** k[e] * r
        k[e] += 1
    return G


def test_monte_carlo_returns_agree_with_v_pi():
    mdp = random_episodic_mdp(4, 2, seed=5, gamma=0.9)
    pi = np.random.default_rng(5).dirichlet(np.ones(2), size=4)
    n = 20_000
    ep = mdp.sample_episodes(pi, n, np.random.default_rng(6))
    assert ep.terminated.sum() == n  # every episode really ended
    G = _discounted_returns(ep, mdp.gamma)
    s0 = ep.s[np.r_[True, ep.ep[1:] != ep.ep[:-1]]]
    z = NormalDist().inv_cdf(1 - 0.001 / (2 * 4))  # Bonferroni over the 4 start states
    v = mdp.v_pi(pi)
    # The check can fail: values that ignore termination (rows renormalised to sum to 1)
    # or that drop the discount are far outside the same intervals.
    P_no_end = mdp.P / mdp.P.sum(-1, keepdims=True)
    wrong = {
        "no termination": FiniteMDP(P_no_end, mdp.R, mdp.gamma).v_pi(pi),
        "no discount": FiniteMDP(mdp.P, mdp.R, 1.0).v_pi(pi),
    }
    for s in range(4):
        Gs = G[s0 == s]
        se = Gs.std(ddof=1) / np.sqrt(len(Gs))
        assert abs(Gs.mean() - v[s]) < z * se
        for name, v_wrong in wrong.items():
            assert abs(Gs.mean() - v_wrong[s]) > z * se, name
    # And the visits: the mean number of (discounted) steps spent in each state.
    visits = np.zeros(4)
    k = np.zeros(n, dtype=int)
    for e, s in zip(ep.ep, ep.s, strict=True):
        visits[s] += mdp.gamma ** k[e]
        k[e] += 1
    np.testing.assert_allclose(visits / n, mdp.discounted_visits(pi), rtol=0.03)


def test_sampled_episodes_are_contiguous_and_end_once():
    mdp = random_episodic_mdp(4, 2, seed=0)
    ep = mdp.sample_episodes(np.full((4, 2), 0.5), 500, np.random.default_rng(0))
    assert np.all(np.diff(ep.ep) >= 0) and set(ep.ep) == set(range(500))
    last = np.r_[ep.ep[1:] != ep.ep[:-1], True]
    assert ep.done.sum() == 500 and np.all(ep.done[last]) and not ep.done[~last].any()
    assert np.all(ep.terminated == ep.done)
    np.testing.assert_array_equal(ep.r, mdp.R[ep.s, ep.a])


def test_sampling_respects_the_policy_and_cuts_continuing_episodes():
    # State 0 loops forever on action 0 and ends on action 1: a deterministic policy shows both.
    P = np.zeros((1, 2, 1))
    P[0, 0, 0] = 1.0
    mdp = FiniteMDP(P, np.array([[1.0, 5.0]]), gamma=0.9, mu0=np.array([1.0]))
    ep = mdp.sample_episodes(np.array([[0.0, 1.0]]), 3, np.random.default_rng(0))
    np.testing.assert_array_equal(ep.a, 1)
    np.testing.assert_array_equal(ep.r, 5.0)
    assert np.all(ep.terminated) and len(ep.s) == 3  # one step each
    ep = mdp.sample_episodes(np.array([[1.0, 0.0]]), 2, np.random.default_rng(0), max_steps=7)
    assert len(ep.s) == 14 and ep.done.sum() == 2 and not ep.terminated.any()  # cut: truncated, not ended
    assert ep.done[6] and ep.done[13] and not ep.done[5]


# --------------------------------------------------------------------------- errors


def test_bad_mdps_are_rejected():
    mdp = _hand_mdp()
    with pytest.raises(ValueError, match="at most 1"):
        FiniteMDP(mdp.P * 2, mdp.R, 0.5)
    with pytest.raises(ValueError, match="non-negative"):
        FiniteMDP(-mdp.P, mdp.R, 0.5)
    with pytest.raises(ValueError, match="P must have shape"):
        FiniteMDP(mdp.P.transpose(1, 0, 2)[:, :1], mdp.R, 0.5)
    with pytest.raises(ValueError, match="P must have shape"):
        FiniteMDP(mdp.P, mdp.R[:, :1], 0.5)
    with pytest.raises(ValueError, match="R must have shape"):
        FiniteMDP(mdp.P, mdp.R.ravel(), 0.5)
    with pytest.raises(ValueError, match="mu0"):
        FiniteMDP(mdp.P, mdp.R, 0.5, mu0=np.array([0.5, 0.0]))
    with pytest.raises(ValueError, match="mu0"):
        FiniteMDP(mdp.P, mdp.R, 0.5, mu0=np.array([1.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="gamma"):
        FiniteMDP(mdp.P, mdp.R, 1.5)
    with pytest.raises(ValueError, match="p_end"):
        random_episodic_mdp(3, 2, seed=0, p_end=0.0)


def test_bad_policies_and_missing_start_distributions_are_rejected():
    mdp = _hand_mdp()
    with pytest.raises(ValueError, match="pi must have shape"):
        mdp.v_pi(np.full((2, 3), 1 / 3))
    with pytest.raises(ValueError, match="pi must have shape"):
        mdp.v_pi(torch.full((3, 2), 0.5, dtype=torch.float64))
    with pytest.raises(ValueError, match="distribution over actions"):
        mdp.q_pi(np.ones((2, 2)))
    with pytest.raises(ValueError, match="distribution over actions"):
        mdp.P_pi(np.array([[1.5, -0.5], [1.0, 0.0]]))
    with pytest.raises(ValueError, match="n_episodes"):
        mdp.sample_episodes(HAND_PI, 0, np.random.default_rng(0))
    no_start = FiniteMDP(mdp.P, mdp.R, 0.5)
    np.testing.assert_allclose(no_start.v_pi(HAND_PI), mdp.v_pi(HAND_PI))  # values need no mu0
    for method in (no_start.discounted_visits, no_start.state_distribution):
        with pytest.raises(ValueError, match="mu0"):
            method(HAND_PI)
    with pytest.raises(ValueError, match="mu0"):
        no_start.sample_episodes(HAND_PI, 5, np.random.default_rng(0))
