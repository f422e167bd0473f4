"""clfusion's ``fecam`` against an independent implementation of the official FeCAM code.

The reference is Avalanche 0.6's ``FeCAMClassifier`` with its own statistics pipeline
(``apply_transforms``, ``compute_means``, ``compute_covariance``, ``apply_cov_transforms``, as
``avalanche/training/plugins/update_fecam.py`` chains them), on fixed real features: the
vendored av-digits images (``benchmarks/data/av_digits/vision``, the tests' 160 per digit,
``realdata.image_paths``) as 7x7 mean-pooled pixels, 100 per class for training and 60 for
testing, learned in two experiences (digits 0-4, then 5-9), so the official code's first-task
rule is behind us.

Where the two coincide, and where they differ:

* the covariance is the same definition (unbiased covariance of Tukey-transformed features,
  the published shrinkage twice, correlation normalisation), so the processed matrices match;
* the class mean differs: the official code (and clfusion) Tukey-transforms the mean of the
  raw features, Avalanche averages the Tukey-transformed features. With Avalanche fed the
  official mean instead, the distances match to float32 precision (Avalanche computes in
  float32 through ``torch.linalg.pinv``, clfusion in float64);
* the first task: the official code scores it with its trained linear head, which neither
  Avalanche (always Mahalanobis) nor clfusion (nearest-class-mean, see ``strategies/fecam.py``)
  has; the final accuracy below is measured after the second experience, where all three
  agree on the rule.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from clfusion_strategies.common.prototypes import (
    normalize_cov,
    sample_covariance,
    shrink_official,
    tukey,
)
from clfusion_strategies.fecam import FeCAM
from needs import installed
from realdata import image_paths

VISION = Path(__file__).resolve().parents[1] / "benchmarks" / "data" / "av_digits"

pytestmark = installed("avalanche")  # the reference is Avalanche's FeCAMClassifier


@pytest.fixture(scope="module")
def digits() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """7x7 mean-pooled pixels of the tests' 160 images of each digit (``realdata``), in
    manifest order: 100 train, 60 test per class."""
    from PIL import Image

    with open(VISION / "manifest.csv", newline="") as fh:
        vision = [r for r in csv.DictReader(fh) if r["modality"] == "vision"]
    rows = [r for r in vision if r["path"] in image_paths()]
    X = np.stack(
        [
            np.asarray(Image.open(VISION / r["path"]), dtype=np.float64)
            .reshape(7, 4, 7, 4)
            .mean(axis=(1, 3))
            .ravel()
            / 255.0
            for r in rows
        ]
    )
    y = np.array([int(r["label"]) for r in rows])
    train = np.zeros(len(y), dtype=bool)
    for c in range(10):
        train[np.flatnonzero(y == c)[:100]] = True
    return X[train], y[train], X[~train], y[~train]


def _fit_clfusion(Xtr: np.ndarray, ytr: np.ndarray) -> FeCAM:
    model = FeCAM()
    for classes in ((0, 1, 2, 3, 4), (5, 6, 7, 8, 9)):
        rows = np.isin(ytr, classes)
        for start in range(0, rows.sum(), 32):  # batches, as the runner feeds them
            model.partial_fit(Xtr[rows][start : start + 32], ytr[rows][start : start + 32], "v")
        model.end_experience("v")
    return model


def _avalanche(Xtr: np.ndarray, ytr: np.ndarray, official_mean: bool):
    import torch

    from clfusion.interop.compat import import_avalanche

    import_avalanche()
    from avalanche.models import FeCAMClassifier
    from avalanche.models.fecam import compute_covariance, compute_means

    clf = FeCAMClassifier()
    feats = torch.tensor(Xtr, dtype=torch.float32)
    labels = torch.tensor(ytr)
    transformed = clf.apply_transforms(feats)
    means = compute_means(transformed, labels)
    if official_mean:  # tukey(mean of raw features), as the official _mahalanobis does
        raw = compute_means(feats, labels)
        means = {k: clf.apply_transforms(v) for k, v in raw.items()}
    clf.replace_class_means_dict(means)
    clf.replace_class_cov_dict(clf.apply_cov_transforms(compute_covariance(transformed, labels)))
    clf.eval()
    return clf


def _avalanche_scores(clf, X: np.ndarray) -> np.ndarray:
    import torch

    with torch.no_grad():
        return clf(torch.tensor(X, dtype=torch.float32)).numpy().astype(np.float64)


def _accuracy(scores: np.ndarray, y: np.ndarray) -> float:
    return 100 * float(np.mean(np.argmax(scores, axis=1) == y))


def test_fecam_final_accuracy_matches_avalanche_within_half_a_point(digits, one_thread):
    """Against Avalanche with the official class mean: the same accuracy to 0.5 point. Stock
    Avalanche (mean of Tukey-transformed features) is a different estimator; it lands within
    a few points (1.7 on these features), which is the size of that one difference."""
    Xtr, ytr, Xte, yte = digits
    ours = 100 * np.mean(_fit_clfusion(Xtr, ytr).predict(Xte, "v") == yte)
    official = _accuracy(_avalanche_scores(_avalanche(Xtr, ytr, official_mean=True), Xte), yte)
    stock = _accuracy(_avalanche_scores(_avalanche(Xtr, ytr, official_mean=False), Xte), yte)
    assert ours > 50  # a real classifier, not two equally broken ones
    assert abs(ours - official) <= 0.5, (ours, official)
    assert abs(ours - stock) <= 3.0, (ours, stock)


def test_fecam_distances_match_avalanche_with_the_official_mean(digits, one_thread):
    Xtr, ytr, Xte, _ = digits
    model = _fit_clfusion(Xtr, ytr)
    ref = _avalanche(Xtr, ytr, official_mean=True)
    for cls in (0, 7):  # the processed covariance: the same definition in both
        ours = normalize_cov(shrink_official(sample_covariance(tukey(Xtr[ytr == cls], 0.5))))
        np.testing.assert_allclose(ours, ref.class_cov_dict[cls].numpy(), rtol=2e-4, atol=1e-6)
    ours = -model.decision_function(Xte, "v")
    theirs = -_avalanche_scores(ref, Xte)
    np.testing.assert_allclose(ours, theirs, rtol=2e-3, atol=2e-3 * np.abs(theirs).max())
    assert (np.argmax(-ours, axis=1) == np.argmax(-theirs, axis=1)).mean() >= 0.995
