"""Features x(s) for linear function approximation v(s, w) = w^T x(s).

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
