"""Fusing the domains' class scores, and the unknown rule: one function each, used by
``bench``'s fused accuracy (:mod:`clfusion.experiment.evaluation`), ``predict``
(:class:`clfusion.model.model.Model`) and ROS (:mod:`clfusion.ros.windows`).

The fusion rule is the min-max-normalised average: each row's scores are rescaled to [0, 1]
(:func:`clfusion.experiment.metrics.normalise_scores`: 1 the row's best class, 0 its worst and
any class the domain cannot score), averaged over a domain's rows of the observation, then
over the domains. Raw scores are not comparable across domains (a Mahalanobis distance over
a 2,000-wide feature is not one over 64) nor across strategies; the rescaled ones are, so
every domain weighs the same and a class one domain does not know can still win on the
others.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from clfusion.experiment.metrics import normalise_scores


def fuse(
    per_domain: Sequence[np.ndarray], members: Sequence[np.ndarray] | None = None
) -> np.ndarray:
    """The fused class scores ``(n, C)`` of ``n`` observations that every domain saw.

    ``per_domain[j]`` holds domain ``j``'s raw scores (``decision_function``) of its rows,
    ``(rows_j, C)``. Without ``members`` row ``r`` of every domain is observation ``r``; with
    them ``members[j][i]`` is the observation row ``i`` of domain ``j`` belongs to, and every
    observation needs at least one row in every domain (a group's rows, a window's samples)."""
    norm = [normalise_scores(np.asarray(s, dtype=np.float64)) for s in per_domain]
    if members is None:
        return np.mean(norm, axis=0)
    n = 1 + max((int(np.max(m)) for m in members if len(m)), default=-1)
    parts = []
    for scores, member in zip(norm, members, strict=True):
        member = np.asarray(member, dtype=np.int64)
        count = np.bincount(member, minlength=n)
        if (count == 0).any():
            raise ValueError("every observation needs a row in every domain")
        total = np.zeros((n, scores.shape[1]))
        np.add.at(total, member, scores)
        parts.append(total / count[:, None])
    return np.mean(parts, axis=0)


def unknown(scores: np.ndarray, cuts: np.ndarray) -> np.ndarray:
    """Per row of ``scores`` ``(n, C)`` (or one row ``(C,)``), whether it is unknown: below
    the cut of every class (``cuts`` ``(C,)``, ``-inf`` for a class without one), a
    non-finite score counting as below (``docs/model.md``, "Unknown objects")."""
    scores = np.asarray(scores, dtype=np.float64)
    return np.all((scores < cuts) | ~np.isfinite(scores), axis=-1)
