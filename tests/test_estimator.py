"""``clfusion.ContinualClassifier``, the scikit-learn estimator over ``Model``
(``clfusion/model/estimator.py``, ``docs/estimator.md``): ``clone``, ``Pipeline`` and
``GridSearchCV`` work on it, it agrees with the ``Model`` it wraps, ``partial_fit`` learns new
classes online, every ``sklearn.utils.estimator_checks`` check that applies passes (the few
that are not run here are listed, with why), and it saves to and loads from ``Model``'s
bundle, on scikit-learn's real digits as feature vectors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from sklearn.base import clone, is_classifier
from sklearn.model_selection import GridSearchCV, StratifiedKFold, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from clfusion import ContinualClassifier, Model
from clfusion.core import registry
from clfusion.core.errors import UsageError

#: the checks of ``check_estimator`` that do not run here, and why (also in docs/estimator.md)
NOT_RUN = {
    "check_classifier_data_not_an_array": (
        "its pandas half needs pandas, which clfusion does not depend on; its other half "
        "(an array-like that is not an array) runs in test_an_array_like_that_is_not_an_array"
    ),
}


@pytest.fixture(scope="module")
def digits() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """scikit-learn's digits (8x8 images as 64 features), integer labels, every 4th a test."""
    from sklearn.datasets import load_digits

    X, y = load_digits(return_X_y=True)
    return X, y, np.arange(len(y)) % 4 == 0


@pytest.fixture(scope="module")
def fitted(digits) -> ContinualClassifier:
    X, y, test = digits
    return ContinualClassifier().fit(X[~test], y[~test])


def test_an_unfitted_twin_from_clone_with_the_parameters_only(fitted, digits):
    X, y, test = digits
    assert is_classifier(ContinualClassifier())
    twin = clone(fitted.set_params(unknown_quantile=0.9))
    assert twin.get_params() == fitted.get_params() and not hasattr(twin, "model_")
    assert ContinualClassifier(params={"layers": 1}).get_params()["params"] == {"layers": 1}
    twin.fit(X[~test], y[~test])
    np.testing.assert_array_equal(
        twin.decision_function(X[test]), fitted.decision_function(X[test])
    )
    fitted.set_params(unknown_quantile=0.95)


def test_it_is_the_model_it_wraps_with_labels_of_their_own_type(fitted, digits):
    X, y, test = digits
    model = Model.fit("exfecam", X={"features": X[~test]}, y=y[~test].astype(str),
                      modalities={"features": "features"}, pretrain_protocol="shared")  # fmt: skip
    assert fitted.classes_.tolist() == list(range(10)) and fitted.classes_.dtype.kind == "i"
    np.testing.assert_array_equal(
        fitted.decision_function(X[test]), model.decision_function(X[test])
    )
    assert (fitted.predict(X[test]).astype(str) == model.predict(X[test])).all()
    names, unknown = model.predict(X[test], return_unknown=True)
    np.testing.assert_array_equal(fitted.predict_unknown(X[test]), unknown)
    assert fitted.score(X[test], y[test]) == pytest.approx(np.mean(names == y[test].astype(str)))
    assert fitted.score(X[test], y[test]) > 0.9  # digits are far above the 0.1 of chance


def test_columns_follow_sorted_classes_not_the_models_natural_order(digits):
    X, y, test = digits
    names = np.array(["zero", "ten", "2", "9", "10"])[y % 5]  # Model sorts 2 < 9 < 10 < ten
    est = ContinualClassifier().fit(X[~test], names[~test])
    assert est.classes_.tolist() == ["10", "2", "9", "ten", "zero"]  # np.unique's order
    scores = est.decision_function(X[test])
    np.testing.assert_array_equal(est.predict(X[test]), est.classes_[np.argmax(scores, axis=1)])
    assert est.score(X[test], names[test]) > 0.5


def test_partial_fit_learns_new_classes_as_one_fit_does(digits):
    X, y, test = digits
    online = ContinualClassifier()
    online.partial_fit(X[~test & (y < 6)], y[~test & (y < 6)], classes=range(10))
    assert online.classes_.tolist() == [0, 1, 2, 3, 4, 5]
    assert online.partial_fit(X[~test & (y >= 6)], y[~test & (y >= 6)]) is online
    assert online.classes_.tolist() == list(range(10))
    once = ContinualClassifier().fit(X[~test], y[~test])
    np.testing.assert_allclose(online.decision_function(X[test]),
                               once.decision_function(X[test]), rtol=1e-9)  # fmt: skip
    assert (online.predict(X[test]) == once.predict(X[test])).all()


def test_wrong_labels_and_inputs_are_one_clear_error(fitted, digits):
    X, y, test = digits
    est = ContinualClassifier().fit(X[:40], y[:40])
    with pytest.raises(
        ValueError, match=r"labels are strings \(<U21\) but the classes learned so far are integers"
    ):
        est.partial_fit(X[40:60], y[40:60].astype(str))
    with pytest.raises(ValueError, match="not one of the declared classes"):
        ContinualClassifier().partial_fit(X[:40], y[:40], classes=[0, 1])
    with pytest.raises(
        ValueError, match="X has 63 features, but ContinualClassifier is expecting 64"
    ):
        fitted.predict(X[:5, 1:])
    with pytest.raises(UsageError, match="for several domains use clfusion.Model"):
        ContinualClassifier().fit({"pixels": X}, y)


