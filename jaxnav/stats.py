"""The bootstrap: every 95 % interval the project prints comes from here (the shared evaluation's
paired differences in `eval.report`, the noise model's validation in `jaxnav.noise`).

Two ways to draw a resample of n units (episodes, sequences), both from numpy's generator so that
a seed gives the same intervals: `resampled_rows`, n indices drawn with replacement (for figures
recomputed on each resample), and `resample_weights`, how often each unit is drawn (for figures
that are sums over units: one matrix product serves every draw).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator

import numpy as np

LEVELS = (2.5, 97.5)  # percent: the 95 % interval's ends


def resampled_rows(rng: np.random.Generator, n: int, resamples: int) -> Iterator[np.ndarray]:
    """`resamples` arrays of n indices in [0, n), each drawn with replacement."""
    for _ in range(resamples):
        yield rng.integers(0, n, n)


def resample_weights(rng: np.random.Generator, n: int, draws: int) -> np.ndarray:
    """(draws, n) float: how many times each of the n units is drawn in each resample of n."""
    return rng.multinomial(n, np.full(n, 1 / n), size=draws).astype(float)


def interval(draws, axis: int = 0) -> np.ndarray:
    """The 95 % interval (2, ...) of bootstrap `draws` along `axis`, ignoring NaN (an empty resample)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices: a bin empty in every resample
        return np.nanpercentile(draws, LEVELS, axis=axis)
