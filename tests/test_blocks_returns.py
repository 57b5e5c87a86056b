"""The returns block: hand-computed cases, and each target against an independent computation."""

import numpy as np
import pytest
import torch

from rlcourse.blocks.returns import (
    bootstrapped_returns,
    discounted_reward_sum,
    gae,
    n_step_return,
    reward_to_go,
    vtrace,
)

# A rollout of T = 5 steps in 2 envs. Env 0: a termination at t = 1 and a truncation at
# t = 3. Env 1: no end at all (bootstrapped at the rollout's end).
REW = np.array([[1.0, 1.0], [2.0, 0.0], [3.0, 1.0], [4.0, 0.0], [5.0, 1.0]])
V = np.array([[0.5, 1.0], [1.0, 2.0], [0.0, 1.0], [2.0, 0.0], [1.0, 3.0]])
V_NEXT = np.array([[1.0, 2.0], [99.0, 1.0], [2.0, 0.0], [7.0, 3.0], [6.0, 4.0]])
TERM = np.array([[False, False], [True, False], [False, False], [False, False], [False, False]])
TRUNC = np.array([[False, False], [False, False], [False, False], [True, False], [False, False]])
GAMMA = 0.5


def test_bootstrapped_returns_by_hand():
    ret = bootstrapped_returns(REW, V_NEXT, TERM, TRUNC, GAMMA)
    # Env 0: t=4 is the rollout's end: 5 + .5*6 = 8; t=3 truncated: 4 + .5*7 = 7.5;
    # t=2: 3 + .5*7.5 = 6.75; t=1 terminated: 2 (the 99 is never read); t=0: 1 + .5*2 = 2.
    np.testing.assert_allclose(ret[:, 0], [2.0, 2.0, 6.75, 7.5, 8.0])
    # Env 1: 1 + .5*4 = 3, 0 + 1.5, 1 + .75, 0 + .875, 1 + .4375
    np.testing.assert_allclose(ret[:, 1], [1.4375, 0.875, 1.75, 1.5, 3.0])


def test_bootstrapped_returns_are_the_n_step_returns_that_reach_the_rollout_end():
    ret = bootstrapped_returns(REW, V_NEXT, TERM, TRUNC, GAMMA)
    for t in range(5):
        window = np.s_[t:]
        g = n_step_return(REW[window], TERM[window], TRUNC[window], V_NEXT[window], GAMMA)
        np.testing.assert_allclose(ret[t], g)


def test_gae_lambda_one_is_monte_carlo_and_lambda_zero_is_the_td_error():
    mc = bootstrapped_returns(REW, V_NEXT, TERM, TRUNC, GAMMA) - V
    np.testing.assert_allclose(gae(REW, V, V_NEXT, TERM, TRUNC, GAMMA, lam=1.0), mc)
    delta = REW + GAMMA * ~TERM * V_NEXT - V
    np.testing.assert_allclose(gae(REW, V, V_NEXT, TERM, TRUNC, GAMMA, lam=0.0), delta)


def test_gae_is_the_discounted_sum_of_td_errors_within_the_episode():
    lam = 0.7
    delta = REW + GAMMA * ~TERM * V_NEXT - V
    done = TERM | TRUNC
    expected = np.zeros_like(REW)
    for env in range(2):
        for t in range(5):
            k = t
            while True:  # sum_k (gamma lam)^(k-t) delta_k up to the episode's or rollout's end
                expected[t, env] += (GAMMA * lam) ** (k - t) * delta[k, env]
                if done[k, env] or k == 4:
                    break
                k += 1
    np.testing.assert_allclose(gae(REW, V, V_NEXT, TERM, TRUNC, GAMMA, lam), expected)


def test_gae_bootstraps_through_truncation_but_not_termination():
    adv = gae(REW, V, V_NEXT, TERM, TRUNC, GAMMA, lam=0.0)
    assert adv[1, 0] == pytest.approx(2.0 - 1.0)  # terminated: r - v, the 99 is ignored
    assert adv[3, 0] == pytest.approx(4.0 + 0.5 * 7.0 - 2.0)  # truncated: the final obs's value


def test_numpy_and_torch_agree_and_torch_targets_carry_no_gradient():
    v = torch.tensor(V, dtype=torch.float64, requires_grad=True)
    args = (torch.tensor(REW), v, torch.tensor(V_NEXT), torch.tensor(TERM), torch.tensor(TRUNC))
    adv_t = gae(*args, GAMMA, 0.9)
    assert isinstance(adv_t, torch.Tensor) and not adv_t.requires_grad
    np.testing.assert_allclose(adv_t.numpy(), gae(REW, V, V_NEXT, TERM, TRUNC, GAMMA, 0.9))
    ret_t = bootstrapped_returns(
        torch.tensor(REW), torch.tensor(V_NEXT), torch.tensor(TERM), torch.tensor(TRUNC), GAMMA
    )
    np.testing.assert_allclose(ret_t.numpy(), bootstrapped_returns(REW, V_NEXT, TERM, TRUNC, GAMMA))
    vs_t = vtrace(*args, torch.full((5, 2), 1.5, dtype=torch.float64), GAMMA)
    vs_n = vtrace(REW, V, V_NEXT, TERM, TRUNC, np.full((5, 2), 1.5), GAMMA)
    np.testing.assert_allclose(vs_t.vs.numpy(), vs_n.vs)
    np.testing.assert_allclose(vs_t.pg_adv.numpy(), vs_n.pg_adv)


