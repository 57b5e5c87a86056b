"""The 1000-state random walk (Sutton & Barto 2018, Example 9.1), with its exact solution.

States are numbered 1..1000 and every episode starts in state 500. Each step jumps to
one of the 100 states on the left or the 100 states on the right, all 200 equally
likely. A jump past state 1 ends the episode with reward -1, a jump past state 1000
ends it with reward +1; every other step gives 0. There are no decisions (one action)
and gamma = 1, so this is a prediction problem: learn v_pi.

Two interfaces share one transition function (:func:`step_states`):

- :class:`RandomWalkEnv`, a Gymnasium env, for code written against ``env.step``;
- :func:`sample_episodes`, which simulates many episodes at once with numpy, for the
  experiments of lecture 01 (tens of thousands of episodes in a second).

The model (:func:`transition_model`, as a :class:`~rlcourse.envs.finite_mdp.FiniteMDP`:
:func:`random_walk_mdp`) gives the exact values v_pi (:func:`true_values`) and the
on-policy distribution d_pi (:func:`on_policy_distribution`) by linear solves.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np

from rlcourse.envs.finite_mdp import FiniteMDP

N_STATES = 1000
START_STATE = 500
MAX_JUMP = 100
TERMINAL = 0  # the index used for "the episode has ended" in padded arrays
GAMMA = 1.0


def step_states(
    s: np.ndarray, jump: np.ndarray, n_states: int = N_STATES
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Apply signed jumps to states: the random walk's dynamics, vectorised.

    Args:
        s: current states in 1..n_states, any shape.
        jump: signed jump sizes in {-MAX_JUMP..-1, 1..MAX_JUMP}, same shape as ``s``.
        n_states: number of non-terminal states.

    Returns:
        ``(s_next, r, terminated)``: the next states (``TERMINAL`` = 0 where the walk left
        the chain), the rewards (-1 off the left end, +1 off the right end, 0 otherwise)
        and the termination flags.

    >>> s_next, r, terminated = step_states(np.array([5, 5, 998]), np.array([-5, 3, 3]))
    >>> s_next, r, terminated
    (array([0, 8, 0]), array([-1.,  0.,  1.]), array([ True, False,  True]))
    """
    s_next = np.asarray(s) + np.asarray(jump)
    left, right = s_next < 1, s_next > n_states
    r = right.astype(np.float64) - left.astype(np.float64)
    terminated = left | right
    return np.where(terminated, TERMINAL, s_next), r, terminated


def sample_jumps(rng: np.random.Generator, size: int | tuple[int, ...]) -> np.ndarray:
    """Draw signed jumps: a size uniform in 1..MAX_JUMP, a direction left or right."""
    k = rng.integers(1, MAX_JUMP + 1, size=size)
    sign = rng.integers(0, 2, size=size) * 2 - 1
    return k * sign


class RandomWalkEnv(gym.Env):
    """The 1000-state random walk of Sutton & Barto (2018), Example 9.1.

    ## Description
    A walk on the states 1..1000 that starts in the middle (state 500) and moves by
    random jumps until it falls off either end. It is the standard testbed for value
    prediction with function approximation (S&B chapter 9).

    ## Action Space
    ``Discrete(1)``: there is nothing to decide; the only action 0 means "take a step".

    ## Observation Space
    ``Discrete(1001)``: the current state s in 1..1000, or 0 for the terminal state
    (observed only when the episode ends; its value is 0 by definition).

    ## Transition
    From s the walk jumps to s + k or s - k with k uniform in 1..100, each of the 200
    jumps with probability 1/200. Near an edge the probability of the missing
    neighbours goes to terminating on that side.

    ## Rewards
    -1 for jumping off the left end (below state 1), +1 for jumping off the right end
    (past state 1000), 0 for every other step. With gamma = 1, v_pi(s) is the
    probability of leaving on the right minus that of leaving on the left.

    ## Starting State
    Always state 500.

    ## Episode End
    ``terminated`` is True when the walk leaves the chain. There is no time limit, so
    ``truncated`` is always False (wrap the env in ``gymnasium.wrappers.TimeLimit`` to
    add one). Episodes last about 83 steps on average (the exact mean is 83.15).
    """

    metadata = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Discrete(N_STATES + 1)
        self.action_space = gym.spaces.Discrete(1)
        self._s: int | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        super().reset(seed=seed)
        self._s = START_STATE
        return self._s, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        if self._s is None or self._s == TERMINAL:
            raise RuntimeError("call reset() before step(), and again after the episode ends")
        if not self.action_space.contains(action):
            raise ValueError(f"the only action is 0; got {action!r}")
        jump = sample_jumps(self.np_random, size=1)
        s_next, r, terminated = step_states(np.array([self._s]), jump)
        self._s = int(s_next[0])
        return self._s, float(r[0]), bool(terminated[0]), False, {}


