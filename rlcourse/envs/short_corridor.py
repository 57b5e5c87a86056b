"""The short corridor with switched actions (Sutton & Barto 2018, Example 13.1).

Three non-terminal states in a row and a goal to the right of the third; reward -1 per
step, gamma = 1. The actions are left (0) and right (1), except that in the second
state they are switched (right moves left, left moves right). Right in the third state
reaches the goal. Left in the first state bumps into the wall and stays.

The point of the example is state aliasing: all three states look the same to the
policy (:func:`short_corridor_features`), so the policy is "right with probability p"
everywhere, and the best such policy is stochastic. Solving the three Bellman
equations by hand gives J(p) = -2 (2 - p) / (p (1 - p)), maximal at p = 2 - sqrt(2),
about 0.59, with J = -(6 + 4 sqrt(2)), about -11.6: the book's numbers.
"""

from __future__ import annotations

import numpy as np

from rlcourse.envs.finite_mdp import FiniteMDP

LEFT, RIGHT = 0, 1


def short_corridor() -> FiniteMDP:
    """The short corridor as a :class:`FiniteMDP`: 3 states, 2 actions, always starting in state 0.

    >>> mdp = short_corridor()
    >>> mdp.v_pi(np.tile([0.5, 0.5], (3, 1))).round(10)  # p = 1/2: J = -2 * 1.5 / 0.25 = -12
    array([-12., -10.,  -6.])
    """
    P = np.zeros((3, 2, 3))
    P[0, LEFT, 0], P[0, RIGHT, 1] = 1.0, 1.0
    P[1, LEFT, 2], P[1, RIGHT, 0] = 1.0, 1.0  # switched
    P[2, LEFT, 1] = 1.0  # P[2, RIGHT] = 0: the episode ends
    return FiniteMDP(P=P, R=-np.ones((3, 2)), gamma=1.0, mu0=np.array([1.0, 0.0, 0.0]))


def short_corridor_features() -> np.ndarray:
    """Policy features X[s, a] under which every state looks the same, shape ``(3, 2, 2)``.

    x(s, right) = (1, 0) and x(s, left) = (0, 1) in every state: with theta = (log p,
    log(1 - p)) the linear softmax goes right with probability p everywhere.
    """
    X = np.zeros((3, 2, 2))
    X[:, RIGHT, 0], X[:, LEFT, 1] = 1.0, 1.0
    return X