def test_inputs_are_not_modified():
    copies = [x.copy() for x in (REW, V, V_NEXT, TERM, TRUNC)]
    gae(REW, V, V_NEXT, TERM, TRUNC, GAMMA, 0.9)
    vtrace(REW, V, V_NEXT, TERM, TRUNC, np.ones((5, 2)), GAMMA)
    for x, c in zip((REW, V, V_NEXT, TERM, TRUNC), copies, strict=True):
        np.testing.assert_array_equal(x, c)


def test_vtrace_on_policy_with_unclipped_weights_is_the_n_step_return():
    ones = np.ones_like(REW)
    out = vtrace(REW, V, V_NEXT, TERM, TRUNC, ones, GAMMA, rho_bar=np.inf, c_bar=np.inf)
    np.testing.assert_allclose(out.vs, bootstrapped_returns(REW, V_NEXT, TERM, TRUNC, GAMMA))


def test_vtrace_matches_impala_eq_1_written_as_a_sum():
    rng = np.random.default_rng(0)
    T, gamma, rho_bar, c_bar = 6, 0.9, 1.0, 0.8
    rew, v, v_next_last = rng.normal(size=T), rng.normal(size=T), rng.normal()
    rho = rng.uniform(0.2, 2.5, size=T)
    v_next = np.r_[v[1:], v_next_last]  # no episode end: V(x_{t+1}) is the next row's v
    no = np.zeros(T, bool)
    out = vtrace(rew, v, v_next, no, no, rho, gamma, rho_bar, c_bar)
    r_c, c = np.minimum(rho, rho_bar), np.minimum(rho, c_bar)
    delta = r_c * (rew + gamma * v_next - v)
    for s in range(T):
        vs = v[s] + sum(gamma ** (t - s) * np.prod(c[s:t]) * delta[t] for t in range(s, T))
        assert out.vs[s] == pytest.approx(vs)
        vs_next = out.vs[s + 1] if s + 1 < T else v_next_last
        assert out.pg_adv[s] == pytest.approx(r_c[s] * (rew[s] + gamma * vs_next - v[s]))


def test_vtrace_clipping_by_hand():
    # T = 2, no ends, gamma = 1, V = 0 everywhere except the bootstrap V(x_2) = 10.
    out = vtrace(
        np.array([1.0, 1.0]),
        np.zeros(2),
        np.array([0.0, 10.0]),
        np.zeros(2, bool),
        np.zeros(2, bool),
        rho=np.array([3.0, 0.5]),
        gamma=1.0,
        rho_bar=2.0,
        c_bar=1.0,
    )
    # delta_1 = 0.5 * (1 + 10) = 5.5; delta_0 = 2 * 1 = 2; v_0 = 2 + 1 * 1 * 5.5 = 7.5.
    np.testing.assert_allclose(out.vs, [7.5, 5.5])
    np.testing.assert_allclose(out.pg_adv, [2.0 * (1 + 5.5), 0.5 * 11.0])


def test_n_step_return_windows_side_by_side_equal_one_at_a_time():
    rng = np.random.default_rng(1)
    r, v_next = rng.normal(size=(4, 6)), rng.normal(size=(4, 6))
    no_end = np.zeros((4, 6), bool)
    # Ends inside some windows, and none at all (each takes its own path through the code).
    for term, trunc in ((rng.random((4, 6)) < 0.2, rng.random((4, 6)) < 0.2), (no_end, no_end)):
        batched = n_step_return(r, term, trunc, v_next, 0.9)
        for j in range(6):
            single = n_step_return(r[:, j], term[:, j], trunc[:, j], v_next[:, j], 0.9)
            assert batched[j] == pytest.approx(single)


def test_discounted_reward_sum_and_reward_to_go_agree():
    r, done = [1.0, 2.0, 3.0], [False, False, True]
    g, m = discounted_reward_sum(r, done, 0.5)
    assert (g, m) == (reward_to_go(np.array(r), np.array(done), 0.5)[0], 3)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: gae(REW, V[:3], V_NEXT, TERM, TRUNC, GAMMA, 0.9), "shape of rew"),
        (lambda: gae(REW, V, V_NEXT, TERM, TRUNC, GAMMA, 1.5), "lam"),
        (lambda: bootstrapped_returns(REW, V_NEXT[:, 0], TERM, TRUNC, GAMMA), "one shape"),
        (lambda: bootstrapped_returns(REW, V_NEXT, TERM, TRUNC, 1.5), "gamma"),
        (lambda: vtrace(REW, V, V_NEXT, TERM, TRUNC, -np.ones((5, 2)), GAMMA), "rho"),
        (lambda: n_step_return([1.0], [False], [False], [1.0, 2.0], 0.9), "shape"),
    ],
)
def test_bad_input_gets_a_clear_error(call, message):
    with pytest.raises(ValueError, match=message):
        call()
