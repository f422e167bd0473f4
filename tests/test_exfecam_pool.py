"""exFeCAM's pooled covariance (``pool``): each class's covariance blended with its domain's
pooled within-class one, exact under any batching, merge and reload, and 0 = per-class."""

from __future__ import annotations

import numpy as np
import pytest
from clfusion_strategies.common.prototypes import (
    definite_inverse,
    l2_normalize,
    mahalanobis,
    tukey,
)
from clfusion_strategies.exfecam import ExFeCAM, process_covariance

from clfusion.core.errors import UsageError


def _classes(n_per_class=(12, 20, 9, 15), dim=30, seed=0):
    """Classes of unequal sizes whose features vary together differently in each class (so
    per-class and pooled correlations differ), fewer rows than dimensions."""
    rng = np.random.default_rng(seed)
    X, y = [], []
    for c, n in enumerate(n_per_class):
        mixing = rng.normal(size=(2, dim)) * (c + 1) / len(n_per_class)
        live = rng.normal(size=(n, 2)) @ mixing + rng.normal(scale=0.4, size=(n, dim))
        X.append(np.abs(rng.uniform(1.0, 3.0, size=dim) + live))
        y.append(np.full(n, c))
    return np.concatenate(X), np.concatenate(y)


def _offline_pooled(X, y, pool=None):
    """The pooled estimator in one pass over all rows, independently of the streaming code:
    Tukey, L2 normalisation, ``np.cov`` per class, the pooled covariance over
    ``sum(n_c) - C`` degrees of freedom, the blend, Satterthwaite's row count, the processing
    (trace-scaled), its inverse."""
    rows = {int(c): l2_normalize(tukey(X[y == c], 0.5)) for c in np.unique(y)}
    dim = X.shape[1]
    dof = {c: len(r) - 1 for c, r in rows.items()}
    dof_pool = sum(dof.values())
    pooled = sum(dof[c] * np.cov(r, rowvar=False) for c, r in rows.items()) / dof_pool
    out = {}
    for c, r in rows.items():
        a = pool if pool is not None else dim / (dim + dof[c])
        w_other = a * (dof_pool - dof[c]) / dof_pool
        n_eff = 1.0 / ((1 - w_other) ** 2 / dof[c] + w_other**2 / (dof_pool - dof[c])) + 1
        blend = (1 - a) * np.cov(r, rowvar=False) + a * pooled
        cov = process_covariance(
            blend,
            n_eff,
            gamma1=1.0,
            gamma2=1.0,
            floor=1e-4,
            shrinkage="oas",
            mean=r.mean(0),
            scale="trace",
        )
        out[c] = (r.mean(0), definite_inverse(cov))
    return out


def _expected_scores(X, offline):
    cls = sorted(offline)
    means = np.stack([offline[c][0] for c in cls])
    return -mahalanobis(tukey(X, 0.5), means, np.stack([offline[c][1] for c in cls]))


def _fit(model, X, y, batch, order, experiences=((0, 1), (2, 3))):
    """Learn the classes experience by experience, ``batch`` rows at a time in ``order``."""
    for classes in experiences:
        idx = order[np.isin(y[order], classes)]
        for start in range(0, len(idx), batch):
            part = idx[start : start + batch]
            model.partial_fit(X[part], y[part], "d")
        model.end_experience("d")
    return model


@pytest.mark.parametrize("pool", [None, 0.5, 1.0])
def test_pooled_estimate_is_exact_for_any_batches_and_experiences(pool):
    """Every class is re-estimated when another class of its domain is learned, so after the
    stream each equals the offline pooled estimator, whatever the batch size or order."""
    X, y = _classes()
    expected = _expected_scores(X, _offline_pooled(X, y, pool))
    rng = np.random.default_rng(1)
    for batch in (1, 7, 64, len(X)):
        model = _fit(ExFeCAM(pool=pool, space="unit"), X, y, batch, rng.permutation(len(X)))
        np.testing.assert_allclose(model.decision_function(X, "d"), expected, rtol=1e-4)
    # the blend is not the per-class estimate: a wrong pool would show
    per_class = _fit(ExFeCAM(pool=0, space="unit"), X, y, 16, np.arange(len(X)))
    assert not np.allclose(per_class.decision_function(X, "d"), expected, rtol=1e-2)


