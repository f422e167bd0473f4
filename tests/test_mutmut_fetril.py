"""What mutation testing of ``strategies/fetril.py`` found untested (docs/reliability.md,
"Mutation testing"): the official defaults, the similarity passed down to the translation, the
two-class hyperplanes and the SVC's own settings against scikit-learn's ``LinearSVC`` fitted on
the same rows, a class mean over two experiences, the feature width of later batches and the
one-line errors. Expected values come from numpy, scikit-learn or the hand-checked means of
``test_fetril.py``."""

from __future__ import annotations

import numpy as np
import pytest
from clfusion_strategies.fetril import FeTrIL, closest_new_class, pseudo_features
from sklearn.svm import LinearSVC

from clfusion.core.errors import DataError, UsageError

# hand-checked in test_fetril.py: means A = [2, 0] (class 1), B = [0, 5] (class 2); the past
# mean [0.3, 0.4] is closest to A by euclidean distance and to B by cosine
NEW = {1: np.array([[1.0, 0.0], [3.0, 0.0]]), 2: np.array([[0.0, 4.0], [0.0, 6.0]])}
SMALL = np.array([0.3, 0.4])


def _unit(X: np.ndarray) -> np.ndarray:
    return X / np.linalg.norm(X, axis=1, keepdims=True)


def test_defaults_are_the_official_configuration_and_euclidean():
    model = FeTrIL()
    assert (model.layers, model.C, model.tol, model.similarity) == (1, 1.0, 1e-4, "euclidean")
    means = {c: f.mean(axis=0) for c, f in NEW.items()}
    assert closest_new_class(SMALL, means) == 1
    assert pseudo_features(NEW, {0: SMALL})[2] == {0: 1}
    assert pseudo_features(NEW, {0: SMALL}, "euclidean")[2] == {0: 1}


@pytest.mark.parametrize(("similarity", "source"), [("euclidean", 1), ("cosine", 2)])
def test_the_strategy_translates_by_its_similarity(similarity, source):
    model = FeTrIL(similarity=similarity)
    model.partial_fit(np.array([[0.3, 0.4], [0.3, 0.4]]), [0, 0], "d")
    model.end_experience("d")
    model.partial_fit(np.concatenate(list(NEW.values())), [1, 1, 2, 2], "d")
    model.end_experience("d")
    assert model.last_source_ == {"d": {0: source}}


def _three_classes(seed=0):
    rng = np.random.default_rng(seed)
    centres = np.array([[3.0, 0.5, 0.2], [0.4, 3.0, 0.1], [0.2, 0.3, 3.0]])
    y = np.repeat([0, 1, 2], 12)
    return centres[y] + 0.6 * rng.standard_normal((len(y), 3)), y


@pytest.mark.parametrize("n_classes", [2, 3])
def test_scores_are_linearsvc_fitted_on_the_normalised_rows(n_classes):
    X, y = _three_classes()
    keep = y < n_classes
    X, y = X[keep], y[keep]
    model = FeTrIL(C=0.05, tol=1e-6)
    model.partial_fit(X, y, "d")
    model.end_experience("d")
    ref = LinearSVC(C=0.05, tol=1e-6, dual=False).fit(_unit(X), y)
    Xt = X[::3] + 0.3
    want = ref.decision_function(_unit(Xt))
    if n_classes == 2:  # one-vs-rest of two classes: minus and plus the one hyperplane
        want = np.column_stack([-want, want])
    np.testing.assert_allclose(model.decision_function(Xt, "d"), want, rtol=0, atol=1e-8)


def test_a_class_seen_again_keeps_the_mean_of_all_its_rows():
    X, y = _three_classes()
    model = FeTrIL()
    model.partial_fit(X[:20], y[:20], "d")  # classes 0 and 1 (8 rows)
    model.end_experience("d")
    model.partial_fit(X[20:], y[20:], "d")  # the other 4 rows of class 1, then class 2
    model.end_experience("d")
    n, mean = model.means_[("d", 1)]
    assert n == 12
    np.testing.assert_allclose(mean, X[y == 1].mean(axis=0), rtol=0, atol=1e-12)


def test_a_later_batch_of_another_width_is_refused():
    model = FeTrIL()
    model.partial_fit(np.ones((2, 3)), [0, 1], "d")
    with pytest.raises((DataError, UsageError)):
        model.partial_fit(np.ones((2, 4)), [0, 1], "d")  # before finalise: the buffer's width
    model.end_experience("d")
    with pytest.raises((DataError, UsageError)):
        model.partial_fit(np.ones((2, 4)), [0, 1], "d")  # after: the means' width
    model.partial_fit(np.ones((2, 4)), [0, 1], "e")  # another domain has its own width


def test_predicting_early_or_in_an_unknown_domain_is_one_line():
    model = FeTrIL()
    with pytest.raises(UsageError) as none:
        model.decision_function(np.ones((1, 2)), "d")
    assert str(none.value) == "domain 'd' has not been learned (learned: none)"
    for dom in ("b", "a"):
        model.partial_fit(np.eye(2), [0, 1], dom)
    with pytest.raises(UsageError) as early:
        model.decision_function(np.ones((1, 2)), "a")
    assert str(early.value).endswith("before predicting")
    model.end_experience("a")
    with pytest.raises(UsageError) as other:
        model.decision_function(np.ones((1, 2)), "c")
    assert str(other.value) == "domain 'c' has not been learned (learned: a, b)"
    with pytest.raises((DataError, UsageError)):
        model.decision_function(np.ones((1, 3)), "a")


def test_loaded_state_keeps_the_counts_and_means():
    X, y = _three_classes()
    model = FeTrIL()
    model.partial_fit(X, y, "d")
    model.end_experience("d")
    loaded = FeTrIL()
    loaded.load_state_arrays(model.state_arrays())
    assert sorted(loaded.means_) == [("d", 0), ("d", 1), ("d", 2)]
    for c in (0, 1, 2):
        n, mean = loaded.means_[("d", c)]
        assert n == 12
        np.testing.assert_allclose(mean, X[y == c].mean(axis=0), rtol=0, atol=1e-12)
