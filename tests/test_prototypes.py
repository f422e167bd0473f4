"""FeCAM's transforms against hand-computed cases, and exFeCAM's update modes."""

from __future__ import annotations

import numpy as np
import pytest
from clfusion_strategies.common.prototypes import (
    RunningMoments,
    correlation,
    definite_inverse,
    mahalanobis,
    normalize_cov,
    oas_intensity,
    shrink_definite,
    shrink_official,
    shrink_published,
    shrink_to_identity,
    tukey,
)
from clfusion_strategies.exfecam import ExFeCAM, process_covariance
from clfusion_strategies.fecam import FeCAM


def test_tukey_square_root_and_log():
    x = np.array([[0.0, 1.0, 4.0, 9.0]])
    assert np.allclose(tukey(x, 0.5), [[0.0, 1.0, 2.0, 3.0]])
    assert np.allclose(tukey(np.array([np.e]), 0.0), [1.0])
    # sign kept for signed (LeakyReLU) features
    assert np.allclose(tukey(np.array([-4.0]), 0.5), [-2.0])


def test_shrink_published_hand_computed():
    cov = np.array([[2.0, 0.5, 0.0], [0.5, 4.0, 1.5], [0.0, 1.5, 6.0]])
    # V1 = mean diag = 4; V2 = mean of non-zero off-diagonals = (0.5+0.5+1.5+1.5)/4 = 1
    expected = np.array([[6.0, 1.5, 1.0], [1.5, 8.0, 2.5], [1.0, 2.5, 10.0]])
    assert np.allclose(shrink_published(cov), expected)
    # gamma weights scale the two terms
    assert np.allclose(shrink_published(cov, 0.5, 0.0), cov + 2.0 * np.eye(3))


def test_normalize_cov_is_correlation():
    cov = np.array([[4.0, 2.0], [2.0, 9.0]])
    assert np.allclose(normalize_cov(cov), [[1.0, 2.0 / 6.0], [2.0 / 6.0, 1.0]])


def test_mahalanobis_hand_computed():
    # identity inverse: squared euclidean distance between L2-normalised vectors
    X = np.array([[3.0, 4.0]])
    means = np.array([[1.0, 0.0]])
    d = mahalanobis(X, means, np.eye(2)[None])
    assert np.allclose(d, [[(0.6 - 1.0) ** 2 + 0.8**2]])


def test_running_moments_equal_two_pass_any_batching():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(101, 7)) * rng.uniform(0.1, 10, size=7) + 50
    for sizes in ([101], [1] * 101, [3, 50, 1, 47]):
        m = RunningMoments(7)
        start = 0
        for s in sizes:
            m.update(X[start : start + s])
            start += s
        assert m.n == 101
        np.testing.assert_allclose(m.mean, X.mean(0), rtol=1e-10)
        np.testing.assert_allclose(m.covariance(), np.cov(X, rowvar=False), rtol=1e-9)


def _blobs(n_per_class=60, dim=12, classes=4, seed=0):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.0, 3.0, size=(classes, dim))
    X = np.concatenate(
        [np.abs(c + rng.normal(scale=0.7, size=(n_per_class, dim))) for c in centres]
    )
    y = np.repeat(np.arange(classes), n_per_class)
    return X, y


def _correlated_blobs(n_per_class=60, dim=12, classes=4, seed=0):
    """Blobs whose features vary together (a few latent factors), so the class correlation
    matrices carry information and the OAS intensity is strictly between 0 and 1."""
    rng = np.random.default_rng(seed)
    X, y = [], []
    for c in range(classes):
        mixing = rng.normal(size=(2, dim))
        latent = rng.normal(size=(n_per_class, 2))
        noise = rng.normal(scale=0.3, size=(n_per_class, dim))
        X.append(np.abs(rng.uniform(2.0, 5.0, size=dim) + latent @ mixing + noise))
        y.append(np.full(n_per_class, c))
    return np.concatenate(X), np.concatenate(y)


def _offline_exfecam(X, y, shrinkage):
    """exFeCAM's estimator computed in one pass over all rows of each class, independently of
    the streaming code: Tukey, ``np.cov``, the processing, its inverse."""
    out = {}
    for cls in np.unique(y):
        rows = tukey(X[y == cls], 0.5)
        cov = process_covariance(
            np.cov(rows, rowvar=False),
            len(rows),
            gamma1=1.0,
            gamma2=1.0,
            floor=1e-4,
            shrinkage=shrinkage,
        )
        out[int(cls)] = (rows.mean(0), definite_inverse(cov))
    return out


