"""exFeCAM on degenerate data never falls below nearest-class-mean (issue 23).

A feature constant at a value other than 0 or 1 is not computed with variance 0: the rounding
of its mean leaves about ``(eps * value)**2``. Judged dead only at ``<= 0``, such a feature kept
its noise correlations, which pulled the OAS intensity from 1 to about 0.16 and the accuracy
far below nearest-class-mean (before the fix, on :func:`constant_features`: 46.2 against 60.6
at 0.3, 40.3 against 60.6 at 1e3). The dead-feature rule is now relative to scale
(:func:`~clfusion_strategies.common.prototypes.dead_features`).
"""

from __future__ import annotations

import numpy as np
import pytest
from clfusion_strategies.common.prototypes import correlation, dead_features, tukey
from clfusion_strategies.exfecam import ExFeCAM
from test_shrinkage import _ncm, _stream, event_grasps

#: percentage points exFeCAM may lose to nearest-class-mean (the issue's bound)
SLACK = 0.5


def constant_features(
    value: float,
    *,
    share: float = 0.8,
    classes: int = 8,
    dim: int = 300,
    train: int = 15,
    test: int = 40,
    seed: int = 0,
) -> tuple[np.ndarray, ...]:
    """Train and test rows: ``share`` of the features constant at ``value`` in every row, the
    rest Gaussian class means (scale 0.3) plus unit noise; ``train`` rows per class."""
    rng = np.random.default_rng(seed)
    dead = int(round(share * dim))
    means = 0.3 * rng.normal(size=(classes, dim - dead))

    def rows(n: int) -> tuple[np.ndarray, np.ndarray]:
        y = np.repeat(np.arange(classes), n)
        X = np.full((len(y), dim), float(value))
        X[:, dead:] = means[y] + rng.normal(size=(len(y), dim - dead))
        return X, y

    return (*rows(train), *rows(test))


def nearest_class_mean(Xtr, ytr, Xte, yte, beta: float = 0.5) -> float:
    """Accuracy of nearest-class-mean in exFeCAM's feature space (Tukey, then L2): what
    exFeCAM's distance becomes at OAS intensity 1."""
    return _ncm(tukey(Xtr, beta), ytr, tukey(Xte, beta), yte)


def exfecam(Xtr, ytr, Xte, yte, batch: int | None = None, **params) -> float:
    """Accuracy of exFeCAM learning one domain (in batches of ``batch`` rows, shuffled), in
    ``space=tukey`` unless told: the space where a constant stays constant (the unit space's
    L2 normalisation makes it ``value / |x|``; ``test_the_unit_space_loses_the_guarantee``)."""
    model = ExFeCAM(**{"space": "tukey", **params})
    order = np.random.default_rng(1).permutation(len(ytr))
    step = batch or len(ytr)
    for start in range(0, len(ytr), step):
        idx = order[start : start + step]
        model.partial_fit(Xtr[idx], ytr[idx], "d")
    model.end_experience("d")
    return 100 * np.mean(model.predict(Xte, "d") == yte)


def test_dead_feature_rule_on_a_hand_made_covariance():
    # feature 0 live (variance 4), feature 1 a constant's rounding (4e-32), feature 2 a
    # rounding-negative variance, feature 3 live but small (1e-6: a millionth, not dead)
    variances = np.array([4.0, 4e-32, -1e-18, 1e-6])
    np.testing.assert_array_equal(dead_features(variances), [False, True, True, False])
    # scale-free: the same features at any scale get the same verdict
    np.testing.assert_array_equal(dead_features(1e8 * variances), [False, True, True, False])
    # a constant 1e9 among features of variance 1e-6: its rounding variance (1e-14) is above
    # a millionth of the largest, so only its mean shows it is a constant
    lonely = np.array([1e-6, 1e-14])
    np.testing.assert_array_equal(dead_features(lonely), [False, False])
    np.testing.assert_array_equal(dead_features(lonely, np.array([0.0, 1e9])), [False, True])
    np.testing.assert_array_equal(dead_features(np.zeros(3)), [True, True, True])


def test_correlation_drops_a_dead_features_noise_correlation():
    sd = np.sqrt(np.array([4.0, 1e-32]))
    cov = np.array([[1.0, 0.9], [0.9, 1.0]]) * np.outer(sd, sd)  # noise "correlation" 0.9
    np.testing.assert_allclose(correlation(cov), np.eye(2), atol=0)


