"""Fusing the domains' class scores, and the unknown rule (conformal p-values), used by
``bench``'s fused accuracy (:mod:`clfusion.experiment.evaluation`), ``predict``
(:class:`clfusion.model.model.Model`) and ROS (:mod:`clfusion.ros.windows`).

The fusion rule adds calibrated log-posteriors. Raw scores are not comparable across domains
(a Mahalanobis distance over a 2,000-wide feature is not one over 64) nor across strategies,
and a domain that is often wrong should count less than one that is rarely wrong. Each domain
therefore has a temperature ``T`` (:func:`temperature`), fitted on scores of its training rows
that a learner without those rows gives them (held out: ``Model``'s calibration folds,
``Strategy.held_out_scores`` in ``bench``): the ``T`` under which ``softmax(scores / T)`` best
predicts the rows' own classes (Guo et al. 2017's temperature scaling). A domain's
``log_softmax(scores / T)`` (:func:`log_posteriors`) are then its class log-posteriors on one
scale, averaged over its rows of an observation and summed over the domains: the product of
the domains' posteriors, as if the senses erred independently. A sure domain (one class far
ahead on that scale) outweighs an unsure one, which the min-max average that was the rule
before could not see: it weighed every domain the same however sure it was, and lost to the
camera alone on av-digits (docs/experiments.md). A class one domain cannot score takes the
lowest score the domain gives the row, so it can still win on the others.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

#: the temperature's search range, as a factor of the scores' own spread either way: held-out
#: rows that every T separates perfectly leave T at the bottom of it, the domain's spread
#: over 1,000, so such domains weigh as their spreads say rather than without bound
TEMPERATURE_RANGE = 1e3


def log_softmax(z: np.ndarray, axis: int = -1) -> np.ndarray:
    """``z - logsumexp(z)`` along ``axis``, shifted by the maximum first (no overflow)."""
    z = z - np.max(z, axis=axis, keepdims=True)
    return z - np.log(np.sum(np.exp(z), axis=axis, keepdims=True))


def filled(scores: np.ndarray) -> np.ndarray:
    """``scores`` ``(n, C)`` with every non-finite score (a class the domain cannot score)
    replaced by the row's lowest finite one (0 where the row has none)."""
    scores = np.asarray(scores, dtype=np.float64)
    ok = np.isfinite(scores)
    lowest = np.min(np.where(ok, scores, np.inf), axis=-1, keepdims=True)
    return np.where(ok, scores, np.where(np.isfinite(lowest), lowest, 0.0))


def spread(scores: np.ndarray) -> float:
    """The typical size of a score difference within a row: the standard deviation of the
    row-centred :func:`filled` scores (1 where they are all equal)."""
    S = filled(scores)
    if S.size == 0:
        return 1.0
    value = float(np.std(S - S.mean(axis=-1, keepdims=True)))
    return value if value > 0 else 1.0


def temperature(scores: np.ndarray, own: np.ndarray) -> float:
    """The temperature that minimises the negative log-likelihood of the rows' own classes
    (column ``own[i]`` of row ``i``) under ``softmax(scores / T)``: one number, so the domain's
    ranking of classes is unchanged. ``scores`` should be held out (a row scored by a learner
    that had not seen it): in-sample scores are too sure and give too small a ``T``. Searched
    within :data:`TEMPERATURE_RANGE` of :func:`spread`; 1 with no rows."""
    from scipy.optimize import minimize_scalar  # scipy.optimize costs a start-up second

    S, own = filled(scores), np.asarray(own, dtype=np.int64)
    if len(S) == 0 or S.shape[1] < 2:
        return spread(S) if len(S) else 1.0
    scale = spread(S)
    S = S - S.max(axis=1, keepdims=True)
    rows = np.arange(len(S))

    def nll(log_t: float) -> float:
        return float(-np.mean(log_softmax(S / (scale * np.exp(log_t)), axis=1)[rows, own]))

    bound = float(np.log(TEMPERATURE_RANGE))
    found = minimize_scalar(nll, bounds=(-bound, bound), method="bounded")
    return float(scale * np.exp(found.x))


def log_posteriors(scores: np.ndarray, temp: float) -> np.ndarray:
    """A domain's raw scores ``(n, C)`` as class log-posteriors: ``log_softmax(filled / T)``."""
    return log_softmax(filled(scores) / temp, axis=-1)


def posterior(fused: np.ndarray) -> np.ndarray:
    """:func:`fuse`'s summed log-posteriors as the fused posterior probabilities (rows sum to
    1): what ``predict`` and ROS report."""
    return np.exp(log_softmax(np.asarray(fused, dtype=np.float64), axis=-1))


def fuse(
    per_domain: Sequence[np.ndarray],
    temperatures: Sequence[float],
    members: Sequence[np.ndarray] | None = None,
) -> np.ndarray:
    """The fused class scores ``(n, C)`` of ``n`` observations that every domain saw: the sum
    over domains of each domain's :func:`log_posteriors` (the module docstring).

    ``per_domain[j]`` holds domain ``j``'s raw scores (``decision_function``) of its rows,
    ``(rows_j, C)``, and ``temperatures[j]`` its :func:`temperature`. Without ``members`` row
    ``r`` of every domain is observation ``r``; with them ``members[j][i]`` is the observation
    row ``i`` of domain ``j`` belongs to, and every observation needs at least one row in every
    domain (a group's rows, a window's samples), whose log-posteriors are averaged."""
    if len(temperatures) != len(per_domain):
        raise ValueError(f"{len(per_domain)} domains' scores but {len(temperatures)} temperatures")
    logs = [log_posteriors(s, t) for s, t in zip(per_domain, temperatures, strict=True)]
    if members is None:
        return np.sum(logs, axis=0)
    n = 1 + max((int(np.max(m)) for m in members if len(m)), default=-1)
    total = np.zeros((n, logs[0].shape[1]))
    for part, member in zip(logs, members, strict=True):
        member = np.asarray(member, dtype=np.int64)
        count = np.bincount(member, minlength=n)
        if (count == 0).any():
            raise ValueError("every observation needs a row in every domain")
        summed = np.zeros((n, part.shape[1]))
        np.add.at(summed, member, part)
        total += summed / count[:, None]
    return total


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
