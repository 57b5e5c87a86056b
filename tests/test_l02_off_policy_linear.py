"""Lecture 02: Baird's MDP, off-policy TD, the gradient-TD family, emphatic TD, closed forms.

Expected updates are checked against the exact average of the sampled updates, computed
by enumerating every transition (s, a, s') with its probability d_mu(s) mu(a|s) P(s'|s, a).
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rlcourse.algos import off_policy_linear as opl
from rlcourse.algos.linear_prediction import semi_gradient_td_update, td_fixed_point
from rlcourse.envs.baird import (
    LOWER,
    W0,
    BairdEnv,
    OffPolicyLinearTask,
    baird_features,
    baird_mdp,
    tabular_baird_mdp,
    tsitsiklis_van_roy_mdp,
)
from rlcourse.envs.finite_mdp import FiniteMDP

# --------------------------------------------------------------------------- the MDP


def test_baird_features_are_as_in_the_book():
    X = baird_features()
    assert X.shape == (7, 8)
    for i in range(6):  # upper state i: 2 e_i + e_8
        expected = np.zeros(8)
        expected[i], expected[7] = 2, 1
        np.testing.assert_array_equal(X[i], expected)
    np.testing.assert_array_equal(X[LOWER], [0, 0, 0, 0, 0, 0, 1, 2])
    assert np.linalg.matrix_rank(X) == 7  # 8 features, 7 states: one direction changes no value


def test_baird_matrices():
    m = baird_mdp()
    assert m.mdp.P.shape == (7, 2, 7)  # P[s, a, s']
    np.testing.assert_allclose(m.mdp.P.sum(axis=2), 1.0)
    np.testing.assert_allclose(m.mdp.P[3, 0], [1 / 6] * 6 + [0])  # dashed: uniform over the upper states
    np.testing.assert_allclose(m.mdp.P[3, 1], [0] * 6 + [1])  # solid: to the lower state
    np.testing.assert_allclose(m.P_pi, np.tile([0, 0, 0, 0, 0, 0, 1.0], (7, 1)))
    np.testing.assert_allclose(m.P_mu, 1 / 7)  # 6/7 * 1/6 per upper state, 1/7 lower
    np.testing.assert_allclose(m.d_mu @ m.P_mu, m.d_mu)  # d_mu is the stationary distribution
    np.testing.assert_allclose(m.mdp.stationary_distribution(m.mu), m.d_mu)
    assert m.gamma == 0.99 and not m.mdp.R.any()
    np.testing.assert_allclose(m.v_pi, 0.0)


def test_the_task_caches_read_only_matrices_of_its_own_policies():
    m = baird_mdp()
    assert m.P_pi is m.P_pi  # computed once
    with pytest.raises(ValueError, match="read-only"):
        m.P_pi[0, 0] = 1.0
    on = dataclasses.replace(m, pi=m.mu)  # a new task: its matrices are the new pi's
    np.testing.assert_allclose(on.P_pi, m.P_mu)
    np.testing.assert_allclose(m.P_pi[:, 6], 1.0)  # the old task is unchanged
    t = tabular_baird_mdp()
    np.testing.assert_array_equal(t.X, np.eye(7))
    np.testing.assert_array_equal(t.P_pi, m.P_pi)


def test_finite_mdp_rejects_bad_input():
    m = baird_mdp()
    with pytest.raises(ValueError, match="d_mu must have shape"):
        dataclasses.replace(m, d_mu=np.ones(6) / 6)
    with pytest.raises(ValueError, match="distribution over actions"):
        dataclasses.replace(m, mu=np.ones((7, 2)))
    with pytest.raises(ValueError, match="distribution over actions"):
        dataclasses.replace(m, pi=np.tile([1.5, -0.5], (7, 1)))  # sums to 1, not a distribution
    with pytest.raises(ValueError, match="one row per state"):
        dataclasses.replace(m, X=np.ones((6, 8)))
    with pytest.raises(ValueError, match="d_mu must be a distribution"):
        dataclasses.replace(m, d_mu=np.full(7, 0.2))


def test_env_passes_the_checker_and_never_ends():
    env = BairdEnv()
    check_env(env, skip_render_check=True)
    env.reset(seed=0)
    for _ in range(20):
        _, r, terminated, truncated, _ = env.step(1)
        assert (r, terminated, truncated) == (0.0, False, False)
    with pytest.raises(ValueError, match="dashed"):
        env.step(2)


def test_env_samples_the_model():
    env = gym.wrappers.TimeLimit(BairdEnv(), max_episode_steps=5)
    s, _ = env.reset(seed=1)
    counts = np.zeros((2, 7))
    truncations = 0
    for t in range(7000):
        a = t % 2
        s, _, terminated, truncated, _ = env.step(a)
        counts[a, s] += 1
        assert not terminated
        if truncated:
            truncations += 1
            s, _ = env.reset()
    np.testing.assert_array_equal(counts[1, :6], 0)  # solid always lands in the lower state
    np.testing.assert_allclose(counts[0, :6] / counts[0].sum(), 1 / 6, atol=0.03)
    assert counts[0, 6] == 0 and truncations == 1400


# --------------------------------------------------------------------------- sampled updates


def test_importance_ratio_of_bairds_actions():
    m = baird_mdp()
    assert opl.importance_ratio(m.pi[0], m.mu[0], 0) == 0.0  # pi never takes dashed
    assert opl.importance_ratio(m.pi[0], m.mu[0], 1) == pytest.approx(7.0)  # 1 / (1/7)
    with pytest.raises(ValueError, match="never takes"):
        opl.importance_ratio(np.array([0.5, 0.5]), np.array([1.0, 0.0]), 1)


def test_off_policy_td_update_by_hand():
    w, x, x_next = np.array([1.0, 2.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0])
    # delta = 0.5 + 0.9 * 2 - 1 = 1.3; step alpha * rho * delta * x = 0.1 * 7 * 1.3
    np.testing.assert_allclose(opl.off_policy_td_update(w, x, 0.5, x_next, 7.0, 0.9, 0.1), [1.91, 2.0])
    np.testing.assert_array_equal(opl.off_policy_td_update(w, x, 0.5, x_next, 0.0, 0.9, 0.1), w)
    np.testing.assert_array_equal(
        opl.off_policy_td_update(w, x, 0.5, x_next, 1.0, 0.9, 0.1),
        semi_gradient_td_update(w, x, 0.5, x_next, 0.9, 0.1, terminated=False),
    )


def test_tdc_and_gtd2_updates_by_hand():
    w, v = np.array([1.0, 0.0]), np.array([0.5, 1.0])
    x, x_next = np.array([1.0, 1.0]), np.array([0.0, 2.0])
    # delta = 1 + 0.5 * 0 - 1 = 0; x^T v = 1.5
    w_tdc, v_tdc = opl.tdc_update(w, v, x, 1.0, x_next, 2.0, 0.5, 0.1, 0.2)
    np.testing.assert_allclose(w_tdc, w + 0.1 * 2 * (0 * x - 0.5 * x_next * 1.5))  # [1, -0.3]
    np.testing.assert_allclose(v_tdc, v + 0.2 * 2 * (0 - 1.5) * x)  # [-0.1, 0.4]
    w_gtd2, v_gtd2 = opl.gtd2_update(w, v, x, 1.0, x_next, 2.0, 0.5, 0.1, 0.2)
    np.testing.assert_allclose(w_gtd2, w + 0.1 * 2 * (x - 0.5 * x_next) * 1.5)  # [1.3, 0]
    np.testing.assert_allclose(v_gtd2, v_tdc)


def _random_mdp(seed: int, S: int = 5, A: int = 3, d: int = 3) -> OffPolicyLinearTask:
    rng = np.random.default_rng(seed)
    P = rng.dirichlet(np.ones(S), size=(S, A))  # P[s, a, s']
    mu = rng.dirichlet(np.ones(A), size=S)
    pi = rng.dirichlet(np.ones(A), size=S)
    mdp = FiniteMDP(P, rng.normal(size=(S, A)), gamma=0.9)
    return OffPolicyLinearTask(mdp, rng.normal(size=(S, d)), pi, mu, rng.dirichlet(np.ones(S)))


def _average_sampled(task: OffPolicyLinearTask, update) -> np.ndarray:
    """sum over (s, a, s') of d_mu(s) mu(a|s) P(s'|s,a) * update(x, R[s, a], x', rho)."""
    total = 0.0
    P, R = task.mdp.P, task.mdp.R
    S, A, _ = P.shape
    for s in range(S):
        for a in range(A):
            rho = opl.importance_ratio(task.pi[s], task.mu[s], a)
            for s_next in range(S):
                p = task.d_mu[s] * task.mu[s, a] * P[s, a, s_next]
                total = total + p * np.asarray(update(task.X[s], R[s, a], task.X[s_next], rho))
    return total


def test_expected_td_is_the_average_of_sampled_td_and_equals_b_minus_aw():
    m = _random_mdp(0)
    w = np.array([0.3, -1.0, 2.0])
    avg = _average_sampled(m, lambda x, r, xn, rho: opl.off_policy_td_update(w, x, r, xn, rho, m.gamma, 0.1))
    np.testing.assert_allclose(opl.expected_td_update(w, m, 0.1), avg, rtol=1e-12)
    A, b = opl.td_matrices(m.X, m.d_mu, m.P_pi, m.r_pi, m.gamma)
    np.testing.assert_allclose(opl.expected_td_update(w, m, 0.1), w + 0.1 * (b - A @ w), rtol=1e-12)


@pytest.mark.parametrize(
    "sampled, expected",
    [(opl.tdc_update, opl.expected_tdc_update), (opl.gtd2_update, opl.expected_gtd2_update)],
)
def test_expected_gradient_td_is_the_average_of_the_sampled_updates(sampled, expected):
    m = _random_mdp(1)
    w, v = np.array([0.3, -1.0, 2.0]), np.array([1.0, 0.5, -0.5])
    avg = _average_sampled(m, lambda x, r, xn, rho: np.stack(sampled(w, v, x, r, xn, rho, m.gamma, 0.1, 0.2)))
    np.testing.assert_allclose(np.stack(expected(w, v, m, 0.1, 0.2)), avg, rtol=1e-12)


def test_expected_target_td_is_the_average_of_sampled_target_td():
    m = _random_mdp(2)
    w, w_targ = np.array([0.3, -1.0, 2.0]), np.array([1.0, 1.0, 0.0])
    avg = _average_sampled(
        m, lambda x, r, xn, rho: opl.target_td_update(w, w_targ, x, r, xn, rho, m.gamma, 0.1)
    )
    np.testing.assert_allclose(opl.expected_target_td_update(w, w_targ, m, 0.1), avg, rtol=1e-12)
    # with w_targ = w it is plain expected TD
    np.testing.assert_allclose(opl.expected_target_td_update(w, w, m, 0.1), opl.expected_td_update(w, m, 0.1))


def test_sampled_tdc_on_baird_averages_to_the_expected_update():
    """One step from fixed (w, v) at transitions drawn by the env-equivalent sampler."""
    m = baird_mdp()
    w, v = W0, np.linspace(-1, 1, 8)
    traj = opl.sample_transitions(m, 20000, seed=3)
    steps = [
        np.stack(opl.tdc_update(w, v, m.X[s], r, m.X[sn], rho, m.gamma, 0.005, 0.05))
        for s, r, sn, rho in opl.transitions(traj)
    ]
    mean, sem = np.mean(steps, axis=0), np.std(steps, axis=0) / np.sqrt(len(steps))
    exp = np.stack(opl.expected_tdc_update(w, v, m, 0.005, 0.05))
    assert np.all(np.abs(mean - exp) <= 5 * sem + 1e-12)


def test_dp_sweep_equals_expected_td_under_uniform_d_mu():
    m = baird_mdp()
    np.testing.assert_allclose(
        opl.semi_gradient_dp_sweep(W0, m.X, m.P_pi, m.r_pi, m.gamma, 0.01),
        opl.expected_td_update(W0, m, 0.01),
    )


# --------------------------------------------------------------------------- closed forms


def test_td_fixed_point_solves_aw_b_and_matches_lecture_01():
    m = _random_mdp(4)
    w = opl.off_policy_td_fixed_point(m.X, m.d_mu, m.P_pi, m.r_pi, m.gamma)
    A, b = opl.td_matrices(m.X, m.d_mu, m.P_pi, m.r_pi, m.gamma)
    np.testing.assert_allclose(A @ w, b, atol=1e-10)
    np.testing.assert_allclose(w, td_fixed_point(m.X, m.d_mu, m.P_pi, m.r_pi, m.gamma))


def test_bairds_td_fixed_points_are_the_weights_with_zero_value():
    m = baird_mdp()
    A, b = opl.td_matrices(m.X, m.d_mu, m.P_pi, m.r_pi, m.gamma)
    w_td = opl.off_policy_td_fixed_point(m.X, m.d_mu, m.P_pi, m.r_pi, m.gamma)
    np.testing.assert_allclose(w_td, 0.0, atol=1e-12)
    w_end = opl.fixed_point_from(W0, w_td, m.X)  # W0's null-space component: c (1,1,1,1,1,1,4,-2)
    np.testing.assert_allclose(w_end, 44 / 26 * np.array([1, 1, 1, 1, 1, 1, 4, -2.0]))
    np.testing.assert_allclose(A @ w_end, b, atol=1e-12)
    np.testing.assert_allclose(m.X @ w_end, 0.0, atol=1e-12)
    assert min(np.linalg.eigvals(A).real) < -0.1  # A is not positive (semi)definite: the triad


def test_projection_and_pbe_identities():
    m = _random_mdp(5)
    Pi = opl.projection_matrix(m.X, m.d_mu)
    np.testing.assert_allclose(Pi @ Pi, Pi, atol=1e-12)
    np.testing.assert_allclose(Pi @ m.X, m.X, atol=1e-12)
    w = np.array([1.0, -2.0, 0.5])
    delta_bar = opl.bellman_error(w, m.X, m.P_pi, m.r_pi, m.gamma)
    # S&B eq. 11.26: PBE = (X^T D delta)^T (X^T D X)^{-1} (X^T D delta)
    g = m.X.T @ (m.d_mu * delta_bar)
    pbe_book = g @ np.linalg.solve(m.X.T * m.d_mu @ m.X, g)
    assert opl.rmspbe(w, m.X, m.d_mu, m.P_pi, m.r_pi, m.gamma) ** 2 == pytest.approx(pbe_book, rel=1e-10)
    # Baird's features represent every value function: Pi = I and the PBE is the BE
    b = baird_mdp()
    np.testing.assert_allclose(opl.projection_matrix(b.X, b.d_mu), np.eye(7), atol=1e-12)
    # at W0: v = 3 (upper), 12 (lower); B v = 0.99 * 12 everywhere
    np.testing.assert_allclose(
        opl.projected_bellman_error(W0, b.X, b.d_mu, b.P_pi, b.r_pi, b.gamma),
        [8.88] * 6 + [-0.12],
        atol=1e-12,
    )
    assert opl.rmsve(W0, b.X, b.d_mu, b.v_pi) == pytest.approx(np.sqrt((6 * 9 + 144) / 7))
    with pytest.raises(ValueError, match="shapes disagree"):
        opl.projected_bellman_error(np.ones(7), b.X, b.d_mu, b.P_pi, b.r_pi, b.gamma)


def test_emphatic_weights_on_baird():
    m = baird_mdp()
    f = opl.emphatic_weights(m.d_mu, m.P_pi, m.gamma, np.ones(7))
    np.testing.assert_allclose(f, m.d_mu + m.gamma * m.P_pi.T @ f)  # the defining recursion
    np.testing.assert_allclose(f[:6], 1 / 7)  # nothing leads to an upper state under pi
    assert f[6] == pytest.approx((1 + 6 * 0.99) / (7 * 0.01))  # f_7 = 1/7 + gamma (6/7 + f_7)
    A_etd = m.X.T * f @ (m.X - m.gamma * m.P_pi @ m.X)
    assert min(np.linalg.eigvalsh((A_etd + A_etd.T) / 2)) > -1e-12  # positive semidefinite


def test_fitted_value_iteration_on_tsitsiklis_van_roy_diverges():
    m = tsitsiklis_van_roy_mdp(epsilon=0.01, gamma=0.99)
    # argmin_w (w - 2 gamma w_k)^2 + (2 w - 2 (1 - eps) gamma w_k)^2 = (6 - 4 eps) / 5 gamma w_k
    np.testing.assert_allclose(opl.fitted_value_iteration_map(m), [[(6 - 0.04) / 5 * 0.99]])


def test_target_network_outer_map_matches_the_iteration():
    m = baird_mdp()
    ws = opl.expected_target_network_td(m, W0, 0.01, K=7, n_sweeps=21)
    M = opl.target_network_outer_map(m, 0.01, 7)
    np.testing.assert_allclose(ws[21], np.linalg.matrix_power(M, 3) @ W0, rtol=1e-10)
    np.testing.assert_allclose(
        opl.target_network_outer_map(m, 0.01, 1),
        np.eye(8) - 0.01 * opl.td_matrices(m.X, m.d_mu, m.P_pi, m.r_pi, m.gamma)[0],
    )


# --------------------------------------------------------------------------- behaviour


def test_semi_gradient_dp_diverges_on_baird_and_tabular_converges():
    m = baird_mdp()
    ws = opl.iterate(lambda w: opl.semi_gradient_dp_sweep(w, m.X, m.P_pi, m.r_pi, m.gamma, 0.01), W0, 1000)
    assert np.linalg.norm(ws[-1]) > 10 * np.linalg.norm(W0)
    t = tabular_baird_mdp()
    A, _ = opl.td_matrices(t.X, t.d_mu, t.P_pi, t.r_pi, t.gamma)
    assert max(abs(np.linalg.eigvals(np.eye(7) - 0.01 * A))) < 1


def test_expected_tdc_drives_the_pbe_down_on_baird():
    m = baird_mdp()
    ws = opl.expected_gradient_td(m, W0, 0.005, 0.05, 1000)
    errs = [opl.rmspbe(w, m.X, m.d_mu, m.P_pi, m.r_pi, m.gamma) for w in (ws[0], ws[-1])]
    assert errs[0] > 8 and errs[1] < 0.01


def test_sample_transitions_ratios_and_on_policy():
    m = baird_mdp()
    traj = opl.sample_transitions(m, 700, seed=0)
    np.testing.assert_array_equal(traj["rho"], np.where(traj["a"] == 1, 7.0, 0.0))
    np.testing.assert_array_equal(traj["s_next"][traj["a"] == 1], LOWER)
    on = opl.sample_transitions(m, 50, seed=0, policy=m.mu)
    np.testing.assert_array_equal(on["rho"], 1.0)
    with pytest.raises(ValueError, match="continuing"):
        opl.sample_transitions(tsitsiklis_van_roy_mdp(), 100, seed=0)
