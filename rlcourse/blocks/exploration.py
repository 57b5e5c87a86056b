"""Epsilon-greedy action selection: the one home of it for every value-based learner.

With probability epsilon the action is uniform over all actions; otherwise it is greedy,
with ties broken uniformly at random (Sutton & Barto 2018, section 2.2). So each greedy
action of a state has probability (1 - epsilon) / |argmax| + epsilon / |A| and every
other action epsilon / |A|.

Breaking ties at random matters where values start equal (tables and linear weights
initialised to 0); a network's float outputs almost never tie, and a unique greedy
action draws no random number.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def epsilon_greedy(
    q: np.ndarray | Callable[[], np.ndarray],
    epsilon: float,
    rng: np.random.Generator,
    random_action: Callable[[], int] | None = None,
) -> int | np.ndarray:
    """An epsilon-greedy action for one vector of action values, or one per row.

    Args:
        q: the action values q(s, .), shape ``(A,)``; or one row per state, ``(B, A)``; or,
            for one state, a function that returns the ``(A,)`` values, called only when
            the action is greedy (so that a network's forward pass is skipped for random
            actions; ``random_action`` is then needed).
        epsilon: the probability of a uniformly random action, in [0, 1].
        rng: the generator of every random choice.
        random_action: draws the exploring action for one state, e.g. an env's
            ``action_space.sample`` (its own seeded generator); by default
            ``rng.integers(A)``.

    Returns:
        An ``int`` for one state; an ``int64`` array of shape ``(B,)`` for rows.

    How the generator is used (a fixed seed gives the same actions): for one state, one
    uniform draw decides whether to explore, and only when ``epsilon > 0``; then one
    integer picks the random action, or a greedy one among several tied ones. Rows draw
    in bulk instead: a tie-breaking key per entry, one uniform per row, one integer per
    row, whatever ``epsilon`` is.

    >>> rng = np.random.default_rng(0)
    >>> epsilon_greedy(np.array([0.0, 2.0, 1.0]), 0.0, rng)
    1
    >>> epsilon_greedy(np.array([[0.0, 2.0], [3.0, 1.0]]), 0.0, rng).tolist()
    [1, 0]
    """
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1]; got {epsilon}")
    if callable(q) or np.ndim(q) == 1:
        if callable(q) and random_action is None:
            raise ValueError("q as a function needs random_action: A is not known before q is computed")
        if epsilon > 0 and rng.random() < epsilon:
            return int(rng.integers(len(q)) if random_action is None else random_action())
        q = np.asarray(q() if callable(q) else q)
        best = np.flatnonzero(q == q.max())
        # One greedy action: no draw (this runs at every step of a learner).
        return int(best[0]) if len(best) == 1 else int(best[rng.integers(len(best))])
    q = np.asarray(q)
    if q.ndim != 2:
        raise ValueError(f"q must have shape (A,) or (B, A); got {q.shape}")
    if random_action is not None:
        raise ValueError("random_action draws one action; rows draw theirs from rng")
    n_rows, n_actions = q.shape
    # Random keys on the tied maxima (-1 elsewhere): the argmax is a uniform tied action.
    keys = np.where(q == q.max(axis=1, keepdims=True), rng.random(q.shape), -1.0)
    greedy = keys.argmax(axis=1)
    explore = rng.random(n_rows) < epsilon
    return np.where(explore, rng.integers(n_actions, size=n_rows), greedy)
