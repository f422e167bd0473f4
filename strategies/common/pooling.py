"""Pooling a domain's class covariances (regularised discriminant analysis, Friedman 1989):
each class's covariance blended with the domain's pooled within-class one, so that a class of
few rows borrows the shape its domain's classes share, and every class's metric stays on one
scale. Everything here is a function of the classes' streaming moments (counts, means,
scatters), so a pooled estimate is exact under any batching, ``merge`` and reload, and is never
saved (exFeCAM's ``pool``, :mod:`clfusion_strategies.exfecam`)."""

from __future__ import annotations

import numpy as np
from clfusion_strategies.common.prototypes import RunningMoments


def pooled_scatter(moments: list[RunningMoments], dim: int) -> tuple[np.ndarray, int]:
    """The pooled within-class scatter of a domain's classes and its degrees of freedom: the
    sum of the classes' scatters and ``sum(n_c) - C`` (a class of one row adds neither).
    A sum of the per-class sufficient statistics, so it is exact under any batching, a
    :meth:`RunningMoments.merge` or a reload, and never needs to be saved."""
    scatter = np.zeros((dim, dim))
    dof = 0
    for m in moments:
        if m.n >= 2:
            scatter += m.m2
            dof += m.n - 1
    return scatter, dof


def pool_weight(n: int, pool_dof: int, dim: int, pool: float | None) -> float:
    """The weight ``a`` of the pooled covariance in a class's ``(1 - a) S_c + a S_pooled``:
    ``pool`` where given, else the rule ``a = d / (d + n - 1)`` (the pooled covariance as
    a prior worth ``d`` degrees of freedom, Friedman's regularised discriminant analysis
    with the pool as a pseudo-count): a class's own covariance takes over only once its
    rows are of the order of the dimension, the point where its covariance can be
    estimated at all. A rule of the counts only, so it is exact under any batching and
    merge. (Measured against the pool's own degrees of freedom as the pseudo-count, which
    gives ``a = C / (C + 1)`` at equal counts whatever the rows: the same A_D on icub-grasp
    and av-digits; this one also tends to the per-class estimate as rows grow.) A class of
    fewer than two rows has no covariance of its own (``a`` is 1); a domain without a
    pooled scatter keeps the class's (``a`` is 0)."""
    if pool_dof <= 0:
        return 0.0
    if n < 2:
        return 1.0
    if pool is not None:
        return float(pool)
    return dim / (dim + n - 1.0)


def blend_pooled(
    moments: RunningMoments, pooled: tuple[np.ndarray, int], weight: float
) -> tuple[np.ndarray, float]:
    """``(1 - weight) S_c + weight S_pooled`` for a class of ``moments`` in a domain whose
    :func:`pooled_scatter` is ``pooled``, and the row count it is worth: the blend is
    ``w_c S_c + w_o S_o`` with ``S_o`` the other classes' pooled covariance, two independent
    estimates, so its degrees of freedom are ``1 / (w_c^2 / dof_c + w_o^2 / dof_o)``
    (Satterthwaite's), which the OAS intensity then reads as ``dof + 1`` rows. At weight 0
    it is the class's covariance and row count exactly."""
    own = moments.covariance()
    if weight == 0.0:
        return own, float(moments.n)
    scatter, dof = pooled
    own_dof = max(moments.n - 1, 0)
    other_dof = dof - own_dof
    blend = (1.0 - weight) * own + weight * scatter / dof
    w_other = weight * other_dof / dof
    w_own = 1.0 - w_other
    spread = (w_own**2 / own_dof if own_dof else 0.0) + (
        w_other**2 / other_dof if other_dof else 0.0
    )
    return blend, (1.0 / spread if spread > 0 else float(dof)) + 1.0
