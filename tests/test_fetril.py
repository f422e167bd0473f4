"""FeTrIL's pseudo-features by translation, on hand-checked cases, and its estimator surface."""

from __future__ import annotations

import numpy as np
import pytest
from clfusion_strategies.fetril import FeTrIL, closest_new_class, pseudo_features

from clfusion.core.errors import UsageError
from clfusion.core.strategy import load_strategy

# two new classes with hand-computable means: A = [2, 0], B = [0, 5]
NEW = {
    1: np.array([[1.0, 0.0], [3.0, 0.0]]),
    2: np.array([[0.0, 4.0], [0.0, 6.0]]),
}


def test_translation_of_the_closest_new_class():
    # past mean [1, 4]: distance to A sqrt(17), to B sqrt(2) -> B
    X, y, source = pseudo_features(NEW, {0: np.array([1.0, 4.0])})
    assert source == {0: 2}
    # f - mean_B + mean_past = [0, 4] - [0, 5] + [1, 4] = [1, 3] and [0, 6] -> [1, 5]
    assert np.allclose(X, [[1.0, 3.0], [1.0, 5.0]])
    assert y.tolist() == [0, 0]
    # the translated class has the past mean and the new class's spread
    assert np.allclose(X.mean(axis=0), [1.0, 4.0])


def test_euclidean_and_cosine_can_choose_differently():
    means = {c: f.mean(axis=0) for c, f in NEW.items()}
    # [9, 3]: euclidean A 7.62 < B 9.22; cosine A 0.95 > B 0.32 -> both choose A
    far_right = np.array([9.0, 3.0])
    assert closest_new_class(far_right, means, "euclidean") == 1
    assert closest_new_class(far_right, means, "cosine") == 1
    # [0.3, 0.4]: euclidean A 1.75 < B 4.61 -> A; cosine A 0.6 < B 0.8 -> B
    small = np.array([0.3, 0.4])
    assert closest_new_class(small, means, "euclidean") == 1
    assert closest_new_class(small, means, "cosine") == 2
    X, _, _ = pseudo_features(NEW, {0: small}, "cosine")
    assert np.allclose(X, NEW[2] - [0.0, 5.0] + small)


def _blob(center, n, rng):
    return np.asarray(center, dtype=float) + 0.2 * rng.standard_normal((n, len(center)))


def test_two_experiences_keep_only_means_and_svc():
    rng = np.random.default_rng(0)
    model = FeTrIL()
    # experience 1 of domain "a": classes 0 and 3, in two batches
    X0, X3 = _blob([1, 4, 0], 10, rng), _blob([4, 1, 0], 10, rng)
    model.partial_fit(np.vstack([X0[:5], X3[:5]]), np.array([0] * 5 + [3] * 5), "a")
    model.partial_fit(np.vstack([X0[5:], X3[5:]]), np.array([0] * 5 + [3] * 5), "a")
    model.end_experience("a")
    assert model.buffer_ == {}
    # experience 2 brings classes 1 and 2; the SVC is retrained on real + translated features
    X1, X2 = _blob([2, 0, 3], 8, rng), _blob([0, 5, 3], 8, rng)
    model.partial_fit(np.vstack([X1, X2]), np.array([1] * 8 + [2] * 8), "a")
    X, y, source = model.training_set("a")
    mean0, mean3 = X0.mean(axis=0), X3.mean(axis=0)
    new_means = {1: X1.mean(axis=0), 2: X2.mean(axis=0)}
    real = {1: X1, 2: X2}
    for past, mean in ((0, mean0), (3, mean3)):
        expect = min(new_means, key=lambda c: np.linalg.norm(new_means[c] - mean))
        assert source[past] == expect
        assert np.allclose(X[y == past], real[expect] - new_means[expect] + mean)
    assert np.allclose(X[y == 1], X1)
    assert (y == 3).sum() == 8  # translated from one 8-sample new class
    model.end_experience("a")
    # nothing of the features survives: only class means and the SVC
    fields = {k.split("|")[3] for k in model.state_arrays()}
    assert fields == {"mean", "n", "svc"}
    assert np.allclose(model.means_[("a", 0)][1], mean0)
    # four classes, all recognised on fresh samples of their real distributions
    test = {c: _blob(m, 20, rng) for c, m in {0: [1, 4, 0], 3: [4, 1, 0], 1: [2, 0, 3]}.items()}
    for c, Xt in test.items():
        assert (model.predict(Xt, "a") == c).mean() > 0.8
    # a second domain has its own classifier; classes it has not seen score -inf
    model.partial_fit(_blob([0, 0, 1, 1], 6, rng), np.array([5] * 6), "b")
    model.end_experience("b")
    scores = model.decision_function(_blob([0, 0, 1, 1], 3, rng), "b")
    assert model.classes_.tolist() == [0, 1, 2, 3, 5]
    assert np.isinf(scores[:, :4]).all() and np.isfinite(scores[:, 4]).all()


def test_save_and_load_give_the_same_scores(tmp_path):
    rng = np.random.default_rng(1)
    model = FeTrIL(similarity="cosine")
    model.partial_fit(
        np.vstack([_blob([1, 0], 6, rng), _blob([0, 1], 6, rng)]), np.array([0] * 6 + [1] * 6), "a"
    )
    model.end_experience("a")
    model.partial_fit(_blob([1, 1], 6, rng), np.array([2] * 6), "a")
    model.end_experience("a")
    model.save(tmp_path / "m.safetensors")
    loaded = load_strategy(tmp_path / "m.safetensors", {"fetril": FeTrIL})
    X = rng.standard_normal((5, 2))
    assert np.allclose(loaded.decision_function(X, "a"), model.decision_function(X, "a"))
    assert loaded.similarity == "cosine"


def test_bad_parameters_are_usage_errors():
    with pytest.raises(UsageError, match="similarity"):
        FeTrIL(similarity="manhattan")
    with pytest.raises(UsageError, match="C must be"):
        FeTrIL(C=0)
    with pytest.raises(UsageError, match="not been learned"):
        FeTrIL().decision_function(np.zeros((1, 2)), "a")