def sample_episodes(
    rng: np.random.Generator, n_episodes: int, max_steps: int = 100_000
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate ``n_episodes`` independent episodes at once.

    Args:
        rng: the random generator (e.g. from :func:`rlcourse.blocks.seeding.seed_everything`).
        n_episodes: number of episodes.
        max_steps: safety cap on the length of the longest episode (never reached in
            practice; an episode that long is astronomically unlikely).

    Returns:
        ``(states, rewards)``, zero-padded to the longest episode, length T_max:

        - ``states``, int, shape ``(n_episodes, T_max + 1)``: S_0, S_1, ..., with
          ``TERMINAL`` (0) from the end of each episode on. Every row ends in 0.
        - ``rewards``, float, shape ``(n_episodes, T_max)``: R_1, R_2, ..., 0 after the end.

        Episode i lasts ``T_i = (states[i] != 0).sum()`` steps. Indexing a feature matrix
        whose row 0 is all zeros with ``states`` gives x(terminal) = 0 for free.
    """
    if n_episodes <= 0:
        raise ValueError(f"n_episodes must be positive; got {n_episodes}")
    s = np.full(n_episodes, START_STATE)
    states, rewards = [s], []
    while np.any(s != TERMINAL):
        if len(rewards) >= max_steps:
            raise RuntimeError(f"an episode ran past max_steps={max_steps}")
        s_next, r, _ = step_states(s, sample_jumps(rng, n_episodes))
        alive = s != TERMINAL
        s = np.where(alive, s_next, TERMINAL)
        states.append(s)
        rewards.append(np.where(alive, r, 0.0))
    # The loop stops one step after the last episode ended, so every row ends in 0.
    return np.stack(states, axis=1), np.stack(rewards, axis=1)


def transition_model(n_states: int = N_STATES) -> tuple[np.ndarray, np.ndarray]:
    """The exact model restricted to the non-terminal states 1..n_states.

    Returns:
        ``(P, r)``: ``P[i, j]`` is the probability of moving from state i + 1 to state
        j + 1 (rows sum to less than 1 near the edges; the rest is termination), and
        ``r[i]`` is the expected reward of one step from state i + 1.
    """
    s = np.arange(1, n_states + 1)
    jumps = np.concatenate([-np.arange(1, MAX_JUMP + 1), np.arange(1, MAX_JUMP + 1)])
    s_next, r_all, terminated = step_states(s[:, None], jumps[None, :], n_states)
    P = np.zeros((n_states, n_states))
    rows = np.broadcast_to(s[:, None] - 1, s_next.shape)
    np.add.at(P, (rows[~terminated], s_next[~terminated] - 1), 1.0 / len(jumps))
    return P, r_all.mean(axis=1)


def random_walk_mdp(n_states: int = N_STATES) -> FiniteMDP:
    """The random walk as a :class:`FiniteMDP` with one action: state i + 1 is index i.

    P[i, 0, j] and R[i, 0] are :func:`transition_model`'s; every episode starts in
    ``START_STATE``. The only policy is "take the step", ``np.ones((n_states, 1))``.
    """
    P, r = transition_model(n_states)
    mu0 = np.zeros(n_states)
    mu0[START_STATE - 1] = 1.0
    return FiniteMDP(P=P[:, None, :], R=r[:, None], gamma=GAMMA, mu0=mu0)


def _the_policy(n_states: int) -> np.ndarray:
    return np.ones((n_states, 1))  # one action, always taken


def true_values(n_states: int = N_STATES) -> np.ndarray:
    """v_pi(s) for s = 1..n_states, from the Bellman equation v = r + gamma P v (a linear solve).

    Returns:
        An array of shape ``(n_states,)``; entry i is v_pi(i + 1).
    """
    return random_walk_mdp(n_states).v_pi(_the_policy(n_states))


def true_values_dp(n_states: int = N_STATES, tol: float = 1e-12) -> np.ndarray:
    """v_pi by iterative policy evaluation (S&B section 4.1): sweep v <- r + gamma P v.

    The same values as :func:`true_values`, the way the book computes them; slower.
    """
    P, r = transition_model(n_states)
    v = np.zeros(n_states)
    while True:
        v_new = r + GAMMA * P @ v
        if np.max(np.abs(v_new - v)) < tol:
            return v_new
        v = v_new


def on_policy_distribution(n_states: int = N_STATES) -> np.ndarray:
    """d_pi(s): the fraction of time spent in s (S&B eq. 9.2-9.3, their mu), for s = 1..n_states.

    The expected number of visits eta solves eta(s) = h(s) + sum_s' eta(s') P(s|s'),
    with h the start distribution (all mass on state 500); d_pi = eta / sum(eta).
    """
    return random_walk_mdp(n_states).state_distribution(_the_policy(n_states))


def episode_batches(
    rng: np.random.Generator, n_runs: int, n_episodes: int, chunk: int = 1000
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield episode k of each of ``n_runs`` independent runs, for k = 0..n_episodes-1.

    Each item is ``(states, rewards)`` as from :func:`sample_episodes` with
    ``n_episodes=n_runs`` (row i belongs to run i), trimmed to the longest of the
    ``n_runs`` episodes. Episodes are simulated ``chunk`` per run at a time, which is much
    faster than simulating each batch on its own.
    """
    for start in range(0, n_episodes, chunk):
        k = min(chunk, n_episodes - start)
        states, rewards = sample_episodes(rng, k * n_runs)
        lengths = (states != TERMINAL).sum(axis=1).reshape(k, n_runs)
        for j in range(k):
            T = lengths[j].max()
            rows = slice(j * n_runs, (j + 1) * n_runs)
            yield states[rows, : T + 1], rewards[rows, :T]
