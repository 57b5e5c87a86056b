"""Features x(s) for linear function approximation v(s, w) = w^T x(s).

Four constructions from Sutton & Barto (2018), section 9.5, all with the same shape: a
frozen dataclass with ``.n_features`` and ``.features(s)``:

- :class:`StateAggregation`: one-hot group indicators (section 9.3);
- :class:`PolynomialBasis` and :class:`FourierBasis` on the state rescaled to [0, 1]^d;
- :class:`TileCoder` (and the pure function :func:`tile_indices`): binary, one active
  tile per tiling.

Tile coding follows Sutton & Barto (2018), section 9.5.4: several overlapping grids
("tilings"), each offset from the others by a fraction of a tile width, with the
asymmetric displacement vector (1, 3, 5, ...) that the book recommends.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def tile_indices(
    state: Sequence[float] | np.ndarray,
    low: Sequence[float] | np.ndarray,
    high: Sequence[float] | np.ndarray,
    n_tilings: int,
    tiles_per_dim: int,
) -> np.ndarray:
    """Indices of the active tiles of ``state``, one per tiling.

    The box ``[low, high]`` is cut into ``tiles_per_dim`` tiles per dimension. Each
    tiling has one more tile per dimension than that, so that its shifted grid still
    covers the box, i.e. ``(tiles_per_dim + 1) ** d`` tiles. Tiling ``t`` is shifted by
    ``((t * (2k + 1)) mod n_tilings) / n_tilings`` of a tile width in dimension ``k``
    (k = 0, 1, ...): the displacement vector (1, 3, 5, ...) of S&B section 9.5.4.
    States outside the box are clipped onto it.

    Args:
        state: the point to encode, shape ``(d,)``.
        low: lower corner of the box, shape ``(d,)``.
        high: upper corner of the box, shape ``(d,)``.
        n_tilings: number of tilings (S&B use 8 for Mountain Car).
        tiles_per_dim: tiles per dimension in the unshifted grid.

    Returns:
        An int64 array of shape ``(n_tilings,)``: the index of the active tile of tiling
        ``t`` is ``t * (tiles_per_dim + 1) ** d + (row-major index of its grid cell)``.

    >>> tile_indices([0.3], low=[0.0], high=[1.0], n_tilings=2, tiles_per_dim=4)
    array([1, 6])
    """
    state = np.atleast_1d(np.asarray(state, dtype=np.float64))
    low = np.atleast_1d(np.asarray(low, dtype=np.float64))
    high = np.atleast_1d(np.asarray(high, dtype=np.float64))
    if not (state.shape == low.shape == high.shape and state.ndim == 1):
        raise ValueError(
            f"state, low and high must be 1-D of the same length; got shapes "
            f"{state.shape}, {low.shape}, {high.shape}"
        )
    if np.any(high <= low):
        raise ValueError(f"each high must exceed its low; got low={low}, high={high}")
    d = state.shape[0]
    side = tiles_per_dim + 1
    scaled = (np.clip(state, low, high) - low) / (high - low) * tiles_per_dim  # in [0, T]
    tilings = np.arange(n_tilings)[:, None]
    displacement = 2 * np.arange(d)[None, :] + 1  # (1, 3, 5, ...)
    offsets = (tilings * displacement % n_tilings) / n_tilings  # fraction of a tile width
    coords = np.floor(scaled[None, :] + offsets).astype(np.int64)  # (n_tilings, d)
    flat = np.ravel_multi_index(tuple(coords.T), (side,) * d)
    return tilings[:, 0] * side**d + flat


@dataclass(frozen=True)
class TileCoder:
    """A tile coder over the box ``[low, high]`` (see :func:`tile_indices`).

    Attributes:
        low: lower corner of the box, shape ``(d,)``.
        high: upper corner of the box, shape ``(d,)``.
        n_tilings: number of tilings.
        tiles_per_dim: tiles per dimension in the unshifted grid.
    """

    low: tuple[float, ...]
    high: tuple[float, ...]
    n_tilings: int = 8
    tiles_per_dim: int = 8

    @property
    def n_features(self) -> int:
        """Length of the binary feature vector: one entry per tile of every tiling."""
        return self.n_tilings * (self.tiles_per_dim + 1) ** len(self.low)

    def indices(self, state: Sequence[float] | np.ndarray) -> np.ndarray:
        """Active tile indices of ``state`` (one per tiling)."""
        return tile_indices(state, self.low, self.high, self.n_tilings, self.tiles_per_dim)

    def features(self, state: Sequence[float] | np.ndarray) -> np.ndarray:
        """The binary feature vector x(s): 1 at each active tile, 0 elsewhere."""
        x = np.zeros(self.n_features)
        x[self.indices(state)] = 1.0
        return x


def _unit_box(state: Sequence[float] | np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Map ``state`` (shape ``(..., d)``) from the box ``[low, high]`` onto ``[0, 1]^d``."""
    state = np.asarray(state, dtype=np.float64)
    if state.ndim == 0:
        state = state[None]
    if state.shape[-1] != low.shape[0]:
        raise ValueError(f"state must end in dimension {low.shape[0]}; got shape {state.shape}")
    return (np.clip(state, low, high) - low) / (high - low)


