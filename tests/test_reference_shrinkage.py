"""exFeCAM's covariance estimate against references that are not the code under test:
scikit-learn's ``oas`` for the OAS intensity, and a 3 x 3 case worked out by hand for the
definite shrinkage, the correlation normalisation and the blend.

The hand case: ``cov = [[2, 1, 0], [1, 2, 0], [0, 0, 2]]``, ``gamma1 = gamma2 = 1``.
V1 (mean diagonal) = 2; V2 (mean of *every* off-diagonal entry, zeros included) = 2/6 = 1/3
(the non-zero ones alone would give 1). Shrunk: ``cov + 2 I + 1/3 (1 - I)``, diagonal 4,
off-diagonal 4/3 and 1/3, positive definite (no eigenvalue clip). Normalised by sd = 2:
diagonal 1, off-diagonal 1/3 and 1/12. Its sample correlation is ``[[1, .5, 0], [.5, 1, 0],
[0, 0, 1]]``: mu = trace / p = 1, alpha = mean of squares = 3.5 / 9 = 7/18, so for n rows the
OAS intensity is ``(alpha + mu^2) / ((n + 1) (alpha - mu^2 / p)) = (25/18) / ((n + 1) / 18)
= 25 / (n + 1)``: 25/101 at n = 100.
"""

from __future__ import annotations

import numpy as np
import pytest
from clfusion_strategies.common.prototypes import oas_intensity, shrink_definite
from clfusion_strategies.exfecam import process_covariance, processed_diagonal

COV = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 2.0]])
CORR = np.array([[1.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 1.0]])
SHRUNK = np.array([[4, 4 / 3, 1 / 3], [4 / 3, 4, 1 / 3], [1 / 3, 1 / 3, 4]])
FIXED = np.array([[1, 1 / 3, 1 / 12], [1 / 3, 1, 1 / 12], [1 / 12, 1 / 12, 1]])
OPTS = {"gamma1": 1.0, "gamma2": 1.0, "floor": 1e-4}


def _rows_with_empirical_covariance(target: np.ndarray, n: int, seed: int) -> np.ndarray:
    """``n`` rows whose biased (1/n) empirical covariance is exactly ``target``: random rows
    centred, whitened to the identity, then coloured by the Cholesky factor of ``target``."""
    Z = np.random.default_rng(seed).normal(size=(n, target.shape[0]))
    Z -= Z.mean(axis=0)
    white = Z @ np.linalg.inv(np.linalg.cholesky(Z.T @ Z / n)).T
    return white @ np.linalg.cholesky(target).T


def test_oas_intensity_of_the_hand_case():
    assert oas_intensity(CORR, 100) == pytest.approx(25 / 101, rel=1e-12)
    assert oas_intensity(CORR, 20) == 1.0  # 25/21 is clipped to 1


def test_oas_intensity_is_sklearns():
    """scikit-learn's ``oas`` of rows whose empirical covariance is the correlation matrix
    (hand case and random ones, every intensity strictly between 0 and 1)."""
    from sklearn.covariance import oas

    X = _rows_with_empirical_covariance(CORR, 100, seed=0)
    assert oas(X)[1] == pytest.approx(25 / 101, rel=1e-10)  # the reference agrees by hand
    rng = np.random.default_rng(1)
    for n, p in [(40, 3), (200, 6), (25, 2)]:
        X = rng.normal(size=(n, p)) @ rng.normal(size=(p, p))
        X = (X - X.mean(axis=0)) / X.std(axis=0)  # empirical covariance = the correlation
        _, want = oas(X)
        assert 0.0 < want < 1.0
        assert oas_intensity(np.corrcoef(X, rowvar=False), n) == pytest.approx(want, rel=1e-10)


def test_definite_shrinkage_v2_is_the_mean_of_every_off_diagonal_entry():
    np.testing.assert_allclose(shrink_definite(COV, 1.0, 1.0), SHRUNK, rtol=1e-12)


def test_processed_covariance_of_the_hand_case():
    fixed = process_covariance(COV, 100, shrinkage="fixed", **OPTS)
    np.testing.assert_allclose(fixed, FIXED, rtol=1e-12)
    rho = 25 / 101
    blended = process_covariance(COV, 100, shrinkage="oas", **OPTS)
    np.testing.assert_allclose(blended, (1 - rho) * FIXED + rho * np.eye(3), rtol=1e-12)
    np.testing.assert_allclose(process_covariance(COV, 20, shrinkage="oas", **OPTS), np.eye(3))


def test_processed_diagonal_of_the_hand_case():
    """The diagonal part of the processed matrix: (gamma1 V1 - gamma2 V2) / (cov_ii + V1)
    = (2 - 1/3) / 4 = 5/12 (the rest, (cov + V2) / 4, is 7/12 on the diagonal: 5/12 + 7/12
    = 1); blended: (1 - rho) 5/12 + rho."""
    opts = {"gamma1": 1.0, "gamma2": 1.0}
    np.testing.assert_allclose(
        processed_diagonal(COV, 100, shrinkage="fixed", **opts), [5 / 12] * 3, rtol=1e-12
    )
    rho = 25 / 101
    np.testing.assert_allclose(
        processed_diagonal(COV, 100, shrinkage="oas", **opts),
        [(1 - rho) * 5 / 12 + rho] * 3,
        rtol=1e-12,
    )