@pytest.mark.parametrize("shrinkage", ["oas", "fixed"])
def test_exact_mode_equals_offline_estimator_for_any_batches(shrinkage):
    """``pool=0, space="tukey"``: each class's own covariance of its Tukey rows, correlation-
    normalised: exactly the estimator before pooling (tests/test_exfecam_pool.py checks the
    pooled default against its offline form)."""
    X, y = _correlated_blobs()
    offline = _offline_exfecam(X, y, shrinkage)
    if shrinkage == "oas":  # the intensity depends on n here: a wrong count would show
        rho = oas_intensity(correlation(np.cov(tukey(X[y == 0], 0.5), rowvar=False)), 60)
        assert 0.01 < rho < 0.99
    cls = np.arange(4)
    means = np.stack([offline[c][0] for c in cls])
    expected = -mahalanobis(tukey(X, 0.5), means, np.stack([offline[c][1] for c in cls]))
    rng = np.random.default_rng(1)
    for batch in (1, 7, 64, len(X)):
        order = rng.permutation(len(X))
        online = ExFeCAM(mode="exact", shrinkage=shrinkage, pool=0, space="tukey")
        for start in range(0, len(X), batch):
            idx = order[start : start + batch]
            online.partial_fit(X[idx], y[idx], "d")
        online.end_experience("d")
        for c in cls:
            np.testing.assert_allclose(online.scorer_.means["d"][c], offline[c][0], rtol=1e-9)
            # the statistics are exact; prediction keeps a float32 factor of the inverse
            rows = tukey(X[y == c], 0.5)
            np.testing.assert_allclose(
                online.moments_[("d", c)].covariance(), np.cov(rows, rowvar=False), atol=1e-12
            )
            inverse = online.scorer_.inverse("d", c)
            scale = np.abs(offline[c][1]).max()
            np.testing.assert_allclose(inverse, offline[c][1], rtol=0, atol=1e-5 * scale)
        np.testing.assert_allclose(online.decision_function(X, "d"), expected, rtol=1e-4)


def test_oas_intensity_falls_with_rows_and_reaches_one_without_information():
    rng = np.random.default_rng(0)
    mixing = rng.normal(size=(3, 30))

    def intensity(n):
        rows = rng.normal(size=(n, 3)) @ mixing + rng.normal(size=(n, 30))
        return oas_intensity(correlation(np.cov(rows, rowvar=False)), n)

    assert intensity(5000) < 0.05 < intensity(40) < intensity(8)
    # uncorrelated features: the identity is the truth, so it is (nearly) all of the estimate
    assert intensity(8) < oas_intensity(correlation(np.cov(rng.normal(size=(8, 30)).T)), 8)
    z = rng.normal(size=(500, 1))
    corr = correlation(np.cov(z + 0.1 * rng.normal(size=(500, 8)), rowvar=False))
    # one row, or only dead features: nothing is known about the correlations
    assert oas_intensity(correlation(np.zeros((5, 5))), 1) == 1.0
    assert np.allclose(shrink_to_identity(corr, 1.0), np.eye(8))


def test_paper_mode_averages_old_and_batch_prototype():
    X, y = _blobs(classes=1, n_per_class=40)
    model = ExFeCAM(mode="paper")
    model.partial_fit(X[:10], y[:10], "d")
    first_mean, first_cov = model.prototype("d", 0)
    np.testing.assert_allclose(first_mean, tukey(X[:10], 0.5).mean(0))
    model.partial_fit(X[10:40], y[10:40], "d")
    mean, cov = model.prototype("d", 0)
    batch = tukey(X[10:40], 0.5)
    batch_cov = model._process(np.cov(batch, rowvar=False), len(batch))
    np.testing.assert_allclose(mean, (first_mean + batch.mean(0)) / 2)
    np.testing.assert_allclose(cov, (first_cov + batch_cov) / 2)
    # not the pooled mean: the later, larger batch does not get more weight than the first
    assert not np.allclose(mean, tukey(X[:40], 0.5).mean(0))


