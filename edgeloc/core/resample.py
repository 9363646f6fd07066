"""Low-variance (systematic) resampling and particle-weight helpers.

:func:`low_variance` returns ``n`` indices drawn in proportion to the weights from one random
offset of the injected Generator (O(N)); :func:`normalise_log_weights` and
:func:`effective_sample_size` serve the filter. Notes: docs/localization.md §Resampling.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def normalise_log_weights(log_w: ArrayLike) -> NDArray[np.float64]:
    """Normalised weights from log-weights, stable for very negative values."""
    lw = np.asarray(log_w, dtype=np.float64)
    top = lw.max()
    if np.isfinite(top) and top > -np.inf:
        w = np.exp(lw - top)
        total = w.sum()
        if np.isfinite(total):  # no NaN and no +inf among the log-weights
            return w / total
    finite = np.isfinite(lw)
    if not finite.any():
        return np.full(lw.shape, 1.0 / lw.size)
    w = np.exp(lw - lw[finite].max())
    w[~finite] = 0.0
    return w / w.sum()


def low_variance(weights: ArrayLike, n: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """Indices of ``n`` particles drawn by systematic resampling from ``weights``."""
    w = np.asarray(weights, dtype=np.float64)
    total = w.sum()
    if not total > 0:
        raise ValueError("low_variance: weights must have a positive sum")
    cumulative = np.cumsum(w / total)
    cumulative[-1] = 1.0  # guard against round-off leaving the last pointer unmatched
    pointers = np.arange(n, dtype=np.float64)
    pointers += rng.random()
    pointers /= n
    idx = np.searchsorted(cumulative, pointers, side="right")
    return np.minimum(idx, w.size - 1, out=idx)


def effective_sample_size(weights: ArrayLike) -> float:
    """``1 / Σ w²`` of normalised weights: N for uniform weights, 1 for a single spike."""
    w = np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    return float(1.0 / np.dot(w, w))
