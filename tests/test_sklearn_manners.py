"""Strategies in scikit-learn's tooling on one domain: ``clone``, ``get_params`` /
``set_params``, ``fit`` / ``score`` with the domain as a keyword, ``cross_val_score`` and a
``Pipeline``, on the real pixel features of ``digits_npz``."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.model_selection import StratifiedKFold, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from clfusion.core import registry
from clfusion.core.errors import UsageError

FAST = {
    "exfecam": {},
    "fecam": {},
    "fetril": {},
    "naive-add": {"hidden": 32, "epochs": 20},
    "naive-concat": {"hidden": 32, "epochs": 20},
    "joint-frozen": {"hidden": 32, "epochs": 20},
}


@pytest.fixture(scope="module")
def pixels(digits_npz) -> tuple[np.ndarray, np.ndarray]:
    """The ``pixels`` domain of digits_npz: 7x7 pooled MNIST images, 10 classes."""
    with np.load(digits_npz) as data:
        rows = data["domain"] == "pixels"
        return data["X"][rows][:, :49].astype(np.float64), data["y"][rows]


def _strategy(name: str, **params):
    return registry.lookup("strategies", name).from_params({**FAST[name], **params})


@pytest.mark.parametrize("name", sorted(FAST))
def test_clone_gives_an_unfitted_twin_with_the_same_params(name, pixels):
    X, y = pixels
    model = _strategy(name).fit(X, y)
    twin = clone(model)
    assert type(twin) is type(model) and twin is not model
    assert twin.get_params(deep=True) == model.get_params(deep=False) == model.get_params()
    assert len(twin.classes_) == 0
    twin.fit(X, y)
    np.testing.assert_array_equal(twin.predict(X), model.predict(X))


@pytest.mark.parametrize("name", sorted(FAST))
def test_fit_and_score_on_one_domain_as_a_keyword(name, pixels):
    X, y = pixels
    model = _strategy(name)
    assert model.fit(X, y, domain="pixels") is model
    score = model.score(X, y, domain="pixels")
    assert score == np.mean(model.predict(X, domain="pixels") == y)
    assert 0.5 < score <= 1.0  # training rows of 10 digit classes: far above chance
    model.fit(X[y < 3], y[y < 3], domain="pixels")  # fit forgets what was learned before
    assert model.classes_.tolist() == [0, 1, 2]


def test_set_params_checks_like_init():
    model = _strategy("fecam")
    assert model.set_params(beta=0.25) is model and model.beta == 0.25
    with pytest.raises(UsageError, match="fecam beta must be a number >= 0, got -1"):
        model.set_params(beta=-1)
    with pytest.raises(UsageError, match="strategy 'fecam' has no parameter 'betta'"):
        model.set_params(betta=1)
    assert model.beta == 0.25  # a refused call changes nothing


def test_cross_val_score_and_a_pipeline_on_real_features(pixels):
    X, y = pixels
    folds = StratifiedKFold(3, shuffle=True, random_state=0)
    scores = cross_val_score(_strategy("exfecam"), X, y, cv=folds)
    pipe = make_pipeline(StandardScaler(), _strategy("fecam"))
    piped = cross_val_score(pipe, X, y, cv=folds)
    assert scores.shape == piped.shape == (3,)
    # each fold's score is what a fresh model fitted on that fold's training rows gives, and
    # the pipeline's what fecam fitted by hand on that fold's standardised rows gives
    for (train, test), score, pipe_score in zip(folds.split(X, y), scores, piped, strict=True):
        fresh = _strategy("exfecam").fit(X[train], y[train])
        assert score == pytest.approx(fresh.score(X[test], y[test]), abs=1e-12)
        scaler = StandardScaler().fit(X[train])
        by_hand = _strategy("fecam").fit(scaler.transform(X[train]), y[train])
        assert pipe_score == pytest.approx(
            by_hand.score(scaler.transform(X[test]), y[test]), abs=1e-12
        )


def test_a_strategy_that_needs_the_extractors_has_no_fit(pixels):
    X, y = pixels
    with pytest.raises(UsageError, match="learns from prepared inputs"):
        _strategy_joint().fit(X, y)


def _strategy_joint():
    return registry.lookup("strategies", "joint").from_params({"epochs": 1})