def _degenerate(seed=0):
    """Event-sensor-like data: most channels dead (constant zero) in every class, a few
    correlated active ones, fewer samples per class than dimensions, one class with one
    sample. The dead channels pull FeCAM's diagonal mean down while its off-diagonal mean,
    taken over non-zero entries only, stays high: the published shrinkage goes indefinite."""
    rng = np.random.default_rng(seed)
    dim, classes = 40, 5
    Xs, ys = [], []
    for c in range(classes):
        n = 1 if c == 4 else 8
        x = np.zeros((n, dim))
        active = np.arange(c * 6, c * 6 + 6)
        # the active taxels of a class fire together: strongly correlated channels
        level = rng.uniform(0.5, 3.0, size=(n, 1))
        x[:, active] = level + rng.normal(scale=0.05, size=(n, 6))
        Xs.append(x)
        ys.append(np.full(n, c))
    return np.concatenate(Xs), np.concatenate(ys)


def test_degenerate_data_exfecam_stays_definite_and_accurate():
    X, y = _degenerate()
    model = ExFeCAM()
    model.partial_fit(X, y, "tactile")
    model.end_experience("tactile")
    for cls in range(5):
        _, cov = model.prototype("tactile", cls)
        assert np.linalg.eigvalsh(cov).min() > 0
    dist = -model.decision_function(X, "tactile")
    assert dist.min() >= -1e-9  # a squared distance is never negative
    Xt, yt = _degenerate(seed=1)
    assert (model.predict(Xt, "tactile") == yt).mean() >= 0.9


def test_degenerate_data_published_shrinkage_is_indefinite():
    """The faithful baseline shows the failure the issue describes, without crashing."""
    X, y = _degenerate()
    cov = np.cov(tukey(X[y == 0], 0.5), rowvar=False)
    assert np.linalg.eigvalsh(shrink_published(cov)).min() < 0
    assert np.linalg.eigvalsh(shrink_official(cov)).min() < 0
    assert np.linalg.eigvalsh(shrink_definite(cov)).min() > 0
    model = FeCAM()
    for classes in ((0, 1, 2), (3, 4)):  # past the first task, scored without covariance
        rows = np.isin(y, classes)
        model.partial_fit(X[rows], y[rows], "tactile")
        model.end_experience("tactile")
    scores = model.decision_function(X, "tactile")
    assert np.all(np.isfinite(scores))
    assert (-scores).min() < 0  # negative "distances" appear


def test_save_load_roundtrip(tmp_path):
    from clfusion.core.strategy import load_strategy

    X, y = _blobs()
    cases = [
        (ExFeCAM, {"mode": "exact"}, 1),
        (ExFeCAM, {"mode": "exact", "shrinkage": "fixed"}, 1),
        (ExFeCAM, {"mode": "paper"}, 1),
        (ExFeCAM, {"mode": "authors"}, 1),
        (FeCAM, {}, 1),  # first task: nearest-class-mean
        (FeCAM, {}, 2),  # afterwards: Mahalanobis
    ]
    for i, (cls, params, experiences) in enumerate(cases):
        model = cls(**params)
        for part in np.array_split(np.arange(len(y)), experiences):
            model.partial_fit(X[part], y[part], "a/b")
            model.end_experience("a/b")
        path = tmp_path / f"{cls.name}{i}.safetensors"
        model.save(path)
        back = load_strategy(path, {"exfecam": ExFeCAM, "fecam": FeCAM})
        assert back.get_params() == model.get_params()
        np.testing.assert_allclose(
            back.decision_function(X, "a/b"), model.decision_function(X, "a/b")
        )
        assert back.memory_bytes() == model.memory_bytes()


def test_exfecam_keeps_state_online_after_reload(tmp_path):
    from clfusion.core.strategy import load_strategy

    X, y = _blobs()
    model = ExFeCAM()
    model.partial_fit(X[:100], y[:100], "d")
    model.finalise()  # saving mid-experience
    model.save(tmp_path / "m.safetensors")
    back = load_strategy(tmp_path / "m.safetensors", {"exfecam": ExFeCAM})
    back.partial_fit(X[100:], y[100:], "d")
    back.end_experience("d")
    full = ExFeCAM().partial_fit(X, y, "d")
    full.end_experience("d")
    np.testing.assert_allclose(
        back.decision_function(X, "d"), full.decision_function(X, "d"), rtol=1e-6
    )


