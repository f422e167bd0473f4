"""Continual-learning metrics, all in percent.

a_t: accuracy after experience t of a domain on that domain's test samples of every class seen
so far in it; A_T: mean of a_t over a domain's experiences; A_D: mean of A_T over domains (the
paper's Eq. 1). The accuracy matrix R[i, j] is the accuracy on experience j's test samples after
learning experience i (NaN for j > i); forgetting of experience j is the largest drop from its
best earlier accuracy to its accuracy at the end of the stream.
"""

from __future__ import annotations

import numpy as np


def accuracy(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    return float(100.0 * np.mean(y_true == y_pred)) if len(y_true) else float("nan")


def forgetting(matrix: np.ndarray) -> np.ndarray:
    """Per experience (all but the last): max over rows i in [j, T-1) of R[i, j] minus R[T-1, j]."""
    last = matrix.shape[0] - 1
    out = []
    for j in range(last):
        best = np.nanmax(matrix[j:last, j])
        out.append(best - matrix[last, j])
    return np.array(out)


def normalise_scores(scores: np.ndarray) -> np.ndarray:
    """Per sample, finite scores rescaled to [0, 1] (1 = best class), unknown classes 0, so
    scores of different domains and strategies can be averaged."""
    finite = np.isfinite(scores)
    lo = np.where(finite, scores, np.inf).min(axis=1, keepdims=True)
    hi = np.where(finite, scores, -np.inf).max(axis=1, keepdims=True)
    span = np.where(hi > lo, hi - lo, 1.0)
    out = np.where(finite, (scores - lo) / span, 0.0)
    return np.where(finite & (hi == lo), 1.0, out)


def mean_std(values: list[float]) -> dict[str, float]:
    """Mean and sample standard deviation (0 for one value) over seeds."""
    arr = np.asarray(values, dtype=float)
    std = float(np.std(arr, ddof=1)) if arr.size > 1 else 0.0
    return {"mean": float(np.mean(arr)), "std": std}
