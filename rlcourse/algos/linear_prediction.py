"""Prediction with linear function approximation: v(s, w) = w^T x(s), so grad v = x(s).

Sutton & Barto (2018), chapters 9 and 12.
"""

from __future__ import annotations

import numpy as np


def semi_gradient_td_update(
    w: np.ndarray,
    x: np.ndarray,
    r: float,
    x_next: np.ndarray,
    gamma: float,
    alpha: float,
    terminated: bool,
) -> np.ndarray:
    """One semi-gradient TD(0) step for a linear value function.

    w <- w + alpha * (r + gamma * v(s', w) - v(s, w)) * x(s), with v(s', w) = 0 when s' is
    terminal. "Semi" because the target r + gamma * v(s', w) also depends on w, yet we do
    not differentiate through it.

    Args:
        w: weights, shape ``(d,)``.
        x: features of s, shape ``(d,)``.
        r: reward R_{t+1}.
        x_next: features of s', shape ``(d,)`` (ignored when ``terminated``).
        gamma: discount factor.
        alpha: step size.
        terminated: whether s' is terminal (then there is nothing to bootstrap from).

    Returns:
        The new weights (a new array; ``w`` is not modified).

    >>> semi_gradient_td_update(np.zeros(2), np.array([1.0, 0.0]), 1.0,
    ...                         np.array([0.0, 1.0]), gamma=0.9, alpha=0.5, terminated=False)
    array([0.5, 0. ])
    """
    v_next = 0.0 if terminated else float(w @ x_next)
    delta = r + gamma * v_next - float(w @ x)
    return w + alpha * delta * x


def td_lambda_update(
    w: np.ndarray,
    e: np.ndarray,
    x: np.ndarray,
    r: float,
    x_next: np.ndarray,
    gamma: float,
    lam: float,
    alpha: float,
    terminated: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """One step of backward-view TD(lambda) with an accumulating eligibility trace.

    E_t = gamma * lam * E_{t-1} + grad v(S_t, w)   (= x(S_t) for a linear v)
    delta_t = R_{t+1} + gamma * v(S_{t+1}, w) - v(S_t, w)   (v(terminal) = 0)
    w <- w + alpha * delta_t * E_t

    Args:
        w: weights, shape ``(d,)``.
        e: the trace E_{t-1}, shape ``(d,)``; zeros at the start of an episode.
        x: features of S_t, shape ``(d,)``.
        r: reward R_{t+1}.
        x_next: features of S_{t+1}, shape ``(d,)`` (ignored when ``terminated``).
        gamma: discount factor.
        lam: trace-decay parameter lambda in [0, 1].
        alpha: step size.
        terminated: whether S_{t+1} is terminal.

    Returns:
        ``(w_new, e_new)``: the updated weights and the trace E_t (new arrays).
    """
    e_new = gamma * lam * e + x
    v_next = 0.0 if terminated else float(w @ x_next)
    delta = r + gamma * v_next - float(w @ x)
    return w + alpha * delta * e_new, e_new