def test_input_validation_messages():
    from clfusion.core.errors import DataError, UsageError

    model = ExFeCAM()
    with pytest.raises(DataError, match="2-D"):
        model.partial_fit(np.zeros(3), np.zeros(3, dtype=int), "d")
    with pytest.raises(DataError, match="NaN"):
        model.partial_fit(np.full((2, 2), np.nan), np.zeros(2, dtype=int), "d")
    model.partial_fit(np.ones((3, 4)), np.array([0, 0, 1]), "d")
    with pytest.raises(DataError, match="4"):
        model.partial_fit(np.ones((3, 5)), np.array([0, 0, 1]), "d")
    with pytest.raises(UsageError, match="call end_experience"):
        model.decision_function(np.ones((1, 4)), "d")
    model.end_experience("d")
    with pytest.raises(UsageError, match="not been learned"):
        model.decision_function(np.ones((1, 4)), "other")
    with pytest.raises(UsageError, match="mode"):
        ExFeCAM(mode="fast")
    with pytest.raises(UsageError, match="shrinkage must be one of oas, fixed"):
        ExFeCAM(shrinkage="lw")
    with pytest.raises(UsageError, match="mode=authors fixes .*leave beta, gamma2 unset"):
        ExFeCAM(mode="authors", beta=0.3, gamma2=0.0)


def test_fecam_follows_the_official_code_on_a_hand_checked_case():
    """Mean: tukey of the raw mean; covariance: of Tukey-transformed rows, shrunk twice,
    normalised, pseudo-inverted; first task: nearest-class-mean without Tukey."""
    X, y = _blobs(classes=2)
    model = FeCAM()
    model.partial_fit(X[y == 0], y[y == 0], "d")
    model.end_experience("d")
    ncm = np.sum(
        (
            X / np.linalg.norm(X, axis=1, keepdims=True)
            - (m := X[y == 0].mean(0)) / np.linalg.norm(m)
        )
        ** 2,
        axis=1,
    )
    np.testing.assert_allclose(-model.decision_function(X, "d")[:, 0], ncm, rtol=1e-10)
    model.partial_fit(X[y == 1], y[y == 1], "d")
    model.end_experience("d")
    rows = X[y == 0]
    mean = np.sqrt(rows.mean(0))
    assert not np.allclose(mean, np.sqrt(rows).mean(0))  # the two definitions differ here
    cov = normalize_cov(shrink_official(np.cov(np.sqrt(rows), rowvar=False)))
    np.testing.assert_allclose(model.scorer_.means["d"][0], mean)
    np.testing.assert_allclose(model.scorer_.inverse("d", 0), np.linalg.pinv(cov), rtol=1e-8)
    xt = np.sqrt(X / np.linalg.norm(X, axis=1, keepdims=True))
    expected = mahalanobis(xt, mean[None], np.linalg.pinv(cov)[None])[:, 0]
    np.testing.assert_allclose(-model.decision_function(X, "d")[:, 0], expected, rtol=1e-8)


def test_fecam_prediction_mid_experience_keeps_the_rows():
    X, y = _blobs()
    whole = FeCAM().partial_fit(X, y, "d")
    whole.end_experience("d")
    split = FeCAM().partial_fit(X[::2], y[::2], "d")
    split.finalise()
    split.decision_function(X, "d")  # must not end the experience early
    split.partial_fit(X[1::2], y[1::2], "d")
    split.end_experience("d")
    np.testing.assert_allclose(split.decision_function(X, "d"), whole.decision_function(X, "d"))


def test_authors_mode_uses_l2_rows_no_tukey_and_keeps_the_first_batchs_covariance():
    """train_test.py ``prototype_training``: a new class stores its first batch's mean and
    ``shrink_cov`` (gamma2 = 0) covariance; a seen class averages the mean only (the shrunk
    covariance is never updated); the mean of L2 rows is not re-normalised."""
    X, y = _blobs(classes=1, n_per_class=30)
    model = ExFeCAM(mode="authors")
    for part in (slice(0, 12), slice(12, 20), slice(20, 30)):
        model.partial_fit(X[part], y[part], "d")
    rows = [
        X[p] / np.linalg.norm(X[p], axis=1, keepdims=True)
        for p in (slice(0, 12), slice(12, 20), slice(20, 30))
    ]
    first = normalize_cov(shrink_published(np.cov(rows[0], rowvar=False), 1.0, 0.0))
    mean, cov = model.prototype("d", 0)
    np.testing.assert_allclose(cov, first)  # the first batch's, not an average
    expected = ((rows[0].mean(0) + rows[1].mean(0)) / 2 + rows[2].mean(0)) / 2
    np.testing.assert_allclose(mean, expected)
    assert np.linalg.norm(mean) < 1 - 1e-3  # not re-normalised
    model.end_experience("d")
    np.testing.assert_allclose(model.scorer_.means["d"][0], expected)
    # a class whose first batch holds one row takes its covariance from the next batch
    lone = ExFeCAM(mode="authors")
    lone.partial_fit(X[:1], y[:1], "d")
    lone.partial_fit(X[1:13], y[1:13], "d")
    _, cov = lone.prototype("d", 0)
    np.testing.assert_allclose(
        cov,
        normalize_cov(
            shrink_published(
                np.cov(X[1:13] / np.linalg.norm(X[1:13], axis=1, keepdims=True), rowvar=False),
                1.0,
                0.0,
            )
        ),
    )


