"""rlcourse: reference implementations, environments and exercise machinery of the course.

The package is laid out the way the course is:

- ``rlcourse.envs``: environments (Gymnasium envs and small MDPs with exact solutions).
- ``rlcourse.algos``: one module per algorithm, in the order of the lecture's pseudocode.
- ``rlcourse.blocks``: shared building blocks (features, seeding, progress bars, plots,
  evaluation).
- ``rlcourse.course``: course machinery: the exercise registry, the in-notebook checker,
  the exercise builder and the batch grader.
"""

__version__ = "0.1.0"
