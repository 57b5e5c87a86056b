"""Small matplotlib helpers shared by the lectures."""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Rectangle

from rlcourse.blocks.features import TileCoder, tile_indices


def plot_curves(
    ax: Axes,
    curves: dict[str, np.ndarray],
    x: np.ndarray | None = None,
    spread: str = "minmax",
    alpha: float = 0.2,
) -> None:
    """Plot learning curves: the mean over seeds as a line, the spread as a shaded band.

    Args:
        ax: the axes to draw on.
        curves: label -> array of shape ``(n_seeds, T)`` (one row per seed).
        x: the x values, shape ``(T,)``; default 1..T (e.g. episode numbers).
        spread: ``"minmax"`` shades from the lowest to the highest seed at each x;
            ``"std"`` shades the mean +- one standard deviation across seeds.
        alpha: opacity of the band.
    """
    if spread not in ("minmax", "std"):
        raise ValueError(f"spread must be 'minmax' or 'std'; got {spread!r}")
    for label, y in curves.items():
        y = np.asarray(y, dtype=np.float64)
        if y.ndim != 2:
            raise ValueError(f"curve {label!r} must have shape (n_seeds, T); got {y.shape}")
        xs = np.arange(1, y.shape[1] + 1) if x is None else np.asarray(x)
        if xs.shape != (y.shape[1],):
            raise ValueError(f"x has shape {xs.shape}, curve {label!r} has T = {y.shape[1]}")
        mean = y.mean(axis=0)
        if spread == "minmax":
            lo, hi = y.min(axis=0), y.max(axis=0)
        else:
            sd = y.std(axis=0)
            lo, hi = mean - sd, mean + sd
        (line,) = ax.plot(xs, mean, label=f"{label} (n={y.shape[0]})")
        ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=alpha, linewidth=0)


def plot_tilings(ax: Axes, coder: TileCoder, point: np.ndarray | None = None) -> None:
    """Draw the grids of a 2-D tile coder, and the tile each tiling activates at ``point``.

    Tiling t is drawn in its own colour; with ``point`` given, its active tiles (from
    :func:`rlcourse.blocks.features.tile_indices`) are shaded.
    """
    low, high = np.asarray(coder.low, float), np.asarray(coder.high, float)
    if low.shape != (2,):
        raise ValueError(f"plot_tilings draws 2-D tile coders; this one has d = {low.size}")
    width = (high - low) / coder.tiles_per_dim
    side = coder.tiles_per_dim + 1
    colors = [f"C{t % 10}" for t in range(coder.n_tilings)]
    active = None if point is None else tile_indices(point, low, high, coder.n_tilings, coder.tiles_per_dim)
    for t in range(coder.n_tilings):
        # Same offsets as tile_indices: tiling t is shifted by (t * (2k + 1) mod n) / n
        # of a tile width, and a shift up of the state is a shift down of the grid.
        offset = (t * (2 * np.arange(2) + 1) % coder.n_tilings) / coder.n_tilings * width
        origin = low - offset
        lines = origin[:, None] + np.arange(side + 1)[None, :] * width[:, None]  # (2, side+1)
        kw = dict(color=colors[t], lw=0.8, alpha=0.6)
        ax.vlines(lines[0], lines[1, 0], lines[1, -1], **kw)
        ax.hlines(lines[1], lines[0, 0], lines[0, -1], **kw)
        if active is not None:
            cell = np.unravel_index(active[t] - t * side**2, (side, side))
            corner = origin + np.array(cell) * width
            ax.add_patch(Rectangle(corner, *width, color=colors[t], alpha=0.25))
    if point is not None:
        ax.plot(*point, "k*", ms=12, zorder=5)
    ax.set_xlim(low[0] - width[0], high[0] + width[0])
    ax.set_ylim(low[1] - width[1], high[1] + width[1])
    ax.add_patch(Rectangle(low, *(high - low), fill=False, color="k", lw=2))