def test_authors_mode_defaults_threshold_and_buffer_and_keeps_one_row_per_batch():
    """train_test.py ``train_phase``: threshold 0.6 (``random``), a buffer of one random row
    per labeled batch, ``len <= 5`` before the append: at most 6 rows a class."""
    model = ExFeCAM(mode="authors")
    assert model.cosine_threshold == 0.6 and model.buffer_size == 6
    assert ExFeCAM().cosine_threshold == 0.8 and ExFeCAM().buffer_size == 10
    assert ExFeCAM(mode="authors", threshold=0.55).cosine_threshold == 0.55
    X, y = _blobs(classes=2, n_per_class=40)
    order = np.random.default_rng(0).permutation(len(y))
    held = 0
    for start in range(0, len(y), 8):
        idx = order[start : start + 8]
        model.partial_fit(X[idx], y[idx], "d")
        now = sum(len(b) for b in model.buffer_.values())
        assert now - held in (0, 1)  # at most one row a batch
        held = now
        for (_, cls), buf in model.buffer_.items():
            assert len(buf) <= 6
            for row in buf:  # each a row of its own class, as given
                assert any(np.array_equal(row, r) for r in X[y == cls])
    assert (
        sum(len(b) for b in model.buffer_.values()) <= 10
        and max(len(b) for b in model.buffer_.values()) == 6
    )


def test_authors_pseudo_labels_pair_row_i_with_buffer_row_i_and_move_only_the_means():
    """train_test.py ``unlabelledPrediction``: ``CosineSimilarity(dim=1)`` of the buffer and an
    unshuffled batch of its size compares row i with row i; accepted rows update the mean once
    at the end of the experience, the covariance stays."""
    X, y = _blobs(classes=2, n_per_class=30)
    model = ExFeCAM(mode="authors", threshold=0.999)
    model.partial_fit(X, y, "d")
    buf = {key[1]: b.copy() for key, b in model.buffer_.items()}
    ((cls, ref),) = buf.items()  # one batch: one buffered row
    assert len(ref) == 1
    before_mean, before_cov = (a.copy() for a in model.prototype("d", cls))
    # a batch whose rows 0 and 2 equal the buffered row (every row pairs with it: m = 1)
    far = -np.abs(ref[0])[None] + 0.0
    far[0, 0] = 5.0
    U = np.vstack([ref, far, 3 * ref])
    pseudo = model.partial_fit_unlabeled(U, "d")
    assert pseudo.tolist() == [cls, -1, cls]
    np.testing.assert_array_equal(model.prototype("d", cls)[0], before_mean)  # not yet
    model.end_experience("d")
    mean, cov = model.prototype("d", cls)
    taken = U[[0, 2]] / np.linalg.norm(U[[0, 2]], axis=1, keepdims=True)
    np.testing.assert_allclose(mean, (before_mean + taken.mean(0)) / 2)
    np.testing.assert_array_equal(cov, before_cov)


def test_authors_pairing_is_by_index_not_every_pair():
    from clfusion_strategies.common.authors import paired_pseudo_labels

    a, b = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    refs = {7: np.array([a, b])}
    # unlabeled rows b, a: each is the other buffer row; every-pair matching would take both
    assert paired_pseudo_labels(np.array([b, a]), refs, 0, 0.9)[7].tolist() == [False, False]
    assert paired_pseudo_labels(np.array([a, b]), refs, 0, 0.9)[7].tolist() == [True, True]
    # the experience's running index carries the pairing across batches
    assert paired_pseudo_labels(np.array([b, a]), refs, 1, 0.9)[7].tolist() == [True, True]


