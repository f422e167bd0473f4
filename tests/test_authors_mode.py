"""``mode=authors`` scores as the authors' ``test_phase`` does: the L2-normalised row against
the stored mean as it is (the mean of the class's L2-normalised rows, not normalised again),
through the pseudo-inverse of the shrunk (gamma2 = 0), normalised covariance of the first
batch. Worked here with numpy alone."""

from __future__ import annotations

import numpy as np
from clfusion_strategies.exfecam import ExFeCAM


def _by_hand(rows: np.ndarray, test: np.ndarray) -> np.ndarray:
    unit = rows / np.linalg.norm(rows, axis=1, keepdims=True)
    mean = unit.mean(axis=0)
    cov = np.cov(unit, rowvar=False)
    shrunk = cov + np.mean(np.diag(cov)) * np.eye(len(cov))  # gamma1 = 1, gamma2 = 0
    sd = np.sqrt(np.diag(shrunk))
    inverse = np.linalg.pinv(shrunk / np.outer(sd, sd), rtol=len(cov) * np.finfo(float).eps)
    x = test / np.linalg.norm(test, axis=1, keepdims=True)
    diff = x - mean
    return -np.einsum("nd,de,ne->n", diff, inverse, diff)


def test_authors_mode_scores_against_the_stored_mean_unnormalised():
    rng = np.random.default_rng(0)
    a = rng.normal(loc=2.0, size=(12, 5))
    b = rng.normal(loc=-1.0, size=(12, 5))
    test = rng.normal(size=(7, 5))
    model = ExFeCAM(mode="authors")
    model.partial_fit(np.vstack([a, b]), np.repeat([0, 1], 12), "d")
    model.end_experience("d")
    got = model.decision_function(test, "d")
    want = np.stack([_by_hand(a, test), _by_hand(b, test)], axis=1)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)  # float32 factors
    # the mean of unit rows is shorter than 1: normalising it again scores otherwise
    assert np.linalg.norm(model.prototype("d", 0)[0]) < 0.99
