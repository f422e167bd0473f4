"""exFeCAM's covariance estimate on degenerate tactile features made from real recordings.

The vendored iCub grasps (``benchmarks/data/icub_grasp/icub_grasp.npz``) become event-like
feature vectors: each grasp resampled to 6 time steps, each taxel (or joint encoder) reading
turned into an on/off event against a threshold, flattened, with dead channels appended (a
sensor that never fires). Most features are then constant within a class, and a class has 14
training rows for hundreds of dimensions: the regime where the issue measured exFeCAM below
nearest-class-mean and the published FeCAM shrinkage near chance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from clfusion_strategies.exfecam import ExFeCAM
from clfusion_strategies.fecam import FeCAM

ARCHIVE = Path(__file__).resolve().parents[1] / "benchmarks/data/icub_grasp/icub_grasp.npz"
#: (domain, archive array, event threshold on the 0-1 scaled reading)
DOMAINS = (("taxels", "taxels", 0.1), ("encoders", "encoders", 0.5))


def _events(arrays: dict, key: str, threshold: float, steps: int = 6, dead: int = 40):
    """One row per grasp: readings scaled to 0-1 (taxels: pressure = 255 - reading), linearly
    resampled to ``steps``, thresholded into events, flattened, then ``dead`` zero channels."""
    bounds = np.r_[0, np.cumsum(arrays["steps"])]
    values = arrays[key].astype(np.float64)
    if key == "taxels":
        values = (255.0 - values) / 100.0
    else:
        values = (values - values.min(0)) / (values.max(0) - values.min(0))
    rows = []
    for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
        seq = values[start:stop]
        old, new = np.linspace(0, 1, len(seq)), np.linspace(0, 1, steps)
        resampled = np.stack([np.interp(new, old, seq[:, c]) for c in range(seq.shape[1])], 1)
        rows.append((resampled > threshold).ravel())
    return np.hstack([np.array(rows, dtype=np.float64), np.zeros((len(rows), dead))])


@pytest.fixture(scope="module")
def grasps() -> dict[str, tuple[np.ndarray, ...]]:
    return event_grasps()


def event_grasps() -> dict[str, tuple[np.ndarray, ...]]:
    """Per domain: train and test rows (14 / 6 per object, the unreliable full_coke dropped)."""
    with np.load(ARCHIVE, allow_pickle=False) as archive:
        arrays = {k: archive[k] for k in archive.files}
    keep = arrays["object"] != "full_coke"
    names = sorted(set(arrays["object"][keep]))
    y = np.array([names.index(o) for o in arrays["object"][keep]])
    train = np.zeros(len(y), dtype=bool)
    rng = np.random.default_rng(0)
    for c in range(len(names)):
        train[rng.permutation(np.flatnonzero(y == c))[:14]] = True
    out = {}
    for domain, key, threshold in DOMAINS:
        X = _events(arrays, key, threshold)[keep]
        out[domain] = (X[train], y[train], X[~train], y[~train])
    return out


def _stream(model, data: dict) -> dict[str, float]:
    """Class-incremental per domain (two experiences of five objects, batches of 8, taxels
    then encoders); final accuracy per domain."""
    for domain, (Xtr, ytr, _, _) in data.items():
        for classes in (range(5), range(5, 10)):
            rows = np.flatnonzero(np.isin(ytr, classes))
            for start in range(0, len(rows), 8):
                idx = rows[start : start + 8]
                model.partial_fit(Xtr[idx], ytr[idx], domain)
            model.end_experience(domain)
    return {d: 100 * np.mean(model.predict(v[2], d) == v[3]) for d, v in data.items()}


def _ncm(Xtr, ytr, Xte, yte) -> float:
    """Nearest-class-mean: Euclidean distance between L2-normalised row and class mean."""

    def unit(a):
        return a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)

    classes = np.unique(ytr)
    means = unit(np.stack([Xtr[ytr == c].mean(0) for c in classes]))
    dist = ((unit(Xte)[:, None, :] - means[None]) ** 2).sum(-1)
    return 100 * np.mean(classes[np.argmin(dist, axis=1)] == yte)


def test_the_data_is_degenerate(grasps):
    for Xtr, ytr, _, _ in grasps.values():
        constant = np.mean([(Xtr[ytr == c].std(0) == 0).mean() for c in np.unique(ytr)])
        assert constant > 0.8  # most features constant within a class
        assert np.bincount(ytr).max() < Xtr.shape[1] / 5  # far fewer rows than dimensions


@pytest.mark.parametrize(
    "params",
    [
        {"mode": "exact", "space": "tukey"},
        {"mode": "paper"},
        pytest.param(
            {"mode": "exact"},  # the default space, unit
            marks=pytest.mark.xfail(
                strict=True,
                reason="space=unit: the L2-normalised event rows lose their within-class "
                "constants (an always-on event becomes 1/|x|, which varies with the row's "
                "norm), and the metric fitted to that variation scores encoders 93.7 against "
                "nearest-class-mean's 98.4 (taxels 88.9, NCM's); open, issue 32",
            ),
        ),
    ],
)
def test_exfecam_is_never_below_nearest_class_mean(grasps, params, one_thread):
    ours = _stream(ExFeCAM(layers=1, **params), grasps)
    for domain, data in grasps.items():
        ncm = _ncm(*data)
        assert ncm > 50
        # one test row of 60 is 1.7 points: at most one row worse than nearest-class-mean
        assert ours[domain] >= ncm - 1.7, (domain, ours[domain], ncm)


def test_fixed_and_published_shrinkage_fall_far_below_on_the_same_data(grasps, one_thread):
    """What the data-driven intensity fixes: the fixed-weight estimate (exFeCAM's previous
    default) and the published one (faithful FeCAM) both lose to nearest-class-mean here."""
    fixed = _stream(ExFeCAM(layers=1, shrinkage="fixed", space="tukey"), grasps)
    published = _stream(FeCAM(), grasps)
    for domain, data in grasps.items():
        ncm = _ncm(*data)
        assert fixed[domain] < ncm - 10, (domain, fixed[domain], ncm)
        assert published[domain] < ncm - 30, (domain, published[domain], ncm)