def test_pool_zero_is_the_per_class_estimate():
    """``pool=0`` ignores the other classes: a class's prototype is the one it gets alone."""
    X, y = _classes()
    model = _fit(ExFeCAM(pool=0, space="unit"), X, y, 10, np.arange(len(X)))
    alone = ExFeCAM(pool=0, space="unit").partial_fit(X[y == 2], y[y == 2], "d")
    alone.end_experience("d")
    np.testing.assert_array_equal(model.prototype("d", 2)[1], alone.prototype("d", 2)[1])
    pooled = _fit(ExFeCAM(space="unit"), X, y, 10, np.arange(len(X)))
    assert not np.allclose(pooled.prototype("d", 2)[1], alone.prototype("d", 2)[1])


@pytest.mark.parametrize("params", [{"space": "unit"}, {"space": "tukey", "pool": 0.5}])
def test_merge_with_the_pool_equals_one_learner_on_all_rows(tmp_path, params):
    """Two learners on disjoint rows (shared and own classes) merge into the learner that saw
    every row; a saved and reloaded model predicts the same (the pool is derived, not saved)."""
    from clfusion.core.strategy import load_strategy

    X, y = _classes()
    half = np.arange(len(X)) % 2 == 0
    a = _fit(ExFeCAM(**params), X[half], y[half], 8, np.arange(half.sum()), ((0, 1, 2),))
    rest = ~half & (y != 2)
    b = _fit(ExFeCAM(**params), X[rest], y[rest], 5, np.arange(rest.sum()), ((0, 1, 3),))
    a.merge(b)
    seen = (half & (y != 3)) | rest
    whole = _fit(ExFeCAM(**params), X[seen], y[seen], 64, np.arange(seen.sum()))
    np.testing.assert_allclose(
        a.decision_function(X, "d"), whole.decision_function(X, "d"), rtol=1e-4
    )
    a.save(tmp_path / "m.safetensors")
    assert not any("pool" in name for name in a.state_arrays())
    back = load_strategy(tmp_path / "m.safetensors", {"exfecam": ExFeCAM})
    np.testing.assert_array_equal(back.decision_function(X, "d"), a.decision_function(X, "d"))


def test_gate_holds_rows_out_of_the_pool_too():
    """The gate's held-out statistics leave the held-out rows out of the class and of the
    pooled scatter: the pool without them is the pool of the remaining rows."""
    X, y = _classes()
    model = ExFeCAM(space="unit").partial_fit(X, y, "d")
    rows = model._features(X[y == 1])
    rest = model.moments_[("d", 1)].without(rows[::2])
    scatter, dof = model._pooled_without(("d", 1), rest)
    kept = np.ones(len(X), dtype=bool)
    kept[np.flatnonzero(y == 1)[::2]] = False
    offline = ExFeCAM(space="unit").partial_fit(X[kept], y[kept], "d")
    want, want_dof = offline._pooled("d")
    assert dof == want_dof
    np.testing.assert_allclose(scatter, want, atol=1e-9 * np.abs(want).max())


def test_pooled_thin_factor_where_the_domains_rows_are_few():
    """A pooled scatter has the rank of the domain's rows: where those are under a third of
    the dimensions the inverse stays a diagonal plus a thin factor, scoring as the dense one."""
    X, y = _classes(n_per_class=(10, 12, 9, 11), dim=160)
    model = _fit(ExFeCAM(space="unit"), X, y, 16, np.arange(len(X)))
    for c in range(4):
        assert len(model.scorer_.factors["d"][c]) == 3  # the thin form
    expected = _expected_scores(X, _offline_pooled(X, y))
    np.testing.assert_allclose(model.decision_function(X, "d"), expected, rtol=1e-4)