@pytest.mark.parametrize("rows, form", [(12, "factor"), (200, "packed")])
def test_scatter_kept_thin_or_packed_stays_exact(rows, form):
    """Fewer rows than dimensions: a thin factor (the scatter's rank is below the rows);
    otherwise the packed triangle. Either way the covariance, a held-out part and a saved
    copy are the two-pass ones."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(rows, 40)) + 5
    m = RunningMoments(40)
    for part in np.array_split(X, 4):
        m.update(part)
    assert (m.factor is not None) == (form == "factor")
    if form == "factor":  # the rows, plus one per merge of two batches
        assert m.factor.shape == (rows + 3, 40)
    else:
        assert m.packed.nbytes == 40 * 41 // 2 * 8
    np.testing.assert_allclose(m.covariance(), np.cov(X, rowvar=False), atol=1e-11)
    rest = m.without(X[::2])
    np.testing.assert_allclose(rest.covariance(), np.cov(X[1::2], rowvar=False), atol=1e-11)
    back = RunningMoments.from_state(m.mean, m.state())
    np.testing.assert_array_equal(back.m2, m.m2)
    assert back.n == m.n


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_factored_scoring_predicts_as_the_direct_formula(dtype):
    """One stacked product over factored inverses, definite or not (FeCAM's pseudo-inverse
    keeps negative directions), gives the direct formula's predictions."""
    from clfusion_strategies.common.prototypes import PrototypeScorer

    rng = np.random.default_rng(4)
    d, n_cls = 24, 6
    means = rng.normal(size=(n_cls, d)) + 3
    inverses = []
    for c in range(n_cls):
        a = rng.normal(size=(d, d))
        inv = a @ a.T / d + np.eye(d)
        if c == 0:  # indefinite, with a zero direction
            vals, vecs = np.linalg.eigh(inv)
            vals[:2] = [-0.5, 0.0]
            inv = (vecs * vals) @ vecs.T
        inverses.append(inv)
    X = rng.normal(size=(5000, d)) + 3  # more rows than one scoring block
    scorer = PrototypeScorer(dtype=dtype)
    for c in range(n_cls):
        scorer.set("d", c, means[c], inverses[c])
    direct = mahalanobis(X, means, np.stack(inverses))
    got, cls = scorer.distances(X, "d")
    np.testing.assert_array_equal(cls, np.arange(n_cls))
    np.testing.assert_allclose(got, direct, rtol=1e-10 if dtype == np.float64 else 1e-4)
    np.testing.assert_array_equal(got.argmin(axis=1), direct.argmin(axis=1))


@pytest.mark.parametrize("shrinkage", ["oas", "fixed"])
def test_few_rows_keep_a_diagonal_and_thin_inverse_with_the_direct_predictions(shrinkage):
    """Fewer rows than dimensions: the processed covariance is a diagonal plus a low-rank
    part, so its inverse is kept as Woodbury's diagonal plus thin factor, a small fraction of
    the dense bytes, and scores as the dense inverse does. (Per-class covariances, ``pool=0``:
    a pooled one has the rank of the domain's rows, tests/test_exfecam_pool.py.)"""
    rng = np.random.default_rng(5)
    d = 90
    X = np.abs(rng.normal(size=(80, d)) + rng.normal(size=(4, d))[np.repeat(np.arange(4), 20)])
    y = np.repeat(np.arange(4), 20)
    model = ExFeCAM(shrinkage=shrinkage, pool=0)
    model.partial_fit(X, y, "d")
    model.end_experience("d")
    means, inverses = [], []
    for c in range(4):
        assert len(model.scorer_.factors["d"][c]) == 3  # the thin form
        mean, cov = model.prototype("d", c)
        means.append(mean)
        inverses.append(definite_inverse(cov))
        scale = np.abs(inverses[-1]).max()
        np.testing.assert_allclose(
            model.scorer_.inverse("d", c), inverses[-1], rtol=0, atol=1e-5 * scale
        )
    # a dense float64 scatter and inverse per class would be 2 d^2 doubles; 20 rows in 90
    # dimensions keep (rows + 1) d doubles of scatter and as many floats of inverse
    assert model.memory_bytes() < 4 * (2 * d * d * 8) * 0.2
    direct = mahalanobis(tukey(X, 0.5), np.stack(means), np.stack(inverses))
    got = -model.decision_function(X, "d")
    np.testing.assert_allclose(got, direct, rtol=1e-4)
    np.testing.assert_array_equal(got.argmin(axis=1), direct.argmin(axis=1))


