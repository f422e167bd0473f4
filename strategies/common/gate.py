"""The distance gate of pseudo-labelling: whether an unlabeled row may join its candidate class.

Kept apart from any one strategy so that a calibrated unknown score of the model can later
share it. A row passes when (1) the candidate class is its nearest class among every class of
the domain, so a row of an earlier experience's class goes to that class and is rejected, and
(2) its distance to that class is within the class's own distance distribution: at most the
``quantile`` of the distances of the class's *held-out* labeled rows (rows scored against the
class's statistics without them, which is what a new row of the class looks like). A row of a
class not learned yet lies beyond that limit unless it resembles the class's own rows, so under
``pool`` routing (where such rows are offered) it is rejected.
"""

from __future__ import annotations

import numpy as np


def calibrated_limit(held_out: np.ndarray, quantile: float) -> float:
    """The class's limit: the ``quantile`` of its held-out rows' distances; without any held-out
    distance, 0 (nothing passes: a class with no calibration takes no pseudo-label)."""
    return float(np.quantile(held_out, quantile)) if held_out.size else 0.0


def distance_gate(
    dist: np.ndarray, classes: np.ndarray, candidate: np.ndarray, limits: dict[int, float]
) -> np.ndarray:
    """Rows (of ``dist``: rows x sorted ``classes``) whose nearest class is their ``candidate``
    and whose distance to it is at most the candidate's limit (a class without a limit: no)."""
    nearest = classes[np.argmin(dist, axis=1)]
    column = np.searchsorted(classes, candidate)
    mine = dist[np.arange(len(dist)), np.minimum(column, len(classes) - 1)]
    limit = np.array([limits.get(int(c), -np.inf) for c in candidate])
    return (nearest == candidate) & (mine <= limit)