def _constant_features_case(seed, classes=8, dim=200, n_train=20, n_test=30, scale=5.0):
    """Half the features constant within each class at class-specific values, half noise,
    correlated in every other class only: so the classes' own correlation estimates differ
    (a per-class OAS intensity of 1 beside ones below 1) though nothing about the noise
    tells the classes apart."""
    rng = np.random.default_rng(seed)
    levels = rng.uniform(0.0, 1.0, size=(classes, dim // 2))
    mixing = rng.normal(size=(classes, dim - dim // 2))

    def rows(n):
        X = []
        for c in range(classes):
            latent = rng.normal(size=(n, 1)) * mixing[c] * scale * (c % 2)
            noise = np.abs(latent + rng.normal(size=(n, dim - dim // 2)))
            X.append(np.hstack([np.repeat(levels[c][None], n, axis=0), noise]))
        return np.vstack(X), np.repeat(np.arange(classes), n)

    return rows(n_train), rows(n_test)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_constant_features_case_is_nearest_class_mean_or_better(seed):
    """The case of per-class metrics on different scales: the default is within 0.5 points of
    nearest-class-mean (numpy, Euclidean on the same raw rows); learned as two experiences."""
    (X, y), (Xt, yt) = _constant_features_case(seed)
    means = np.stack([X[y == c].mean(axis=0) for c in range(8)])
    ncm = ((Xt[:, None, :] - means[None]) ** 2).sum(axis=2).argmin(axis=1)
    ncm_accuracy = 100 * np.mean(ncm == yt)
    order = np.random.default_rng(seed).permutation(len(X))
    model = _fit(ExFeCAM(space="unit"), X, y, 32, order, ((0, 1, 2, 3), (4, 5, 6, 7)))
    accuracy = 100 * np.mean(model.predict(Xt, "d") == yt)
    assert accuracy >= ncm_accuracy - 0.5


@pytest.mark.parametrize(
    "params, message",
    [
        ({"pool": 1.5}, "pool is a blend weight in"),
        ({"pool": -0.1}, "pool is a blend weight in"),
        ({"mode": "paper", "pool": 0.5}, "pool needs mode=exact"),
        ({"mode": "authors", "pool": 1.0}, "pool needs mode=exact"),
        ({"mode": "paper", "space": "unit"}, "space=unit needs mode=exact"),
        ({"space": "cosine"}, "space must be one of"),
    ],
)
def test_bad_pool(params, message):
    with pytest.raises(UsageError, match=message):
        ExFeCAM(**params)


def test_paper_and_authors_modes_take_pool_unset_or_zero():
    for mode in ("paper", "authors"):
        assert ExFeCAM(mode=mode, pool=0).pooling is False
        assert ExFeCAM(mode=mode).pooling is False


def test_the_default_is_the_pooled_unit_space_and_tukey_is_the_estimate_before():
    """Unset ``pool`` and ``space``: the unit space with the pooling rule; ``space="tukey"``
    unset ``pool`` is exactly ``pool=0``, the estimator before pooling (which keeps issue 23's
    dead-feature guarantee, test_dead_features.py)."""
    X, y = _classes()
    default = _fit(ExFeCAM(), X, y, 10, np.arange(len(X)))
    explicit = _fit(ExFeCAM(space="unit"), X, y, 10, np.arange(len(X)))
    assert default.pooling and default.unit_space
    np.testing.assert_array_equal(
        default.decision_function(X, "d"), explicit.decision_function(X, "d")
    )
    tukey = _fit(ExFeCAM(space="tukey"), X, y, 10, np.arange(len(X)))
    old = _fit(ExFeCAM(pool=0, space="tukey"), X, y, 10, np.arange(len(X)))
    assert not tukey.pooling and not tukey.unit_space
    np.testing.assert_array_equal(tukey.decision_function(X, "d"), old.decision_function(X, "d"))
    unit = explicit
    assert unit.pooling and unit.pool_in_force is None
