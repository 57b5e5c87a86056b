"""Lecture 01 features: tile coding, state aggregation, polynomial and Fourier bases."""

import numpy as np
import pytest

from rlcourse.blocks.features import (
    FourierBasis,
    PolynomialBasis,
    StateAggregation,
    TileCoder,
    tile_indices,
)


@pytest.mark.parametrize(
    ("s", "expected"),
    [
        # [0, 1] in 4 tiles, 2 tilings of 5 tiles; tiling 1 is shifted by half a tile.
        (0.3, [1, 6]),  # scaled 1.2 -> tiles floor(1.2) = 1 and floor(1.7) = 1
        (0.4, [1, 7]),  # scaled 1.6 -> 1 and floor(2.1) = 2
        (0.0, [0, 5]),
        (1.0, [4, 9]),  # the upper edge is the last tile (the shifted tiling needs it)
        (1.5, [4, 9]),  # outside the box: clipped onto it
        (-3.0, [0, 5]),
    ],
)
def test_tile_indices_1d(s, expected):
    got = tile_indices([s], low=[0.0], high=[1.0], n_tilings=2, tiles_per_dim=4)
    np.testing.assert_array_equal(got, expected)


def test_tile_indices_2d_offsets():
    # 4 tilings of 3 x 3 tiles (9 per tiling). Offsets (t * (1, 3) mod 4) / 4 of a tile:
    # (0, 0), (.25, .75), (.5, .5), (.75, .25). The state (0.3, 0.6) scales to (0.6, 1.2):
    # t=0: cell (0, 1) -> 1; t=1: (0.85, 1.95) -> (0, 1) -> 9 + 1;
    # t=2: (1.1, 1.7) -> (1, 1) -> 18 + 4; t=3: (1.35, 1.45) -> (1, 1) -> 27 + 4.
    got = tile_indices([0.3, 0.6], low=[0.0, 0.0], high=[1.0, 1.0], n_tilings=4, tiles_per_dim=2)
    np.testing.assert_array_equal(got, [1, 10, 22, 31])


def test_tile_indices_rejects_bad_input():
    with pytest.raises(ValueError, match="same length"):
        tile_indices([0.1, 0.2], low=[0.0], high=[1.0], n_tilings=2, tiles_per_dim=4)
    with pytest.raises(ValueError, match="exceed"):
        tile_indices([0.1], low=[1.0], high=[1.0], n_tilings=2, tiles_per_dim=4)


def test_tile_coder_features_are_binary_with_one_tile_per_tiling():
    coder = TileCoder(low=(-1.2, -0.07), high=(0.6, 0.07), n_tilings=8, tiles_per_dim=8)
    assert coder.n_features == 8 * 9 * 9
    x = coder.features([-0.5, 0.01])
    assert x.shape == (coder.n_features,)
    assert set(np.unique(x)) == {0.0, 1.0} and x.sum() == 8
    np.testing.assert_array_equal(np.flatnonzero(x), np.sort(coder.indices([-0.5, 0.01])))
    # Each tiling's tile lies in its own block of 81.
    np.testing.assert_array_equal(coder.indices([-0.5, 0.01]) // 81, np.arange(8))


def test_state_aggregation():
    agg = StateAggregation(n_states=1000, n_groups=10)
    np.testing.assert_array_equal(agg.group(np.array([1, 100, 101, 500, 501, 1000])), [0, 0, 1, 4, 5, 9])
    x = agg.features(np.array([1, 250]))
    np.testing.assert_array_equal(x, np.eye(10)[[0, 2]])
    assert agg.n_features == 10
    with pytest.raises(ValueError, match="divisor"):
        StateAggregation(n_states=1000, n_groups=3)
    with pytest.raises(ValueError, match="1..1000"):
        agg.group(0)


def test_polynomial_basis_by_hand():
    np.testing.assert_allclose(
        PolynomialBasis(low=(0.0,), high=(2.0,), order=2).features([1.0]), [1.0, 0.5, 0.25]
    )
    # 2-D, order 1 at u = (0.5, 0.25): exponents (0,0), (0,1), (1,0), (1,1).
    poly = PolynomialBasis(low=(0.0, 0.0), high=(1.0, 4.0), order=1)
    np.testing.assert_allclose(poly.features([0.5, 1.0]), [1.0, 0.25, 0.5, 0.125])
    assert poly.n_features == 4
    assert poly.features(np.zeros((7, 2))).shape == (7, 4)  # batches of states


def test_fourier_basis_by_hand():
    np.testing.assert_allclose(
        FourierBasis(low=(0.0,), high=(1.0,), order=2).features([0.5]),
        [1.0, 0.0, -1.0],
        atol=1e-12,
    )
    # 2-D, order 1 at u = (1/2, 1/3): cos(0), cos(pi/3), cos(pi/2), cos(5 pi/6).
    four = FourierBasis(low=(0.0, 0.0), high=(1.0, 1.0), order=1)
    np.testing.assert_allclose(four.features([0.5, 1 / 3]), [1.0, 0.5, 0.0, -np.sqrt(3) / 2], atol=1e-12)


def test_bases_reject_bad_input():
    with pytest.raises(ValueError, match="exceed"):
        FourierBasis(low=(1.0,), high=(0.0,), order=2)
    with pytest.raises(ValueError, match="order"):
        PolynomialBasis(low=(0.0,), high=(1.0,), order=-1)
    with pytest.raises(ValueError, match="dimension"):
        PolynomialBasis(low=(0.0, 0.0), high=(1.0, 1.0), order=2).features([0.5])
