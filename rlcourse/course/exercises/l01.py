"""Lecture 01 exercises: linear function approximation."""

from __future__ import annotations

import numpy as np

from rlcourse.algos.linear_prediction import semi_gradient_td_update, td_lambda_update
from rlcourse.blocks.features import tile_indices
from rlcourse.course.exercise import Case, Exercise

_A = np.array


def _td0_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        d = int(rng.integers(2, 9))
        cases.append(
            Case(
                f"random {d}-dimensional features",
                dict(
                    w=rng.normal(size=d),
                    x=rng.normal(size=d),
                    r=float(rng.normal()),
                    x_next=rng.normal(size=d),
                    gamma=float(rng.uniform(0.5, 1.0)),
                    alpha=float(rng.uniform(0.01, 0.5)),
                    terminated=bool(rng.random() < 0.3),
                ),
                "delta = r + gamma * w @ x_next - w @ x (no bootstrap when terminated); "
                "the step is alpha * delta * x.",
            )
        )
    return cases


SEMI_GRADIENT_TD = Exercise(
    id="l01.semi_gradient_td_update",
    points=3,
    reference=semi_gradient_td_update,
    cases=(
        Case(
            "one-hot features, hand-computed",
            dict(
                w=_A([0.5, -1.0, 2.0]),
                x=_A([1.0, 0.0, 0.0]),
                r=1.0,
                x_next=_A([0.0, 1.0, 0.0]),
                gamma=0.9,
                alpha=0.1,
                terminated=False,
            ),
            "Here delta = 1 + 0.9 * (-1) - 0.5 = -0.4, so only w[0] moves, by 0.1 * -0.4. "
            "The gradient of v(s, w) = w @ x(s) is x(s): the features of s, not of s'.",
        ),
        Case(
            "terminal transition: nothing to bootstrap from",
            dict(
                w=_A([0.5, -1.0, 2.0]),
                x=_A([0.0, 0.0, 1.0]),
                r=-1.0,
                x_next=_A([1.0, 1.0, 1.0]),
                gamma=0.9,
                alpha=0.5,
                terminated=True,
            ),
            "When terminated is True the next state is terminal and v(terminal) = 0: the target is just r.",
        ),
        Case(
            "dense features, gamma = 1",
            dict(
                w=_A([0.1, 0.2, -0.3, 0.4]),
                x=_A([1.0, -2.0, 0.5, 0.0]),
                r=0.0,
                x_next=_A([0.0, 1.0, 1.0, 2.0]),
                gamma=1.0,
                alpha=0.05,
                terminated=False,
            ),
            "With dense features every weight whose feature is non-zero moves, in proportion to x(s).",
        ),
    ),
    hidden_cases=_td0_cases,
)


def _tile_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        d = int(rng.integers(1, 4))
        low = rng.uniform(-2, 0, size=d)
        high = low + rng.uniform(0.5, 3, size=d)
        state = rng.uniform(low - 0.2, high + 0.2)
        cases.append(
            Case(
                f"random {d}-dimensional box",
                dict(
                    state=state,
                    low=low,
                    high=high,
                    n_tilings=int(rng.integers(1, 9)),
                    tiles_per_dim=int(rng.integers(2, 9)),
                ),
                "Clip to the box, scale to [0, tiles_per_dim], add tiling t's offset, floor, "
                "then index row-major in a grid of (tiles_per_dim + 1) ** d tiles.",
            )
        )
    return cases