@pytest.mark.parametrize("value", [0.0, 0.3, 1.0, 1e3])
def test_constant_features_at_any_value(value, one_thread):
    data = constant_features(value)
    ncm = nearest_class_mean(*data)
    assert ncm > 50
    assert exfecam(*data) >= ncm - SLACK, value


@pytest.mark.parametrize("value", [0.3, 1e3])
def test_constant_features_in_paper_mode(value, one_thread):
    """One batch: the paper's rule on the batch's ``np.cov``, not the streaming moments."""
    data = constant_features(value)
    assert exfecam(*data, mode="paper") >= nearest_class_mean(*data) - SLACK


@pytest.mark.parametrize("batch", [4, 8])
def test_constant_features_learned_in_batches(batch, one_thread):
    """The streaming moments merged batch by batch round a constant differently."""
    data = constant_features(0.3)
    assert exfecam(*data, batch=batch) >= nearest_class_mean(*data) - SLACK


@pytest.mark.parametrize("value", [0.3, 1e3])
@pytest.mark.parametrize("share", [0.5, 0.95])
def test_any_share_of_constant_features(share, value, one_thread):
    data = constant_features(value, share=share)
    assert exfecam(*data) >= nearest_class_mean(*data) - SLACK


def test_constants_of_different_values_side_by_side(one_thread):
    """Each dead column its own constant, from 1e-3 to 1e3: no single scale to judge by."""
    Xtr, ytr, Xte, yte = constant_features(0.0)
    dead = int(round(0.8 * Xtr.shape[1]))
    values = np.logspace(-3, 3, dead)
    Xtr[:, :dead], Xte[:, :dead] = values, values
    data = (Xtr, ytr, Xte, yte)
    assert exfecam(*data) >= nearest_class_mean(*data) - SLACK


def test_fewer_rows_than_dimensions_with_constants(one_thread):
    data = constant_features(0.3, train=3)
    assert exfecam(*data) >= nearest_class_mean(*data) - SLACK


@pytest.mark.parametrize(("value", "share"), [(0.0, 0.8), (0.3, 0.8), (0.3, 0.0)])
def test_duplicated_features(value, share, one_thread):
    """Every informative column twice: a singular covariance."""
    Xtr, ytr, Xte, yte = constant_features(value, share=share)
    live = slice(int(round(share * Xtr.shape[1])), None)
    data = (np.hstack([Xtr, Xtr[:, live]]), ytr, np.hstack([Xte, Xte[:, live]]), yte)
    assert exfecam(*data) >= nearest_class_mean(*data) - SLACK


@pytest.mark.parametrize("train", [3, 15])
def test_fewer_rows_than_dimensions_without_constants(train, one_thread):
    data = constant_features(0.3, share=0.0, train=train)
    assert exfecam(*data) >= nearest_class_mean(*data) - SLACK


@pytest.fixture(scope="module")
def scaled_grasps() -> dict[str, tuple[np.ndarray, ...]]:
    """The event fixture of ``test_shrinkage`` with events of 0.3 instead of 1."""
    return {
        domain: (0.3 * Xtr, ytr, 0.3 * Xte, yte)
        for domain, (Xtr, ytr, Xte, yte) in event_grasps().items()
    }


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_scaled_events_are_never_below_nearest_class_mean(scaled_grasps, mode, one_thread):
    """Before the fix (exact mode): encoders 93.7 against 98.4, taxels 87.3 against 88.9."""
    space = {"space": "tukey"} if mode == "exact" else {}
    ours = _stream(ExFeCAM(mode=mode, layers=1, **space), scaled_grasps)
    for domain, data in scaled_grasps.items():
        ncm = _ncm(*data)
        assert ours[domain] >= ncm - SLACK, (domain, ours[domain], ncm)


def test_the_unit_space_loses_the_guarantee():
    """The default ``space=unit`` estimates on L2-normalised rows, where 80% of features
    constant at 0.3 become ``0.3 / |x|``: measured 47.8 against nearest-class-mean's 60.6
    (``space=tukey``: 60.6). The limitation the docs state (docs/strategies.md); the day it is
    mended this fails, and the docs and this test change together."""
    data = constant_features(0.3)
    ncm = nearest_class_mean(*data)
    assert ncm == pytest.approx(60.6, abs=0.1)
    assert exfecam(*data, space="unit") == pytest.approx(47.8, abs=0.1)
    assert exfecam(*data) >= ncm - SLACK