def _check_box(low: tuple[float, ...], high: tuple[float, ...]) -> None:
    if len(low) != len(high) or len(low) == 0:
        raise ValueError(f"low and high must have the same, non-zero length; got {low}, {high}")
    if any(h <= l for l, h in zip(low, high, strict=True)):
        raise ValueError(f"each high must exceed its low; got low={low}, high={high}")


def _exponents(order: int, d: int) -> np.ndarray:
    """All integer vectors c in {0, ..., order}^d, shape ``((order + 1) ** d, d)``.

    Row-major order, so for d = 1 the rows are 0, 1, ..., order.
    """
    if order < 0:
        raise ValueError(f"order must be >= 0; got {order}")
    grids = np.meshgrid(*([np.arange(order + 1)] * d), indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


@dataclass(frozen=True)
class StateAggregation:
    """State aggregation (S&B section 9.3): states 1..n_states in ``n_groups`` equal groups.

    Each group is one feature; x(s) is the one-hot vector of the group of s, so
    v(s, w) = w[group(s)] and all states of a group share one value.

    Attributes:
        n_states: number of states, numbered 1..n_states (as in the 1000-state random walk).
        n_groups: number of groups; must divide ``n_states``.

    >>> StateAggregation(n_states=1000, n_groups=10).group(np.array([1, 100, 101, 1000]))
    array([0, 0, 1, 9])
    """

    n_states: int
    n_groups: int

    def __post_init__(self) -> None:
        if self.n_groups <= 0 or self.n_states % self.n_groups != 0:
            raise ValueError(
                f"n_groups must be a positive divisor of n_states; got {self.n_groups}, {self.n_states}"
            )

    @property
    def n_features(self) -> int:
        """One feature per group."""
        return self.n_groups

    def group(self, s: int | np.ndarray) -> np.ndarray:
        """The 0-indexed group of state(s) ``s`` in 1..n_states."""
        s = np.asarray(s)
        if np.any((s < 1) | (s > self.n_states)):
            raise ValueError(f"states must lie in 1..{self.n_states}; got {s}")
        return (s - 1) // (self.n_states // self.n_groups)

    def features(self, s: int | np.ndarray) -> np.ndarray:
        """x(s): one-hot group vectors, shape ``(..., n_groups)`` for ``s`` of shape ``(...)``."""
        return np.eye(self.n_groups)[self.group(s)]


@dataclass(frozen=True)
class _UnitBoxBasis:
    """What the polynomial and Fourier bases share: the state box, the order, and the
    coefficient vectors c_i in {0, ..., order}^d applied to the state mapped onto [0, 1]^d."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    order: int

    def __post_init__(self) -> None:
        _check_box(self.low, self.high)
        _exponents(self.order, 1)

    @property
    def n_features(self) -> int:
        """(order + 1) ** d features."""
        return (self.order + 1) ** len(self.low)

    def features(self, s: Sequence[float] | np.ndarray) -> np.ndarray:
        """x(s), shape ``(..., n_features)`` for ``s`` of shape ``(..., d)``."""
        u = _unit_box(s, np.asarray(self.low), np.asarray(self.high))
        return self._basis(u, _exponents(self.order, len(self.low)))

    def _basis(self, u: np.ndarray, c: np.ndarray) -> np.ndarray:
        raise NotImplementedError


@dataclass(frozen=True)
class PolynomialBasis(_UnitBoxBasis):
    """Polynomial features (S&B section 9.5.1): x_i(s) = prod_j u_j ** c_{i,j}.

    u is the state mapped onto the unit box [0, 1]^d, and c_i runs over all exponent
    vectors in {0, ..., order}^d, so there are (order + 1)^d features (the first is the
    constant 1). Rescaling to [0, 1] keeps the high powers from over- or underflowing.

    Attributes:
        low: lower corner of the state box, shape ``(d,)``.
        high: upper corner of the state box, shape ``(d,)``.
        order: the largest exponent n of any one state variable.

    >>> PolynomialBasis(low=(0.0,), high=(2.0,), order=2).features([1.0])
    array([1.  , 0.5 , 0.25])
    """

    def _basis(self, u: np.ndarray, c: np.ndarray) -> np.ndarray:
        return np.prod(u[..., None, :] ** c, axis=-1)


@dataclass(frozen=True)
class FourierBasis(_UnitBoxBasis):
    """Fourier cosine features (S&B section 9.5.2): x_i(s) = cos(pi * c_i^T u).

    u is the state mapped onto the unit box [0, 1]^d, and c_i runs over all integer
    vectors in {0, ..., order}^d: (order + 1)^d features, the first the constant 1.
    S&B recommend a step size alpha_i = alpha / ||c_i|| for feature i (alpha for c_i = 0).

    Attributes:
        low: lower corner of the state box, shape ``(d,)``.
        high: upper corner of the state box, shape ``(d,)``.
        order: the largest frequency n in any one dimension.

    >>> FourierBasis(low=(0.0,), high=(1.0,), order=2).features([0.5]).round(12)
    array([ 1.,  0., -1.])
    """

    def _basis(self, u: np.ndarray, c: np.ndarray) -> np.ndarray:
        return np.cos(np.pi * u @ c.T)
