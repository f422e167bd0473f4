"""exFeCAM's covariance estimate from a class's sample covariance: FeCAM's shrinkage made
definite, a normalisation (FeCAM's correlation, or the unit space's trace) and the OAS blend
towards the identity; and the authors' estimate. Pure functions of a covariance and its row
count, shared by :mod:`clfusion_strategies.exfecam` and the tests that pin them."""

from __future__ import annotations

import numpy as np
from clfusion_strategies.common.prototypes import (
    correlation,
    normalize_cov,
    oas_intensity,
    shrink_definite,
    shrink_published,
    shrink_to_identity,
)


def process_covariance(
    cov: np.ndarray,
    n: int,
    *,
    gamma1: float,
    gamma2: float,
    floor: float,
    shrinkage: str,
    mean: np.ndarray | None = None,
    scale: str = "correlation",
) -> np.ndarray:
    """exFeCAM's covariance estimate from a class's unbiased sample covariance of ``n`` rows
    (see the module docstring): definite shrinkage, normalisation, and for ``oas`` the
    data-driven blend towards the identity. The class's ``mean``, where given, lets the
    intensity tell a constant feature of any magnitude from a live one
    (:func:`~clfusion_strategies.common.prototypes.dead_features`). ``scale``:
    ``correlation`` (FeCAM's: each feature to unit variance) or ``trace`` (the matrix divided
    by its mean variance: the metric keeps which features vary little, the evidence a
    shared covariance brings, while every class's metric has the same trace)."""
    shrunk = shrink_definite(cov, gamma1, gamma2, floor)
    if scale == "trace":
        processed = shrunk / max(float(np.mean(np.diag(shrunk))), np.finfo(float).tiny)
    else:
        processed = normalize_cov(shrunk)
    if shrinkage == "fixed":
        return processed
    return shrink_to_identity(processed, oas_intensity(correlation(cov, mean), n))


def processed_diagonal(
    cov: np.ndarray,
    n: int,
    *,
    gamma1: float,
    gamma2: float,
    shrinkage: str,
    mean: np.ndarray | None = None,
    scale: str = "correlation",
) -> np.ndarray:
    """The diagonal part of :func:`process_covariance`'s result: the processed matrix is this
    diagonal plus the normalised, blended scatter and constant off-diagonal, whose rank is at
    most ``n + 1`` (where the eigenvalue floor did not clip; otherwise the rest is of full
    rank and :func:`~clfusion_strategies.common.prototypes.diagonal_low_rank_factor` declines)."""
    d = cov.shape[0]
    v1 = float(np.mean(np.diag(cov)))
    v2 = float((cov.sum() - np.trace(cov)) / (d * d - d)) if d > 1 else 0.0
    ridge = gamma1 * v1 - gamma2 * v2  # what the shrinkage adds to the diagonal beyond gamma2 v2
    var = np.diag(cov) + gamma1 * v1
    if scale == "trace":
        base = np.full(d, ridge / max(float(np.mean(var)), np.finfo(float).tiny))
    else:
        sd2 = np.where(np.sqrt(np.clip(var, 0.0, None)) > 0, np.clip(var, 0.0, None), 1.0)
        base = ridge / sd2
    if shrinkage == "fixed":
        return base
    rho = oas_intensity(correlation(cov, mean), n)
    return (1.0 - rho) * base + rho


def process_authors(cov: np.ndarray, gamma1: float) -> np.ndarray:
    """The authors' estimate: the published shrinkage once with gamma2 = 0, normalised."""
    return normalize_cov(shrink_published(cov, gamma1, 0.0))
