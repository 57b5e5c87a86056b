"""Maximization bias: Sutton & Barto (2018), Example 6.7 and Figure 6.5, vectorised over runs.

The MDP: every episode starts in A, which has two actions. ``right`` ends the episode
with reward 0. ``left`` moves to B with reward 0; B has many actions (10 here), each of
which ends the episode with a reward drawn from N(-0.1, 1). Going left is worse in
expectation (-0.1 < 0), so the optimal policy always goes right and an epsilon-greedy
agent with epsilon = 0.1 goes left only when it explores: 5% of the time.

Q-learning bootstraps from max_b Q(B, b). Each Q(B, b) is an unbiased but noisy estimate
of -0.1, and the maximum of noisy estimates is biased upwards: early on max_b Q(B, b) > 0,
so left looks better than right. Double Q-learning keeps two tables; one picks
argmax_b Q1(B, b), the other scores it, Q2(B, argmax_b Q1(B, b)), an unbiased estimate.

Every run is one row of the Q arrays, so ``n_runs`` runs advance together, one episode
per step of the loop: 10,000 runs of 300 episodes take about a second.
"""

from __future__ import annotations

import numpy as np

from rlcourse.blocks.exploration import epsilon_greedy

LEFT, RIGHT = 0, 1


def left_fraction(
    double: bool,
    n_runs: int = 10_000,
    n_episodes: int = 300,
    n_b_actions: int = 10,
    alpha: float = 0.1,
    eps: float = 0.1,
    gamma: float = 1.0,
    seed: int = 0,
) -> np.ndarray:
    """The fraction of runs that go left from A in each episode (S&B Figure 6.5).

    Args:
        double: Double Q-learning (True) or Q-learning (False).
        n_runs: independent runs averaged over (S&B: 10,000).
        n_episodes: episodes per run (S&B: 300).
        n_b_actions: the number of actions in B.
        alpha: step size (S&B: 0.1).
        eps: exploration rate of the epsilon-greedy behaviour (S&B: 0.1).
        gamma: discount (S&B: 1, an undiscounted episodic task).
        seed: seeds the generator of all runs.

    Returns:
        Shape ``(n_episodes,)``: entry k is the fraction of runs whose episode k went left.
    """
    if n_runs < 1 or n_episodes < 1 or n_b_actions < 1:
        raise ValueError("n_runs, n_episodes and n_b_actions must be >= 1")
    rng = np.random.default_rng(seed)
    rows = np.arange(n_runs)
    # Two tables for Double Q-learning; Q-learning uses only the first.
    q_a = np.zeros((2, n_runs, 2))
    q_b = np.zeros((2, n_runs, n_b_actions))
    went_left = np.zeros(n_episodes)
    for k in range(n_episodes):
        behaviour_a = q_a[0] + q_a[1] if double else q_a[0]  # Double Q acts on Q1 + Q2
        a = epsilon_greedy(behaviour_a, eps, rng)  # one row per run, ties broken at random
        left = a == LEFT
        went_left[k] = left.mean()
        # Which table each run updates this episode (Double Q: a fair coin; Q-learning: 0).
        i = rng.integers(2, size=n_runs) if double else np.zeros(n_runs, dtype=np.int64)
        j = 1 - i if double else i  # the table that evaluates the bootstrap action

        # Step from A (reward 0). right ends the episode; left bootstraps from B.
        if double:  # Q_i(B, argmax_b Q_i(B, b)) scored by Q_j: van Hasselt 2010
            b_star = q_b[i, rows].argmax(axis=1)
            v_b = q_b[j, rows, b_star]
        else:  # max_b Q(B, b): the maximum of noisy estimates, biased upwards
            v_b = q_b[0].max(axis=1)
        target = np.where(left, gamma * v_b, 0.0)
        q_a[i, rows, a] += alpha * (target - q_a[i, rows, a])

        # Step from B (only for runs that went left): reward ~ N(-0.1, 1), then terminal.
        behaviour_b = q_b[0] + q_b[1] if double else q_b[0]
        b = epsilon_greedy(behaviour_b, eps, rng)
        r = rng.normal(-0.1, 1.0, size=n_runs)
        step = np.where(left, alpha * (r - q_b[i, rows, b]), 0.0)
        q_b[i, rows, b] += step
    return went_left
