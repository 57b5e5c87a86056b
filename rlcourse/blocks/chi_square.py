"""Pearson's chi-square goodness-of-fit test without SciPy.

The statistic X^2 = sum_i (O_i - E_i)^2 / E_i of observed counts O against expected
counts E follows (for large counts) a chi-square distribution with k - 1 degrees of
freedom when the model is right. Its tail is computed with the Wilson-Hilferty
approximation (1931): (X^2 / df)^(1/3) is close to normal with mean 1 - 2 / (9 df) and
variance 2 / (9 df). The relative error of the quantiles is below 1% for df >= 3 at the
usual levels, which is plenty for a test that either passes easily or fails by far.
"""

from __future__ import annotations

from statistics import NormalDist

import numpy as np


def chi_square_statistic(counts: np.ndarray, probs: np.ndarray) -> float:
    """X^2 of observed ``counts`` (shape ``(k,)``) against category probabilities ``probs``."""
    counts, probs = np.asarray(counts, dtype=np.float64), np.asarray(probs, dtype=np.float64)
    if counts.shape != probs.shape or counts.ndim != 1:
        raise ValueError(
            f"counts and probs must be 1-D of the same length; got {counts.shape}, {probs.shape}"
        )
    if np.any(probs <= 0) or abs(probs.sum() - 1.0) > 1e-9:
        raise ValueError("probs must be positive and sum to 1 (drop zero-probability categories first)")
    expected = counts.sum() * probs
    return float(((counts - expected) ** 2 / expected).sum())


def chi_square_quantile(df: int, q: float) -> float:
    """The q-quantile of the chi-square distribution with ``df`` degrees of freedom (Wilson-Hilferty).

    >>> round(chi_square_quantile(10, 0.95), 2)  # exact: 18.31
    18.29
    """
    if df < 1 or not 0 < q < 1:
        raise ValueError(f"need df >= 1 and 0 < q < 1; got df={df}, q={q}")
    c = 2.0 / (9.0 * df)
    return df * (1.0 - c + NormalDist().inv_cdf(q) * c**0.5) ** 3


def chi_square_p_value(statistic: float, df: int) -> float:
    """P(X^2 >= statistic) for ``df`` degrees of freedom (Wilson-Hilferty).

    >>> round(chi_square_p_value(18.31, 10), 3)  # exact: 0.050
    0.05
    """
    if df < 1 or statistic < 0:
        raise ValueError(f"need df >= 1 and statistic >= 0; got df={df}, statistic={statistic}")
    c = 2.0 / (9.0 * df)
    z = ((statistic / df) ** (1.0 / 3.0) - (1.0 - c)) / c**0.5
    return 1.0 - NormalDist().cdf(z)
