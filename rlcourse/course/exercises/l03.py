"""Lecture 03 exercises: DQN's targets, the sum tree, the n-step return, the dueling head."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from rlcourse.algos.dqn import double_dqn_target, n_step_return, td_target
from rlcourse.blocks.q_networks import dueling_aggregate
from rlcourse.blocks.replay import SumTree
from rlcourse.course.exercise import Case, Exercise

_A = np.array


def td_target_from_flags(r: Any, q_next_max: Any, gamma: float, terminated: Any, truncated: Any) -> Any:
    """The reference for the exercise: :func:`rlcourse.algos.dqn.td_target` given both flags.

    ``truncated`` is deliberately unused: a truncated transition bootstraps like any
    non-terminal one. The exercise passes it so that the student has to decide that.
    """
    del truncated
    return td_target(r, q_next_max, gamma, terminated)


def _td_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        b = int(rng.integers(1, 9))
        terminated = rng.random(b) < 0.3
        truncated = rng.random(b) < 0.3
        cases.append(
            Case(
                f"random batch of {b}",
                dict(
                    r=rng.normal(size=b),
                    q_next_max=rng.normal(size=b) * 10,
                    gamma=float(rng.uniform(0.5, 1.0)),
                    terminated=terminated,
                    truncated=truncated,
                ),
                "y = r + gamma * max_a' q_targ(s', a') unless terminated (then y = r); truncated changes nothing.",
            )
        )
    return cases


TD_TARGET = Exercise(
    id="l03.td_target",
    points=2,
    reference=td_target_from_flags,
    cases=(
        Case(
            "no episode end: bootstrap",
            dict(
                r=_A([1.0, 0.0]),
                q_next_max=_A([10.0, -2.0]),
                gamma=0.9,
                terminated=_A([False, False]),
                truncated=_A([False, False]),
            ),
            "y = r + gamma * q_next_max: 1 + 0.9 * 10 = 10 and 0 + 0.9 * -2 = -1.8.",
        ),
        Case(
            "terminated: the next state is terminal, its value is 0",
            dict(
                r=_A([1.0, 1.0]),
                q_next_max=_A([10.0, 10.0]),
                gamma=0.9,
                terminated=_A([True, False]),
                truncated=_A([False, False]),
            ),
            "Where terminated is True the target is r alone.",
        ),
        Case(
            "truncated by a time limit: still bootstrap",
            dict(
                r=_A([1.0, 1.0]),
                q_next_max=_A([10.0, 10.0]),
                gamma=0.9,
                terminated=_A([False, False]),
                truncated=_A([True, False]),
            ),
            "A time limit cuts the episode, not the task: s' still has a value. Only terminated "
            "stops the bootstrap; treating truncated like terminated is the classic `done` bug.",
        ),
        Case(
            "both flags at once: terminated wins",
            dict(r=_A([2.0]), q_next_max=_A([5.0]), gamma=0.5, terminated=_A([True]), truncated=_A([True])),
            "Gymnasium may report both; the state is terminal, so y = r.",
        ),
    ),
    hidden_cases=_td_cases,
)


def _double_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        b, n_actions = int(rng.integers(1, 7)), int(rng.integers(2, 6))
        cases.append(
            Case(
                f"random batch of {b}, {n_actions} actions",
                dict(
                    r=rng.normal(size=b),
                    q_next_online=rng.normal(size=(b, n_actions)),
                    q_next_targ=rng.normal(size=(b, n_actions)),
                    gamma=float(rng.uniform(0.5, 1.0)),
                    terminated=rng.random(b) < 0.3,
                ),
                "a* = argmax of the online row; y = r + gamma * q_next_targ[row, a*] unless terminated.",
            )
        )
    return cases


DOUBLE_DQN_TARGET = Exercise(
    id="l03.double_dqn_target",
    points=2,
    reference=double_dqn_target,
    cases=(
        Case(
            "the online net selects, the target net evaluates",
            dict(
                r=_A([0.0]),
                q_next_online=_A([[1.0, 2.0, 0.0]]),
                q_next_targ=_A([[9.0, 3.0, 7.0]]),
                gamma=0.5,
                terminated=_A([False]),
            ),
            "argmax of the online values is action 1; its target-net value is 3, so y = 0.5 * 3 = 1.5. "
            "Taking the target net's own max (9) is plain DQN.",
        ),
        Case(
            "a batch of two, one terminal",
            dict(
                r=_A([1.0, 1.0]),
                q_next_online=_A([[5.0, 1.0], [0.0, 1.0]]),
                q_next_targ=_A([[-1.0, 8.0], [4.0, 2.0]]),
                gamma=0.9,
                terminated=_A([False, True]),
            ),
            "Row 0: a* = 0, y = 1 + 0.9 * -1. Row 1 is terminal: y = r.",
        ),
    ),
    hidden_cases=_double_cases,
)


def _run_sum_tree(cls: Callable[..., Any], inputs: dict[str, Any]) -> list[Any]:
    """Build ``cls(capacity)``, apply the operations, return what ``total`` and ``find`` said."""
    tree = cls(inputs["capacity"])
    out: list[Any] = []
    for op in inputs["ops"]:
        if op[0] == "update":
            tree.update(int(op[1]), float(op[2]))
        elif op[0] == "total":
            out.append(float(tree.total()))
        else:
            out.append(int(tree.find(float(op[1]))))
    return out


def _tree_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        capacity = int(rng.integers(1, 12))
        ops: list[tuple[Any, ...]] = []
        p = np.zeros(capacity)
        for _ in range(int(rng.integers(3, 15))):
            i = int(rng.integers(capacity))
            p[i] = float(np.round(rng.uniform(0.1, 5.0), 3))
            ops.append(("update", i, p[i]))
            ops.append(("total",))
            for u in rng.uniform(0, 0.999 * p.sum(), size=2):  # away from the rounding at the total
                ops.append(("find", float(u)))
        cases.append(
            Case(
                f"random updates and finds, capacity {capacity}",
                dict(capacity=capacity, ops=ops),
                "After each update the total is the sum of all priorities; find(u) returns the leaf "
                "where the running sum of priorities first exceeds u.",
            )
        )
    return cases


SUM_TREE = Exercise(
    id="l03.SumTree",
    points=3,
    reference=SumTree,
    cases=(
        Case(
            "four leaves, hand-computed",
            dict(
                capacity=4,
                ops=[
                    ("update", 0, 1.0),
                    ("update", 1, 3.0),
                    ("update", 3, 2.0),
                    ("total",),
                    ("find", 0.5),
                    ("find", 1.0),
                    ("find", 3.9),
                    ("find", 4.0),
                    ("find", 5.9),
                ],
            ),
            "Priorities [1, 3, 0, 2]: total 6; u in [0, 1) -> 0, [1, 4) -> 1, [4, 6) -> 3. "
            "Leaf 2 has priority 0 and must never be found. Go right when u >= the left sum.",
        ),
        Case(
            "changing a priority updates the sums above it",
            dict(
                capacity=4,
                ops=[
                    ("update", 0, 1.0),
                    ("update", 1, 1.0),
                    ("update", 2, 1.0),
                    ("update", 3, 1.0),
                    ("total",),
                    ("update", 1, 5.0),
                    ("total",),
                    ("find", 1.5),
                    ("find", 6.5),
                ],
            ),
            "After setting leaf 1 to 5 the total is 8, and u = 1.5 falls into leaf 1's [1, 6).",
        ),
        Case(
            "a capacity that is not a power of two",
            dict(
                capacity=5,
                ops=[
                    ("update", 4, 2.0),
                    ("update", 0, 1.0),
                    ("total",),
                    ("find", 0.99),
                    ("find", 1.0),
                    ("find", 2.5),
                ],
            ),
            "Round the number of leaves up to a power of two (8); the extra leaves hold 0.",
        ),
        Case(
            "one leaf",
            dict(capacity=1, ops=[("update", 0, 0.7), ("total",), ("find", 0.3)]),
            "With a single leaf, the root is the leaf.",
        ),
    ),
    hidden_cases=_tree_cases,
    run=_run_sum_tree,
)


def _nstep_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        n = int(rng.integers(1, 6))
        end = rng.integers(-1, n)  # -1: no end in the window
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        if end >= 0:
            (terminated if rng.random() < 0.5 else truncated)[end] = True
        cases.append(
            Case(
                f"random window of {n}" + (f", episode end at step {end + 1}" if end >= 0 else ""),
                dict(
                    r=rng.normal(size=n),
                    terminated=terminated,
                    truncated=truncated,
                    v_next=rng.normal(size=n) * 10,
                    gamma=float(rng.uniform(0.5, 1.0)),
                ),
                "Sum gamma^k r_k up to the first end (m steps); add gamma^m v_next[m - 1] unless it was a "
                "termination.",
            )
        )
    return cases


N_STEP_RETURN = Exercise(
    id="l03.n_step_return",
    points=2,
    reference=n_step_return,
    cases=(
        Case(
            "three steps, no end",
            dict(
                r=_A([1.0, 2.0, 4.0]),
                terminated=_A([False, False, False]),
                truncated=_A([False, False, False]),
                v_next=_A([10.0, 20.0, 40.0]),
                gamma=0.5,
            ),
            "1 + 0.5 * 2 + 0.25 * 4 + 0.125 * 40 = 8: bootstrap from the state after the last step.",
        ),
        Case(
            "terminated inside the window",
            dict(
                r=_A([1.0, 2.0, 4.0]),
                terminated=_A([False, True, False]),
                truncated=_A([False, False, False]),
                v_next=_A([10.0, 20.0, 40.0]),
                gamma=0.5,
            ),
            "The episode ended after step 2 in a terminal state: 1 + 0.5 * 2 = 2, no bootstrap, and "
            "the rewards after the end belong to another episode.",
        ),
        Case(
            "truncated inside the window",
            dict(
                r=_A([1.0, 2.0, 4.0]),
                terminated=_A([False, False, False]),
                truncated=_A([False, True, False]),
                v_next=_A([10.0, 20.0, 40.0]),
                gamma=0.5,
            ),
            "Cut by a time limit after step 2: 1 + 0.5 * 2 + 0.25 * v_next[1] = 7. Bootstrap from the "
            "state where it was cut, with gamma^2.",
        ),
        Case(
            "n = 1 is the one-step target",
            dict(r=_A([1.0]), terminated=_A([False]), truncated=_A([False]), v_next=_A([10.0]), gamma=0.9),
            "1 + 0.9 * 10 = 10. Return a float.",
        ),
    ),
    hidden_cases=_nstep_cases,
)


def _run_dueling(fn: Callable[..., Any], inputs: dict[str, Any]) -> np.ndarray:
    """Call ``fn`` on torch tensors (as the network does) and return a numpy array."""
    v = torch.as_tensor(np.asarray(inputs["v"], dtype=np.float32))
    a = torch.as_tensor(np.asarray(inputs["a"], dtype=np.float32))
    q = fn(v, a)
    if not isinstance(q, torch.Tensor):
        raise TypeError(f"return a torch tensor; got {type(q).__name__}")
    return q.detach().numpy()


def _dueling_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        b, n_actions = int(rng.integers(1, 6)), int(rng.integers(2, 7))
        shape = (b, n_actions, int(rng.integers(2, 6))) if rng.random() < 0.3 else (b, n_actions)
        v_shape = (b, 1, shape[2]) if len(shape) == 3 else (b, 1)
        cases.append(
            Case(
                f"random batch, shape {shape}",
                dict(v=rng.normal(size=v_shape), a=rng.normal(size=shape)),
                "Q = V + A - (mean of A over the action dimension, dim 1), kept broadcastable.",
            )
        )
    return cases


DUELING_AGGREGATE = Exercise(
    id="l03.dueling_aggregate",
    points=2,
    reference=dueling_aggregate,
    cases=(
        Case(
            "one state, three actions",
            dict(v=_A([[1.0]]), a=_A([[2.0, 0.0, 1.0]])),
            "mean A = 1, so Q = 1 + [2, 0, 1] - 1 = [2, 0, 1]. Subtract the mean, not the max.",
        ),
        Case(
            "a batch: the mean is taken per state",
            dict(v=_A([[0.0], [10.0]]), a=_A([[1.0, 3.0], [5.0, 5.0]])),
            "Average over the actions (dim 1) with keepdim=True, not over the whole batch.",
        ),
        Case(
            "distributional logits (B, A, atoms)",
            dict(v=_A([[[0.0, 1.0]]]), a=_A([[[1.0, 0.0], [3.0, 2.0]]])),
            "The same formula per atom: the mean is still over dim 1 (the actions).",
        ),
    ),
    hidden_cases=_dueling_cases,
    run=_run_dueling,
)

EXERCISES = [TD_TARGET, DOUBLE_DQN_TARGET, SUM_TREE, N_STEP_RETURN, DUELING_AGGREGATE]
