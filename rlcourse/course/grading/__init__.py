"""Batch grading of submitted exercise notebooks: ``rlcourse grade``.

Each submission runs in a worker process of its own (:mod:`.worker`), which executes
the notebook's cells and then calls the graded functions on the cases it is sent. The
grader (:mod:`.grader`) computes the expected values itself, compares, and writes the
results. See the README's instructor section for what this isolation does and does not
guarantee.
"""

from rlcourse.course.grading.grader import GradingConfig, grade

__all__ = ["GradingConfig", "grade"]
