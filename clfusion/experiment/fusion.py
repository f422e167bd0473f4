"""Fusing the domains' class scores, and the unknown rule (conformal p-values), used by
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

import functools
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


#: fewest calibration scores a class needs to be judged (fewer: every finite score fits it)
MIN_CALIBRATION = 3


def _scale(cal: np.ndarray) -> tuple[float, float]:
    """A class's calibration median and the divisor :func:`standardise` uses: their median
    absolute deviation, 1 where that is 0."""
    centre = float(np.median(cal))
    spread = float(np.median(np.abs(cal - centre)))
    return centre, (spread if spread > 0 else 1.0)


def standardise(scores: np.ndarray, cal: np.ndarray) -> np.ndarray:
    """Scores on a class's own scale: minus its calibration scores' median, over their median
    absolute deviation (1 where that is 0), so classes of wider or narrower spread compare."""
    centre, divisor = _scale(cal)
    return (scores - centre) / divisor


def class_pvalues(
    scores: np.ndarray, calibration: Sequence[np.ndarray | None], per_class: bool = True
) -> np.ndarray:
    """Per row and class, the conformal p-value of the row's score to that class ``(n, C)``.

    ``calibration[j]`` holds class ``j``'s own rows' out-of-sample scores. Each class's scores
    are put on its own scale (:func:`standardise`) and the classes' standardised calibration
    scores pooled (``m`` of them); the p-value is ``(1 + k) / (m + 1)`` with ``k`` of the pooled
    scores at most the row's standardised score: the share of the known classes' calibration
    rows at least as far, on their own class's scale, from their class as the row is from
    this one. Pooling makes ``alpha = 0.05`` reachable with a few rows per class (a class's
    own 30 rows could flag only below their minimum). A class with fewer than
    :data:`MIN_CALIBRATION` scores gives 1 to every finite score; a non-finite score (a class
    the domain cannot score) gives NaN: no evidence (:func:`combine_pvalues` leaves it out).
    With ``per_class`` False the scores are pooled as they are (no class scale): the p-value is
    then the share of calibration rows whose own-class score is at most the row's, which ranks
    rows as the raw score does (:func:`clfusion.model.calibration.choose_scale` picks)."""
    scores = np.asarray(scores, dtype=np.float64)
    out = np.full(scores.shape, np.nan)
    scales, pooled = _pooled(tuple(_key(cal) for cal in calibration), per_class)
    for j, scale in enumerate(scales):
        col = scores[..., j]
        ok = np.isfinite(col)
        if scale is None:
            out[..., j] = np.where(ok, 1.0, np.nan)
            continue
        z = (np.where(ok, col, 0.0) - scale[0]) / scale[1]
        below = np.searchsorted(pooled, z, side="right")
        out[..., j] = np.where(ok, (1.0 + below) / (len(pooled) + 1.0), np.nan)
    return out


def _key(cal: np.ndarray | None) -> tuple[str, bytes] | None:
    """A class's calibration scores as a hashable key of their exact content (dtype, bytes)."""
    if cal is None:
        return None
    arr = np.ascontiguousarray(cal)
    return arr.dtype.str, arr.ravel().tobytes()


@functools.lru_cache(maxsize=64)
def _pooled(
    keys: tuple[tuple[str, bytes] | None, ...], per_class: bool = True
) -> tuple[list[tuple[float, float] | None], np.ndarray]:
    """Per class its scale (centre and divisor: :func:`_scale` of its float64 scores, or ``(0,
    1)`` without ``per_class``; ``None``: fewer than :data:`MIN_CALIBRATION`, not judged) and
    the sorted pooled scaled calibration scores. Cached by content: a model's calibration is
    the same at every call (a ROS window asks four times), and what is cached depends on
    nothing but those bytes."""
    cals = [None if k is None else np.frombuffer(k[1], dtype=np.dtype(k[0])) for k in keys]
    scales = [
        (_scale(np.asarray(c, dtype=np.float64)) if per_class else (0.0, 1.0))
        if c is not None and len(c) >= MIN_CALIBRATION
        else None
        for c in cals
    ]
    usable = [(np.asarray(c, dtype=np.float64), s) for c, s in zip(cals, scales, strict=True) if s]
    parts = [(c - s[0]) / s[1] for c, s in usable]
    pooled = np.sort(np.concatenate([np.zeros(0), *parts]))
    pooled.setflags(write=False)
    return scales, pooled


def combine_pvalues(per_domain: Sequence[np.ndarray]) -> np.ndarray:
    """Per observation and class, one p-value from the domains' (Fisher's method: ``-2 sum
    log p`` against chi-square with ``2k`` degrees of freedom, ``k`` the domains that could
    score the class; NaN where none could). One class must be typical in every domain at once,
    so an object that looks like one class to one sensor and like another to the next is
    rejected, which neither domain alone can see."""
    stack = np.stack([np.asarray(p, dtype=np.float64) for p in per_domain])
    have = np.isfinite(stack)
    k = have.sum(axis=0)
    half = -np.log(np.where(have, np.maximum(stack, 1e-300), 1.0)).sum(axis=0)  # T / 2
    term = np.ones_like(half)
    total = np.ones_like(half)
    for i in range(1, int(k.max(initial=0))):  # sf of chi2(2k) at 2 * half, closed form
        term = term * half / i
        total = total + np.where(i < k, term, 0.0)
    return np.where(k > 0, np.minimum(np.exp(-half) * total, 1.0), np.nan)


def known_pvalue(pvalues: np.ndarray) -> np.ndarray:
    """Per row, the largest class p-value (:func:`class_pvalues`): how typical the row is of
    the class it fits best; 0 where no class could be scored."""
    p = np.asarray(pvalues, dtype=np.float64)
    return np.max(np.where(np.isfinite(p), p, 0.0), axis=-1)


def unknown(pvalue: np.ndarray, alpha: float) -> np.ndarray:
    """Whether a row is unknown: its :func:`known_pvalue` below ``alpha`` (``1 -
    unknown_quantile``): at most ``alpha`` of a known class's rows are flagged
    (``docs/model.md``, "Unknown objects")."""
    return np.asarray(pvalue) < alpha


def unknown_rows(
    scores: np.ndarray,
    calibration: Sequence[np.ndarray | None],
    alpha: float,
    per_class: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """A strategy's per-class scores ``(n, C)`` (higher: closer; ``-distance`` for prototype
    strategies) to each row's :func:`known_pvalue` and unknown flag, against per-class
    calibration scores: the one test for a row far from every class, for whoever has scores
    (``predict``, ROS, or a learner keeping far rows from being pseudo-labelled)."""
    p = known_pvalue(class_pvalues(scores, calibration, per_class))
    return p, unknown(p, alpha)
