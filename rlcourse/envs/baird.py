"""Baird's counterexample (Baird 1995; Sutton & Barto 2018, section 11.2, Figure 11.1).

Seven states, two actions, reward 0 everywhere, so the true value of every policy is 0
and a linear value function with 8 features can represent it exactly. Yet semi-gradient
TD and DP, trained off-policy on these features, send the weights to infinity: the
three elements of the deadly triad (function approximation, bootstrapping, off-policy
training) together, and nothing else.

- States 0..5 are the *upper* states, state 6 is the *lower* state.
- The *dashed* action (0) moves to one of the six upper states, uniformly at random;
  the *solid* action (1) moves to the lower state. Both from every state.
- The behaviour policy mu takes dashed with probability 6/7 and solid with 1/7, so the
  next state is uniform over all seven and the behaviour distribution d_mu is uniform.
- The target policy pi always takes solid.
- Features: upper state i has x(i) = 2 e_i + e_8, the lower state x = e_7 + 2 e_8
  (e_k the k-th unit vector of R^8, numbered from 1 as in the book).

Two interfaces: :class:`BairdEnv`, a Gymnasium env to sample from, and
:func:`baird_mdp`, the exact matrices for expected updates and closed forms (an
:class:`OffPolicyLinearTask`: the MDP, the features and the two policies). Both come
from the same constants below. :func:`tsitsiklis_van_roy_mdp` is the book's second
counterexample (S&B Example 11.1), used to show what a target network cannot fix.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import gymnasium as gym
import numpy as np

from rlcourse.envs.finite_mdp import FiniteMDP

N_STATES = 7
N_UPPER = 6
LOWER = 6  # index of the lower state
DASHED, SOLID = 0, 1
GAMMA = 0.99
W0 = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 10.0, 1.0])  # S&B Figure 11.2's start


def baird_features() -> np.ndarray:
    """The feature matrix X, one row x(s) per state, shape ``(7, 8)``.

    >>> baird_features()[0], baird_features()[6]
    (array([2., 0., 0., 0., 0., 0., 0., 1.]), array([0., 0., 0., 0., 0., 0., 1., 2.]))
    """
    X = np.zeros((N_STATES, 8))
    for i in range(N_UPPER):
        X[i, i], X[i, 7] = 2.0, 1.0
    X[LOWER, 6], X[LOWER, 7] = 1.0, 2.0
    return X


def baird_transitions() -> np.ndarray:
    """P[s, a, s'] = Pr(S' = s' | S = s, A = a), shape ``(7, 2, 7)``."""
    P = np.zeros((N_STATES, 2, N_STATES))
    P[:, DASHED, :N_UPPER] = 1.0 / N_UPPER
    P[:, SOLID, LOWER] = 1.0
    return P


def behaviour_policy() -> np.ndarray:
    """mu(a | s), shape ``(7, 2)``: dashed 6/7, solid 1/7 in every state."""
    return np.tile([6 / 7, 1 / 7], (N_STATES, 1))


def target_policy() -> np.ndarray:
    """pi(a | s), shape ``(7, 2)``: always solid."""
    return np.tile([0.0, 1.0], (N_STATES, 1))


@dataclass(frozen=True)
class OffPolicyLinearTask:
    """Off-policy prediction with linear features: the model behind expected updates and
    closed-form solutions (S&B chapter 11).

    A finite MDP, the features of a linear value function v(s, w) = w^T x(s), the target
    policy pi whose values are wanted, the behaviour policy mu that generates the data,
    and the distribution d_mu of the states that are updated. The matrices the lecture
    uses (P_pi, P_mu, r_pi, v_pi) are computed once, on first use, and read-only.

    Attributes:
        mdp: the environment: transitions P[s, a, s'], expected rewards R[s, a], gamma.
        X: features, one row x(s) per state, shape ``(S, d)``.
        pi: target policy pi(a | s), shape ``(S, A)``.
        mu: behaviour policy mu(a | s), shape ``(S, A)``.
        d_mu: the distribution of the states that are updated, shape ``(S,)``; for
            sampled training, the behaviour policy's state distribution.
    """

    mdp: FiniteMDP
    X: np.ndarray
    pi: np.ndarray
    mu: np.ndarray
    d_mu: np.ndarray

    def __post_init__(self) -> None:
        S, A = self.mdp.n_states, self.mdp.n_actions
        for name, shape in (("pi", (S, A)), ("mu", (S, A)), ("d_mu", (S,))):
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must have shape {shape}; got {getattr(self, name).shape}")
        if self.X.ndim != 2 or self.X.shape[0] != S:
            raise ValueError(f"X must have one row per state, shape ({S}, d); got {self.X.shape}")
        for name in ("pi", "mu"):
            if np.any(getattr(self, name) < 0) or not np.allclose(getattr(self, name).sum(axis=1), 1.0):
                raise ValueError(f"each row of {name} must be a distribution over actions")
        if not np.isclose(self.d_mu.sum(), 1.0) or np.any(self.d_mu < 0):
            raise ValueError("d_mu must be a distribution over states")

    @property
    def gamma(self) -> float:
        """The discount factor of the MDP."""
        return self.mdp.gamma

    # Cached: the expected updates read these matrices at every sweep, and they never change.
    @cached_property
    def P_pi(self) -> np.ndarray:
        """The state-transition matrix under the target policy, P_pi[s, s'], shape ``(S, S)``."""
        return _read_only(self.mdp.P_pi(self.pi))

    @cached_property
    def P_mu(self) -> np.ndarray:
        """The state-transition matrix under the behaviour policy, shape ``(S, S)``."""
        return _read_only(self.mdp.P_pi(self.mu))

    @cached_property
    def r_pi(self) -> np.ndarray:
        """r_pi[s] = sum_a pi(a | s) R[s, a], the expected reward under pi, shape ``(S,)``."""
        return _read_only(self.mdp.r_pi(self.pi))

    @cached_property
    def v_pi(self) -> np.ndarray:
        """The true values of pi: v = (I - gamma P_pi)^{-1} r_pi, shape ``(S,)``."""
        return _read_only(self.mdp.v_pi(self.pi))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False  # a cached matrix is shared by every caller: nobody may change it
    return a


def baird_mdp(gamma: float = GAMMA) -> OffPolicyLinearTask:
    """Baird's counterexample as matrices; d_mu is uniform (the stationary distribution of
    the behaviour policy: from every state the next state is uniform over all seven)."""
    return OffPolicyLinearTask(
        mdp=FiniteMDP(P=baird_transitions(), R=np.zeros((N_STATES, 2)), gamma=gamma),
        X=baird_features(),
        pi=target_policy(),
        mu=behaviour_policy(),
        d_mu=np.full(N_STATES, 1.0 / N_STATES),
    )


def tabular_baird_mdp(gamma: float = GAMMA) -> OffPolicyLinearTask:
    """Baird's MDP with one-hot (tabular) features X = I: no function approximation."""
    return dataclasses.replace(baird_mdp(gamma), X=np.eye(N_STATES))


def tsitsiklis_van_roy_mdp(epsilon: float = 0.01, gamma: float = 0.99) -> OffPolicyLinearTask:
    """Tsitsiklis and Van Roy's counterexample (1997; S&B Example 11.1).

    Two states with one feature, v(s1) = w and v(s2) = 2 w. From s1 the only action
    leads to s2; from s2 it stays with probability 1 - epsilon and terminates
    otherwise. Reward 0, so v = 0. Both states are weighted equally (d = (1/2, 1/2)),
    not by how often they are visited. Even the *exact* least-squares fit of the
    target at every iteration (a target network frozen until convergence) diverges
    when gamma > 5 / (6 - 4 epsilon).
    """
    P = np.array([[[0.0, 1.0]], [[0.0, 1.0 - epsilon]]])  # P[s, a, s'], one action
    one = np.ones((2, 1))
    mdp = FiniteMDP(P, R=np.zeros((2, 1)), gamma=gamma)
    return OffPolicyLinearTask(mdp, X=np.array([[1.0], [2.0]]), pi=one, mu=one, d_mu=np.array([0.5, 0.5]))


class BairdEnv(gym.Env):
    """Baird's counterexample (S&B section 11.2) as a Gymnasium environment.

    ## Description
    Seven states: six upper ones (0..5) and a lower one (6). From every state the
    dashed action jumps to an upper state chosen uniformly, the solid action to the
    lower state. There is nothing to gain (all rewards are 0); the env exists to
    sample transitions for off-policy evaluation of the "always solid" policy while
    following the behaviour policy (dashed 6/7, solid 1/7). The features x(s) are
    not part of the observation: take them from :func:`baird_features`.

    ## Action Space
    ``Discrete(2)``: 0 = dashed (to a uniformly chosen upper state), 1 = solid (to the
    lower state).

    ## Observation Space
    ``Discrete(7)``: the index of the current state; 0..5 upper, 6 lower.

    ## Rewards
    0 on every transition.

    ## Starting State
    Uniform over the seven states, which is the behaviour policy's stationary
    distribution d_mu: a sampled trajectory is in its steady state from the first step.

    ## Episode End
    Never: this is a continuing task, so ``terminated`` is always False (there is no
    terminal state whose value would be 0) and the env itself never truncates either.
    To cut a run into pieces, wrap it in ``gymnasium.wrappers.TimeLimit``; its
    ``truncated=True`` says only that we stopped looking, and a learner must still
    bootstrap from the last state.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Discrete(N_STATES)
        self.action_space = gym.spaces.Discrete(2)
        self._s = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[int, dict]:
        super().reset(seed=seed)
        self._s = int(self.np_random.integers(N_STATES))
        return self._s, {}

    def step(self, action: int) -> tuple[int, float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 (dashed) or 1 (solid); got {action!r}")
        if action == DASHED:
            self._s = int(self.np_random.integers(N_UPPER))
        else:
            self._s = LOWER
        return self._s, 0.0, False, False, {}
