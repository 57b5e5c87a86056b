"""Course machinery: the exercise registry, the in-notebook checker, the exercise
builder and the batch grader."""

from rlcourse.course.check import check

__all__ = ["check"]
