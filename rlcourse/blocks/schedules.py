"""Schedules: a hyperparameter that changes with the step count."""

from __future__ import annotations


def linear_schedule(start: float, end: float, duration: int, t: int) -> float:
    """Go linearly from ``start`` (at t = 0) to ``end`` (at t = duration), then stay at ``end``.

    DQN's epsilon (1 -> 0.1 over the first million frames in Mnih et al. 2015) and
    prioritized replay's beta (beta_0 -> 1 over training) both follow it.

    Args:
        start: the value at t = 0.
        end: the value from t = duration on.
        duration: the number of steps of the ramp, >= 0 (0: ``end`` from the start).
        t: the current step, >= 0.

    >>> [linear_schedule(1.0, 0.1, 10, t) for t in (0, 5, 10, 20)]
    [1.0, 0.55, 0.1, 0.1]
    """
    if duration < 0 or t < 0:
        raise ValueError(f"duration and t must be >= 0; got duration={duration}, t={t}")
    if t >= duration:
        return end
    return start + (t / duration) * (end - start)