def test_a_pipeline_and_a_grid_search_reach_the_parameters(digits):
    X, y, test = digits
    pipe = make_pipeline(StandardScaler(), ContinualClassifier())
    grid = {"continualclassifier__strategy": ["exfecam", "fecam"]}
    folds = StratifiedKFold(3, shuffle=True, random_state=0)
    search = GridSearchCV(pipe, grid, cv=folds, error_score="raise").fit(X[~test], y[~test])
    for i, candidate in enumerate(search.cv_results_["params"]):
        again = cross_val_score(clone(pipe).set_params(**candidate), X[~test], y[~test], cv=folds)
        assert search.cv_results_["mean_test_score"][i] == pytest.approx(again.mean())
    best = search.best_estimator_[-1]
    chosen = search.best_params_["continualclassifier__strategy"]
    assert isinstance(best.model_.strategy, registry.lookup("strategies", chosen))
    assert search.score(X[test], y[test]) > 0.9


def test_every_check_that_applies_passes():
    """``check_estimator`` in a fresh process with ``SCIPY_ARRAY_API=1``, which scikit-learn
    reads when scipy is first imported and needs to run its array API check."""
    script = (
        "import json\n"
        "from sklearn.utils.estimator_checks import check_estimator\n"
        "from clfusion import ContinualClassifier\n"
        "r = check_estimator(ContinualClassifier(), on_fail=None)\n"
        "print(json.dumps([[c['check_name'], c['status'], repr(c['exception'])] for c in r]))\n"
    )
    env = {**os.environ, "SCIPY_ARRAY_API": "1", "PYTHONWARNINGS": "ignore"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, check=True, timeout=300)  # fmt: skip
    results = json.loads(out.stdout.splitlines()[-1])
    names = {name for name, _, _ in results}
    assert len(names) > 40 and "check_array_api_input" in names  # the whole list ran
    failed = {name: why for name, status, why in results if status != "passed"}
    assert set(failed) == set(NOT_RUN), failed


def test_an_array_like_that_is_not_an_array():
    """The half of ``check_classifier_data_not_an_array`` that needs no pandas."""
    from sklearn.utils.estimator_checks import check_estimators_data_not_an_array

    X = np.array([[3, 0], [0, 1], [0, 2], [1, 1], [1, 2], [2, 1],
                  [0, 3], [1, 0], [2, 0], [4, 4], [2, 3], [3, 2]])  # fmt: skip
    y = np.array([1, 1, 1, 2, 2, 2, 1, 1, 1, 2, 2, 2])
    est = ContinualClassifier()
    check_estimators_data_not_an_array("ContinualClassifier", est, X, y, "NotAnArray")


def test_it_saves_the_models_bundle_and_loads_back(fitted, digits, tmp_path):
    X, y, test = digits
    path = fitted.save(tmp_path / "digits")
    assert (Model.load(path).predict(X[test]) == fitted.predict(X[test]).astype(str)).all()
    back = ContinualClassifier.load(path)
    assert back.classes_.dtype == fitted.classes_.dtype and back.n_features_in_ == 64
    np.testing.assert_array_equal(
        back.decision_function(X[test]), fitted.decision_function(X[test])
    )
    assert back.get_params()["strategy"] == "exfecam" and back.pretrain == "shared"
    assert (clone(back).fit(X[~test], y[~test]).predict(X[test]) == back.predict(X[test])).all()
    back.partial_fit(X[test][:20], y[test][:20])  # learning goes on from the bundle
    assert back.model_.history[-1] == {"learn": "arrays"}


def test_a_bundle_model_wrote_loads_with_string_labels(digits, digits_npz, tmp_path):
    X, y, test = digits
    model = Model.fit("fecam", X=X[~test], y=y[~test], domain="pixels",
                      modalities={"pixels": "features"})  # fmt: skip
    back = ContinualClassifier.load(model.save(tmp_path / "m"))
    assert back.classes_.tolist() == [str(d) for d in range(10)] and back.domain == "pixels"
    assert (back.predict(X[test]) == model.predict(X[test])).all()
    two = Model.fit("exfecam", data=digits_npz).save(tmp_path / "two")
    with pytest.raises(UsageError, match="this model has pixels, voice: use clfusion.Model"):
        ContinualClassifier.load(two)


@pytest.mark.parametrize("kind", ["float", "bool", "object"])
def test_labels_of_every_kind_come_back_as_they_went_in(digits, kind, tmp_path):
    """Labels become the model's string names and come back, through a bundle too, as the
    values and dtype kind they were; two classes give one decision column."""
    X, y, test = digits
    two = kind == "bool"
    keep = (y < 2) if two else np.ones(len(y), dtype=bool)
    X, y, test = X[keep], y[keep], test[keep]
    labels = {
        "float": y.astype(float),
        "bool": y == 1,
        "object": np.array([f"d{v}" for v in y], dtype=object),
    }
    truth = labels[kind]
    est = ContinualClassifier().fit(X[~test], truth[~test])
    back = ContinualClassifier.load(est.save(tmp_path / kind))
    for model in (est, back):
        assert model.classes_.dtype.kind == truth.dtype.kind
        assert model.classes_.tolist() == np.unique(truth).tolist()
        assert model.score(X[test], truth[test]) > 0.9
    decision = est.decision_function(X[test])
    assert decision.shape == ((test.sum(),) if two else (test.sum(), 10))
