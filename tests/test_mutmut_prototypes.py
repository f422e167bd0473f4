"""``clfusion_strategies.common.prototypes``: the cases mutation testing found unpinned
(tools/mutation.py).

References are hand-worked numbers, ``np.cov``/``np.linalg.inv``/``np.linalg.pinv`` on the
same few rows, scikit-learn's ``oas``, or the distance formula written out below."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from clfusion_strategies.common import prototypes as P

from clfusion.core.errors import UsageError


def _direct(X, means, inverses):
    """Squared Mahalanobis distances of L2-normalised rows and means, written out."""
    xn = X / np.linalg.norm(X, axis=1, keepdims=True)
    mn = means / np.linalg.norm(means, axis=1, keepdims=True)
    pairs = list(zip(mn, inverses, strict=True))
    return np.array([[(x - m) @ inv @ (x - m) for m, inv in pairs] for x in xn])


def test_tukey_log_below_one_and_identity_at_one():
    x = np.array([0.5, 1.0, 2.0])
    np.testing.assert_allclose(P.tukey(x, 0), np.log(x))
    np.testing.assert_allclose(P.tukey(x, 0.0), [np.log(0.5), 0.0, np.log(2.0)])
    np.testing.assert_array_equal(P.tukey(np.array([-3.0, 0.25]), 1), [-3.0, 0.25])
    assert P.tukey(np.array([0.0]), 0)[0] == np.log(1e-12)


def test_l2_normalize_small_rows_and_a_single_vector():
    np.testing.assert_allclose(P.l2_normalize(np.array([[0.03, 0.04]])), [[0.6, 0.8]])
    np.testing.assert_allclose(P.l2_normalize(np.array([3.0, 4.0])), [0.6, 0.8])
    np.testing.assert_array_equal(P.l2_normalize(np.zeros((1, 2))), [[0.0, 0.0]])


def test_sample_covariance_of_two_rows_and_one():
    X = np.array([[1.0, 2.0], [3.0, 6.0]])
    # deviations (-1, -2), (1, 2); / (n - 1) = 1
    np.testing.assert_array_equal(P.sample_covariance(X), [[2.0, 4.0], [4.0, 8.0]])
    np.testing.assert_array_equal(P.sample_covariance(X[:1]), np.zeros((2, 2)))
    assert P.sample_covariance(X[:, :1]).shape == (1, 1)


def test_shrink_published_without_off_diagonal_entries_adds_none():
    cov = np.diag([1.0, 3.0])
    np.testing.assert_array_equal(P.shrink_published(cov), [[3.0, 0.0], [0.0, 5.0]])


def _published_once(cov, g1, g2):
    off = 1.0 - np.eye(len(cov))
    v1 = np.mean(np.diag(cov))
    nz = (cov * off)[(cov * off) != 0]
    return cov + g1 * v1 * np.eye(len(cov)) + g2 * (nz.mean() if nz.size else 0.0) * off


def test_shrink_official_applies_both_gammas_twice():
    cov = np.array([[2.0, 0.5], [0.5, 1.0]])
    want = _published_once(_published_once(cov, 0.5, 0.25), 0.5, 0.25)
    np.testing.assert_allclose(P.shrink_official(cov, 0.5, 0.25), want)


def test_shrink_definite_defaults_and_sizes():
    cov = np.array([[2.0, 0.5, 0.1], [0.5, 1.0, 0.2], [0.1, 0.2, 3.0]])
    # v1 = 2, v2 = mean of the six off-diagonal entries = 1.6 / 6; definite: no clip, exact
    want = cov + 2.0 * np.eye(3) + (1.6 / 6) * (1.0 - np.eye(3))
    np.testing.assert_array_equal(P.shrink_definite(cov), want)
    np.testing.assert_array_equal(P.shrink_definite(cov, 0.5, 0.0), cov + np.eye(3))
    np.testing.assert_array_equal(P.shrink_definite(np.array([[4.0]])), [[8.0]])
    two = np.array([[1.0, 0.5], [0.5, 1.0]])  # two features: v2 is the one covariance
    np.testing.assert_array_equal(P.shrink_definite(two), [[2.0, 1.0], [1.0, 2.0]])


@pytest.mark.parametrize("scale", [1.0, 0.01])
def test_shrink_definite_clips_eigenvalues_at_the_floor(scale):
    # [[1, 1], [1, 1]] * scale: eigenvalues 2 s (along (1, 1)) and 0 (along (1, -1)); no
    # shrinkage: v1 = s, the 0 is clipped to 1e-4 * s, so the result is s (1 + 1e-4 / 2) on the
    # diagonal and s (1 - 1e-4 / 2) off it
    cov = scale * np.ones((2, 2))
    want = scale * np.array([[1 + 0.5e-4, 1 - 0.5e-4], [1 - 0.5e-4, 1 + 0.5e-4]])
    np.testing.assert_allclose(P.shrink_definite(cov, 0.0, 0.0), want, rtol=1e-12)
    # just below the floor (an eigenvalue of 0.5e-4 s) is clipped up to it too
    flip = np.array([[1.0, -1.0], [-1.0, 1.0]])
    shy = cov + scale * 0.25e-4 * flip
    lowest = 1e-4 * scale * (1 + 0.25e-4)  # v1 of shy
    np.testing.assert_allclose(
        P.shrink_definite(shy, 0.0, 0.0), cov + lowest / 2 * flip, rtol=1e-12
    )
    np.testing.assert_allclose(
        P.shrink_definite(cov, 0.0, 0.0, floor=0.1),
        scale * np.array([[1.05, 0.95], [0.95, 1.05]]),
        rtol=1e-12,
    )


def test_correlation_gives_a_dead_feature_unit_variance():
    cov = np.array([[4.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(P.correlation(cov), [[1.0, 0.0], [0.0, 1.0]])


def test_normalize_cov_takes_a_rounding_negative_variance_as_zero_quietly():
    cov = np.array([[4.0, 0.0], [0.0, -1e-18]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = P.normalize_cov(cov)
    np.testing.assert_array_equal(got, [[1.0, 0.0], [0.0, -1e-18]])


@pytest.mark.parametrize("scale", [1.0, 1e-3])
def test_oas_intensity_is_scikit_learns(scale):
    from sklearn.covariance import empirical_covariance, oas

    rng = np.random.default_rng(0)
    X = scale * (rng.normal(size=(40, 3)) @ np.array([[1, 0.9, 0], [0, 0.5, 0.3], [0, 0, 1.0]]))
    _, want = oas(X)
    assert 0.0 < want < 1.0
    assert P.oas_intensity(empirical_covariance(X), len(X)) == pytest.approx(want, rel=1e-12)


def test_signs_are_int8():
    cov = np.array([[2.0, 0.5], [0.5, 1.0]])
    assert P.definite_inverse_factor(cov)[1].dtype == np.int8
    assert P.inverse_factor(cov)[1].dtype == np.int8


def _low_rank(dim, rank, scale=1.0, seed=0):
    rng = np.random.default_rng(seed)
    U = rng.normal(size=(dim, rank))
    diagonal = scale * (1.0 + rng.random(dim))
    return diagonal, np.diag(diagonal) + scale * (U @ U.T)


@pytest.mark.parametrize("scale", [1.0, 1e-12, 1e6])
def test_diagonal_low_rank_factor_inverts_at_any_scale(scale):
    diagonal, matrix = _low_rank(12, 3, scale)  # 3 * 3 < 12: worth it
    W, signs, inv_diag = P.diagonal_low_rank_factor(matrix, diagonal)
    assert signs.dtype == np.int8 and W.shape == (12, 3)
    got = np.diag(inv_diag) + (W * signs) @ W.T
    np.testing.assert_allclose(got, np.linalg.inv(matrix), rtol=1e-6, atol=1e-9 / scale)


def test_diagonal_low_rank_factor_declines_a_large_rank_or_a_bad_diagonal():
    diagonal, matrix = _low_rank(9, 3)  # 3 * 3 = 9: no smaller than dense
    assert P.diagonal_low_rank_factor(matrix, diagonal) is None
    diagonal, matrix = _low_rank(12, 3)
    for bad in (0.0, -1.0):  # the same low-rank part over a diagonal with a bad entry
        changed = diagonal.copy()
        changed[4] = bad
        shifted = matrix + np.diag(changed - diagonal)
        assert P.diagonal_low_rank_factor(shifted, changed) is None


def test_official_pinv_drops_singular_values_at_the_float32_epsilon():
    cov = np.diag([1.0, 1e-9]).astype(np.float32)
    np.testing.assert_array_equal(P.official_pinv(cov), np.diag([1.0, 0.0]))
    np.testing.assert_allclose(P.official_pinv(np.diag([1.0, 1e-9])), np.diag([1.0, 1e9]))


def _scorer(dtype=np.float64):
    """Domain ``a``: class 0 with a dense inverse, class 2 with a diagonal plus low rank."""
    rng = np.random.default_rng(1)
    d = 12
    s = P.PrototypeScorer(dtype=dtype)
    A = rng.normal(size=(d, d))
    dense = A @ A.T / d + np.eye(d)
    s.set("a", 0, rng.random(d) + 0.5, dense)
    diagonal, matrix = _low_rank(d, 2, seed=2)
    factor = P.diagonal_low_rank_factor(matrix, diagonal)
    s.set_factor("a", 2, rng.random(d) + 0.5, factor)
    return s, [dense, np.linalg.inv(matrix)]


def test_mixed_factors_score_as_the_direct_formula_in_blocks(monkeypatch):
    s, inverses = _scorer()
    X = 0.01 * (np.random.default_rng(4).random((31, 12)) + 0.1)  # rows of small norm
    means = np.stack([s.means["a"][0], s.means["a"][2]])
    # rank 12 (the dense class), 2 classes: blocks of 3 rows, the last one of 1
    monkeypatch.setattr(P, "SCORE_BLOCK_VALUES", 2 * 12 * 3)
    dist, cls = s.distances(X, "a")
    assert cls.tolist() == [0, 2]
    np.testing.assert_allclose(dist, _direct(X, means, inverses), rtol=1e-8)
    # after stacking, each factor is a view of the stack and still gives its inverse
    for c, inv in zip((0, 2), inverses, strict=True):
        assert s.factors["a"][c][0].shape[0] == 12
        np.testing.assert_allclose(s.inverse("a", c), inv, rtol=1e-8, atol=1e-12)
    assert np.shares_memory(s.factors["a"][0][0], s._stacked["a"][2])


def test_a_uniform_sign_factor_with_a_diagonal_adds_both_parts():
    diagonal, matrix = _low_rank(12, 2, seed=5)
    W, signs, inv_diag = P.diagonal_low_rank_factor(matrix, diagonal)
    s = P.PrototypeScorer()
    mean = np.linspace(0.5, 1.5, 12)
    s.set_factor("a", 0, mean, (W, np.full_like(signs, signs[0]), inv_diag))
    X = np.random.default_rng(6).random((5, 12)) + 0.1
    inv = np.diag(inv_diag) + signs[0] * W @ W.T
    np.testing.assert_allclose(s.distances(X, "a")[0], _direct(X, mean[None], [inv]), rtol=1e-8)


def test_more_rows_than_features():
    s = P.PrototypeScorer()
    s.set("a", 1, np.array([1.0, 2.0]), np.array([[2.0, 0.5], [0.5, 1.0]]))
    X = np.random.default_rng(7).random((9, 2)) + 0.1
    want = _direct(X, np.array([[1.0, 2.0]]), [np.array([[2.0, 0.5], [0.5, 1.0]])])
    np.testing.assert_allclose(s.distances(X, "a")[0], want, rtol=1e-10)


def test_a_float32_scorer_gives_float64_inverses_and_int8_signs():
    s, inverses = _scorer(np.float32)
    assert s.inverse("a", 0).dtype == np.float64
    s.set_factor("a", 5, np.ones(12), (np.eye(12), np.ones(12, dtype=np.int64)))
    assert s.factors["a"][5][1].dtype == np.int8
    assert s.factors["a"][5][0].dtype == np.float32


def test_an_inverse_with_a_zero_direction_keeps_sign_zero():
    s = P.PrototypeScorer()
    singular = np.array([[1.0, 0.0], [0.0, 0.0]])
    s.set("a", 0, np.ones(2), singular)
    np.testing.assert_allclose(s.inverse("a", 0), singular, atol=1e-15)


def test_classes_dim_and_the_unlearned_domain_message():
    s = P.PrototypeScorer()
    assert s.classes().dtype == np.int64 and s.classes().size == 0
    assert s.dim("a") is None
    with pytest.raises(UsageError) as info:
        s.scores(np.ones((1, 2)), "a", lambda x: x)
    assert str(info.value) == "domain 'a' has not been learned (learned: none)"
    s.set("b", 3, np.ones(4), None)
    s.set("a", 1, np.ones(4), None)
    assert s.dim("b") == 4 and s.dim("c") is None
    with pytest.raises(UsageError) as info:
        s.scores(np.ones((1, 4)), "c", lambda x: x)
    assert str(info.value) == "domain 'c' has not been learned (learned: a, b)"


def test_state_and_load_keep_diagonals_and_read_dense_inverses():
    s, inverses = _scorer()
    state = s.state()
    assert set(state["a"]) == {
        "mean|0",
        "mean|0|factor",
        "mean|0|signs",
        "mean|2",
        "mean|2|factor",
        "mean|2|signs",
        "mean|2|diagonal",
    }
    np.testing.assert_array_equal(state["a"]["mean|2|diagonal"], s.factors["a"][2][2])
    back = P.PrototypeScorer()
    back.load(state)
    for c, inv in zip((0, 2), inverses, strict=True):
        np.testing.assert_allclose(back.inverse("a", c), inv, rtol=1e-8, atol=1e-12)
    old = P.PrototypeScorer()
    old.load({"a": {"mean|0": np.ones(2), "mean|0|inverse": np.array([[2.0, 0.5], [0.5, 1.0]])}})
    np.testing.assert_allclose(old.inverse("a", 0), [[2.0, 0.5], [0.5, 1.0]])


def _rows(n, d, seed=0):
    return np.random.default_rng(seed).normal(size=(n, d)) + np.arange(d)


@pytest.mark.parametrize("dim, form", [(5, "packed"), (7, "factor")])
def test_thin_moments_merge_exactly_and_switch_form_at_the_documented_size(dim, form):
    # two single rows: factors of one (zero) row each; merged with the mean shift: 3 rows,
    # and 2 * 3 >= dim + 1 exactly when dim <= 5
    A, B = _rows(1, dim), _rows(1, dim, 1)
    a, b = P.RunningMoments(dim), P.RunningMoments(dim)
    a.update(A)
    b.update(B)
    assert a.factor is not None and b.factor is not None
    a.merge(b)
    assert (a.factor is None) == (form == "packed")
    both = np.vstack([A, B])
    np.testing.assert_allclose(a.mean, both.mean(axis=0))
    np.testing.assert_allclose(a.m2, np.cov(both, rowvar=False) * 1, atol=1e-12)
    # the same rows one update after the other: the same switch
    c = P.RunningMoments(dim)
    c.update(A)
    c.update(B)
    assert (c.factor is None) == (form == "packed")
    np.testing.assert_allclose(c.m2, a.m2, atol=1e-12)
    # a thin stream merged into an empty one is that stream
    e = P.RunningMoments(dim)
    e.merge(b)
    assert e.n == 1 and e.factor.shape == (1, dim)  # no mean-shift row from an empty side
    np.testing.assert_array_equal(e.mean, B[0])


def test_thin_merge_of_several_rows_each_side():
    A, B = _rows(3, 14), _rows(2, 14, 1) + 5.0
    a, b = P.RunningMoments(14), P.RunningMoments(14)
    a.update(A)
    b.update(B)
    a.merge(b)
    assert a.factor is not None and a.n == 5
    both = np.vstack([A, B])
    np.testing.assert_allclose(a.covariance(), np.cov(both, rowvar=False), atol=1e-12)
    one = P.RunningMoments(14)
    one.update(A[:1])
    one.merge(P.RunningMoments(14))
    assert one.n == 1


def test_covariance_of_two_rows_and_without_down_to_one_and_none():
    X = _rows(3, 4)
    m = P.RunningMoments(4)
    m.update(X)
    two = m.without(X[2:])
    assert two.n == 2
    np.testing.assert_allclose(two.covariance(), np.cov(X[:2], rowvar=False), atol=1e-12)
    one = m.without(X[1:])
    assert one.n == 1
    np.testing.assert_allclose(one.mean, X[0])
    none = m.without(X)
    assert none.n == 0 and not none.mean.any()