TILE_INDICES = Exercise(
    id="l01.tile_indices",
    points=3,
    reference=tile_indices,
    cases=(
        Case(
            "1-D, 2 tilings of 4 tiles, hand-computed",
            dict(state=_A([0.3]), low=_A([0.0]), high=_A([1.0]), n_tilings=2, tiles_per_dim=4),
            "Scaled, 0.3 is 1.2 tile widths. Tiling 0 has no offset: tile 1. Tiling 1 is offset by "
            "1/2 a tile: floor(1.7) = 1, plus 1 * 5 tiles for the first tiling: 6.",
        ),
        Case(
            "2-D, 4 tilings, asymmetric offsets (1, 3)",
            dict(
                state=_A([0.5, 0.25]), low=_A([0.0, 0.0]), high=_A([1.0, 1.0]), n_tilings=4, tiles_per_dim=2
            ),
            "Tiling t is offset by (t * 1 mod 4) / 4 in dimension 0 and (t * 3 mod 4) / 4 in "
            "dimension 1; each tiling has 3 x 3 tiles and coordinates are indexed row-major.",
        ),
        Case(
            "a state outside the box is clipped onto it",
            dict(
                state=_A([1.7, -5.0]), low=_A([0.0, 0.0]), high=_A([1.0, 1.0]), n_tilings=2, tiles_per_dim=3
            ),
            "Clip the state to [low, high] before scaling; the upper edge is covered because each "
            "tiling has tiles_per_dim + 1 tiles per dimension.",
        ),
        Case(
            "Mountain Car's box, 8 tilings of 8 x 8",
            dict(
                state=_A([-0.5, 0.01]),
                low=_A([-1.2, -0.07]),
                high=_A([0.6, 0.07]),
                n_tilings=8,
                tiles_per_dim=8,
            ),
            "Return one index per tiling, as an integer array of shape (n_tilings,), tiling 0 first.",
        ),
    ),
    hidden_cases=_tile_cases,
)


def _trace_cases(rng: np.random.Generator) -> list[Case]:
    cases = []
    for _ in range(6):
        d = int(rng.integers(2, 9))
        cases.append(
            Case(
                f"random {d}-dimensional features and trace",
                dict(
                    w=rng.normal(size=d),
                    e=rng.normal(size=d),
                    x=rng.normal(size=d),
                    r=float(rng.normal()),
                    x_next=rng.normal(size=d),
                    gamma=float(rng.uniform(0.5, 1.0)),
                    lam=float(rng.uniform(0.0, 1.0)),
                    alpha=float(rng.uniform(0.01, 0.5)),
                    terminated=bool(rng.random() < 0.3),
                ),
                "Decay the trace by gamma * lam, add x, then step along the new trace.",
            )
        )
    return cases


TD_LAMBDA = Exercise(
    id="l01.td_lambda_update",
    points=3,
    reference=td_lambda_update,
    cases=(
        Case(
            "first step of an episode (trace starts at zero): same as TD(0)",
            dict(
                w=_A([0.5, -1.0, 2.0]),
                e=_A([0.0, 0.0, 0.0]),
                x=_A([1.0, 0.0, 0.0]),
                r=1.0,
                x_next=_A([0.0, 1.0, 0.0]),
                gamma=0.9,
                lam=0.8,
                alpha=0.1,
                terminated=False,
            ),
            "With E_{t-1} = 0 the new trace is x(S_t) and the update is the TD(0) update. "
            "Return a pair (w_new, e_new).",
        ),
        Case(
            "the trace decays by gamma * lambda, then accumulates x",
            dict(
                w=_A([0.5, -1.0, 2.0]),
                e=_A([1.0, 0.5, 0.0]),
                x=_A([0.0, 1.0, 0.0]),
                r=0.0,
                x_next=_A([0.0, 0.0, 1.0]),
                gamma=0.5,
                lam=0.5,
                alpha=0.1,
                terminated=False,
            ),
            "E_t = gamma * lam * E_{t-1} + x(S_t) = 0.25 * [1, 0.5, 0] + [0, 1, 0]; "
            "then w moves by alpha * delta * E_t (the new trace, not the old one).",
        ),
        Case(
            "terminal transition with a non-zero trace",
            dict(
                w=_A([1.0, 2.0]),
                e=_A([0.5, 1.0]),
                x=_A([1.0, 1.0]),
                r=2.0,
                x_next=_A([3.0, 3.0]),
                gamma=1.0,
                lam=1.0,
                alpha=0.25,
                terminated=True,
            ),
            "At a terminal transition v(S_{t+1}) = 0: delta = r - w @ x.",
        ),
    ),
    hidden_cases=_trace_cases,
)

EXERCISES = [SEMI_GRADIENT_TD, TILE_INDICES, TD_LAMBDA]
