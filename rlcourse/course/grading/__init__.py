"""Batch grading of submitted exercise notebooks: ``rlcourse grade``.

Each submission runs in a worker process of its own (:mod:`.worker`), inside a sandbox
where the machine allows one (:mod:`.sandbox`), importing a student build of the package
without the reference implementations (:mod:`.student_build`). The worker executes the
notebook's cells and then calls the graded functions on the cases it is sent; the
grader (:mod:`.grader`) checks every message it gets back (:mod:`.session`), computes
the expected values itself, compares, and writes signed results. See the README's
instructor section for what each isolation mode does and does not guarantee.
"""

from rlcourse.course.grading.grader import GradingConfig, grade

__all__ = ["GradingConfig", "grade"]
