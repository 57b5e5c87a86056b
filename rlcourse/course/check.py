"""Immediate feedback in the exercise notebook: ``check("l01.some_function", some_function)``."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from rlcourse.course.exercise import run_in_process
from rlcourse.course.exercises import get_exercise


class ExerciseCheckFailed(Exception):
    """Raised by :func:`check` when a case fails, after the report has been printed.

    In Jupyter it shows as one line instead of a traceback: the report above it says
    everything.
    """

    def _render_traceback_(self) -> list[str]:  # IPython's hook for custom tracebacks
        return [f"ExerciseCheckFailed: {self}"]


def check(exercise_id: str, fn: Callable[..., Any]) -> None:
    """Run the public cases of an exercise on your function and print a report.

    Args:
        exercise_id: the exercise, e.g. ``"l01.semi_gradient_td_update"``.
        fn: your function itself (not its result), e.g. ``semi_gradient_td_update``.

    Raises:
        ExerciseCheckFailed: when a case fails (the report says which and why).
    """
    if os.environ.get("RLCOURSE_GRADING"):  # the grader runs the cases itself, hidden ones too
        print("check() does nothing while the notebook is graded.")
        return
    exercise = get_exercise(exercise_id)
    if not callable(fn):
        raise ExerciseCheckFailed(
            f"check() needs your function itself, e.g. check({exercise_id!r}, {exercise.function}), "
            f"but got a {type(fn).__name__}. Pass the function without calling it."
        )
    result = run_in_process(exercise, fn, list(exercise.cases))
    print(result.report())
    failed = len(result.results) - result.n_passed
    if failed:
        raise ExerciseCheckFailed(f"{failed} of {len(result.results)} cases failed; see the report above.")
    print("All cases passed.")