def test_models_saved_with_dense_scatter_and_inverse_still_load():
    """State written before the thin forms (``m2|c`` and ``mean|c|inverse``) loads into them."""
    from clfusion.core.strategy import flatten_state, parse_state

    X, y = _blobs()
    model = ExFeCAM().partial_fit(X, y, "d")
    model.end_experience("d")
    domains, _ = parse_state(model.state_arrays())
    old = {}
    for name, value in domains["d"].items():
        field, _, rest = name.partition("|")
        if field in ("factor", "packed"):
            old[f"m2|{rest}"] = model.moments_[("d", int(rest))].m2
        elif field == "mean" and "|" in rest:
            cls, _, part = rest.partition("|")
            if part == "factor":
                old[f"mean|{cls}|inverse"] = model.scorer_.inverse("d", int(cls))
        else:
            old[name] = value
    back = ExFeCAM()
    back.load_state_arrays(flatten_state({"d": old}))
    for key, moments in model.moments_.items():
        np.testing.assert_array_equal(back.moments_[key].m2.shape, moments.m2.shape)
        np.testing.assert_allclose(back.moments_[key].m2, moments.m2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        back.decision_function(X, "d"), model.decision_function(X, "d"), rtol=1e-4
    )


@pytest.mark.parametrize("rows", [(5, 7), (40, 60)])  # thin factors, and packed triangles
def test_merged_moments_equal_the_moments_of_both_streams(rows):
    from clfusion_strategies.common.prototypes import RunningMoments

    rng = np.random.default_rng(3)
    A, B = rng.normal(size=(rows[0], 12)), rng.normal(size=(rows[1], 12)) + 1.0
    a, b = RunningMoments(12), RunningMoments(12)
    a.update(A[:3])
    a.update(A[3:])
    b.update(B)
    a.merge(b)
    both = np.vstack([A, B])
    assert a.n == len(both)
    assert np.allclose(a.mean, both.mean(axis=0))
    assert np.allclose(a.covariance(), np.cov(both, rowvar=False))


def test_more_rows_than_dimensions_save_a_quarter_and_hold_the_factors_once(tmp_path):
    """A class with more rows than dimensions saves its moments only (a packed float64
    triangle: a quarter of a dense float64 scatter and inverse); held for prediction, its
    float32 factor is a view of the scorer's stacked copy, counted once in memory_bytes; a
    reloaded model rebuilds the factors to the same predictions, bit for bit."""
    from clfusion.core.strategy import load_strategy

    d, classes = 40, 3
    X, y = _blobs(n_per_class=200, dim=d, classes=classes)
    model = ExFeCAM().partial_fit(X, y, "d")
    model.end_experience("d")
    dense = classes * 16 * d * d
    saved = sum(a.nbytes for a in model.state_arrays().values())
    assert not any(name.endswith("|factor") and "mean" in name for name in model.state_arrays())
    assert saved <= dense / 4 + classes * 16 * d  # the triangle's diagonal and the means
    before = model.memory_bytes()
    scores = model.decision_function(X, "d")  # stacks the domain for scoring
    stacked = model.scorer_._stacked["d"][2]
    for c in range(classes):
        assert np.shares_memory(model.scorer_.factors["d"][c][0], stacked)
    # the stack adds its shift row, stacked means, signs and classes, not a second factor
    assert model.memory_bytes() <= before + classes * (4 * d + 8 * d + d + 8)
    assert model.memory_bytes() <= dense / 2 + classes * 32 * d
    model.save(tmp_path / "m.safetensors")
    back = load_strategy(tmp_path / "m.safetensors", {"exfecam": ExFeCAM})
    np.testing.assert_array_equal(back.decision_function(X, "d"), scores)


def test_unique_nbytes_counts_a_buffer_once():
    from clfusion_strategies.common.prototypes import unique_nbytes

    big = np.zeros((10, 10))
    assert unique_nbytes([big, big[:2], big[:, 3:]]) == big.nbytes
    assert unique_nbytes([big, np.zeros(3)]) == big.nbytes + 24
