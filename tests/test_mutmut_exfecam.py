"""exFeCAM's edges that its other tests leave alone, each checked against a value worked out by
hand (written to kill what mutmut found surviving in ``strategies/exfecam.py`` and the
``strategies/common`` modules it uses: ``pooling``, ``estimates``, ``holdout``)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from clfusion_strategies.common.pooling import pool_weight
from clfusion_strategies.exfecam import ExFeCAM


@pytest.mark.parametrize(
    ("n", "pool_dof", "pool", "want"),
    [
        (5, 0, None, 0.0),  # no pooled scatter in the domain: the class keeps its own
        (5, 0, 0.25, 0.0),  # ... even with a fixed pool
        (5, -1, None, 0.0),
        (1, 4, None, 1.0),  # a class of one row has no covariance of its own
        (0, 4, 0.25, 1.0),
        (2, 1, None, 3 / 4),  # the rule d / (d + n - 1), d = 3: two rows are enough for it
        (5, 4, None, 3 / 7),
        (5, 4, 0.25, 0.25),  # a fixed pool where given
        (2, 4, 0.0, 0.0),
    ],
)
def test_pool_weight_by_hand(n, pool_dof, pool, want):
    got = pool_weight(n, pool_dof, 3, pool)
    assert isinstance(got, float) and got == pytest.approx(want, abs=1e-15)


#: the statistics of a one-row class without its row are of no rows (nan mean, not used)
EMPTY_REST = pytest.mark.filterwarnings(
    "ignore:Mean of empty slice:RuntimeWarning", "ignore:invalid value encountered:RuntimeWarning"
)


# -- a small stream: one domain, classes of 7, 4, 3 and 1 rows -----------------------------------


def _rows(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Non-negative rows (ReLU-like features) of four classes around distinct means in 6
    dimensions: 7, 4, 3 and 1 rows, interleaved so that no class's rows are contiguous."""
    rng = np.random.default_rng(seed)
    y = np.array([0, 1, 2, 0, 3, 1, 0, 2, 0, 1, 0, 2, 0, 1, 0])
    means = np.abs(rng.normal(size=(4, 6))) * 2
    X = np.abs(means[y] + 0.4 * rng.normal(size=(len(y), 6)))
    return X, y


def _fitted(X: np.ndarray, y: np.ndarray, end: bool = True, **params) -> ExFeCAM:
    model = ExFeCAM(**params)
    model.partial_fit(X, y, "v")
    if end:
        model.end_experience("v")
    return model


def _held_out_truth(X: np.ndarray, y: np.ndarray, rows: np.ndarray, cls: int) -> np.ndarray:
    """The distances of ``rows`` (indices of class ``cls``) to ``cls`` for a learner that
    never saw them: a fresh model fitted on every other row, its own score negated."""
    others = np.setdiff1d(np.arange(len(y)), rows)
    fresh = _fitted(X[others], y[others])
    column = list(fresh.classes_).index(cls)
    return -np.asarray(fresh.decision_function(X[rows], "v"), dtype=np.float64)[:, column]


@EMPTY_REST
def test_held_out_scores_equal_a_learner_that_never_saw_the_half():
    """Each row's own-class score is a fresh learner's on the other rows (its class's other
    half and every other class, pooled scatter included): halves by position within the
    class (0, 2, 4, ... and 1, 3, ...); a half whose rest has fewer than two rows keeps the
    model's own score (class 2 of three rows: its pair's rest is one row; class 3's one row);
    every other column is the model's own."""
    X, y = _rows()
    model = _fitted(X, y)
    own = np.asarray(model.decision_function(X, "v"), dtype=np.float64)
    got = model.held_out_scores(X, y, "v")
    assert got.dtype == np.float64 and got.shape == own.shape
    want = own.copy()
    for cls in range(4):
        mine = np.flatnonzero(y == cls)
        for half in (mine[0::2], mine[1::2]):
            if len(half) and len(mine) - len(half) >= 2:
                want[half, cls] = -_held_out_truth(X, y, half, cls)
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-6)
    assert not np.allclose(got, own)  # held out, the scores move
    # class 2's first half (rows 2 and 11) leaves one row, class 3's only row none
    assert got[2, 2] == own[2, 2] and got[11, 2] == own[11, 2] and got[4, 3] == own[4, 3]


def test_held_out_scores_of_rows_of_a_class_another_domain_learned_are_the_models_own():
    X, y = _rows()
    model = ExFeCAM()
    model.partial_fit(X[y != 3], y[y != 3], "v")
    model.partial_fit(X[:6] + 1.0, np.array([3, 3, 3, 0, 0, 0]), "w")
    model.end_experience("w")
    rows = np.flatnonzero(y == 3)
    got = model.held_out_scores(X[rows], y[rows], "v")
    np.testing.assert_array_equal(got, np.asarray(model.decision_function(X[rows], "v")))


def test_held_out_scores_outside_exact_mode_are_the_in_sample_ones():
    X, y = _rows()
    model = _fitted(X, y, mode="paper")
    got = model.held_out_scores(X, y, "v")
    np.testing.assert_array_equal(got, np.asarray(model.decision_function(X, "v")))


@EMPTY_REST
def test_gate_limits_are_the_quantile_of_held_out_distances_and_cached():
    """Within the experience (the buffer holds every row: at most 10 a class), a class's
    limit is the ``gate`` quantile of its buffered rows' distances to a learner without
    their half; a class with no held-out distance gets 0 (class 3, one row). The limits are
    kept for the same keys, and recomputed for others."""
    from clfusion_strategies.common.gate import calibrated_limit

    X, y = _rows()
    model = _fitted(X, y, end=False, gate=0.7)
    keys = sorted(model.buffer_)
    limits = model._gate_limits(keys)
    for cls in range(4):
        mine = np.flatnonzero(y == cls)
        found = [
            _held_out_truth(X, y, half, cls)
            for half in (mine[0::2], mine[1::2])
            if len(half) and len(mine) - len(half) >= 2
        ]
        want = calibrated_limit(np.concatenate(found) if found else np.zeros(0), 0.7)
        assert limits[cls] == pytest.approx(want, rel=2e-5), cls
    assert limits[3] == 0.0
    assert model._gate_limits(keys) is limits
    fewer = model._gate_limits(keys[:2])
    assert fewer is not limits and set(fewer) == {0, 1}


def test_pooled_scatter_sums_the_classes_of_two_rows_or_more():
    from clfusion_strategies.common.pooling import pooled_scatter
    from clfusion_strategies.common.prototypes import RunningMoments

    rng = np.random.default_rng(1)
    parts = [rng.normal(size=(n, 3)) for n in (1, 2, 4)]
    moments = []
    for rows in parts:
        m = RunningMoments(3)
        m.update(rows)
        moments.append(m)
    scatter, dof = pooled_scatter(moments, 3)
    want = sum((r - r.mean(0)).T @ (r - r.mean(0)) for r in parts[1:])
    np.testing.assert_allclose(scatter, want, atol=1e-12)
    assert dof == 1 + 3


# -- processed_diagonal: the diagonal that process_covariance adds to a low-rank part -----------


def _low_rank_case(d: int, n: int, seed: int = 2) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(n, d)) * np.linspace(0.2, 0.9, d) + 0.5
    return np.cov(rows, rowvar=False).reshape(d, d), rows.mean(axis=0)


@pytest.mark.parametrize("d", [1, 2, 5])
@pytest.mark.parametrize("scale", ["correlation", "trace"])
@pytest.mark.parametrize("shrinkage", ["fixed", "oas"])
def test_processed_diagonal_is_what_the_estimate_adds_beyond_the_scaled_scatter(
    d, scale, shrinkage
):
    """By hand: the shrunk matrix is ``cov + g1 v1 I + g2 v2 (J - I)`` (v1 the mean variance,
    v2 the mean off-diagonal, 0 for one feature), scaled by ``sqrt(var_i var_j)`` (its
    diagonal ``var``) or by the mean of ``var``, then blended ``(1 - rho) P + rho I``. So
    the estimate minus ``diag(processed_diagonal)`` is ``(1 - rho)(cov + g2 v2 J)`` scaled:
    variances below 1 (the scaling must divide, not multiply), and a class mean."""
    from clfusion_strategies.common.estimates import process_covariance, processed_diagonal
    from clfusion_strategies.common.prototypes import correlation, oas_intensity

    cov, mean = _low_rank_case(d, 3)
    g1, g2, n = 0.7, 0.4, 3
    with warnings.catch_warnings():  # numpy's deprecations (finfo(None)) are errors to come
        warnings.simplefilter("error", DeprecationWarning)
        full = process_covariance(cov, n, gamma1=g1, gamma2=g2, floor=1e-6,
                                  shrinkage=shrinkage, mean=mean, scale=scale)  # fmt: skip
        diag = processed_diagonal(cov, n, gamma1=g1, gamma2=g2, shrinkage=shrinkage,
                                  mean=mean, scale=scale)  # fmt: skip
    v1 = np.trace(cov) / d
    v2 = (cov.sum() - np.trace(cov)) / (d * d - d) if d > 1 else 0.0
    var = np.diag(cov) + g1 * v1
    denom = np.sqrt(np.outer(var, var)) if scale == "correlation" else np.mean(var)
    rho = 0.0 if shrinkage == "fixed" else oas_intensity(correlation(cov, mean), n)
    want = (1 - rho) * (cov + g2 * v2 * np.ones((d, d))) / denom
    np.testing.assert_allclose(full - np.diag(diag), want, atol=1e-12)
    assert diag.shape == (d,)


def test_processed_diagonal_reads_the_mean_for_a_dead_feature():
    """A feature at 1e12 that varies by 0.01 (a thousand float64 ulps of its value, so dead
    by the mean's rule; a live one by the variance rule, the others varying by about 1):
    with the mean the intensity differs from without it, and the diagonal follows the
    intensity given the mean."""
    from clfusion_strategies.common.estimates import processed_diagonal
    from clfusion_strategies.common.prototypes import correlation, oas_intensity

    rng = np.random.default_rng(4)
    live = rng.normal(size=(10, 1)) + 0.5 * rng.normal(size=(10, 3))  # correlated: rho < 1
    rows = np.column_stack([live, np.full(10, 1e12) + 0.01 * rng.normal(size=10)])
    cov, mean = np.cov(rows, rowvar=False), rows.mean(axis=0)
    rho = oas_intensity(correlation(cov, mean), 10)
    assert abs(rho - oas_intensity(correlation(cov), 10)) > 0.05
    fixed = processed_diagonal(cov, 10, gamma1=1.0, gamma2=1.0, shrinkage="fixed", mean=mean)
    got = processed_diagonal(cov, 10, gamma1=1.0, gamma2=1.0, shrinkage="oas", mean=mean)
    np.testing.assert_allclose(got, (1 - rho) * fixed + rho, rtol=1e-12)
    from clfusion_strategies.common.estimates import process_covariance
    from clfusion_strategies.common.prototypes import shrink_to_identity

    args = {"gamma1": 1.0, "gamma2": 1.0, "floor": 1e-4, "mean": mean}
    plain = process_covariance(cov, 10, shrinkage="fixed", **args)
    np.testing.assert_allclose(process_covariance(cov, 10, shrinkage="oas", **args),
                               shrink_to_identity(plain, rho), rtol=1e-12)  # fmt: skip


def test_process_covariance_clips_at_the_floor_it_is_given():
    """A scatter of two rows in four dimensions: the shrunk matrix's smallest eigenvalues
    are below a floor of 0.5 of the mean variance, which then binds (the default 1e-4 does
    not): the estimate is the normalised clipped matrix, not the default's."""
    from clfusion_strategies.common.estimates import process_covariance
    from clfusion_strategies.common.prototypes import normalize_cov, shrink_definite

    cov, mean = _low_rank_case(4, 2)
    args = {"gamma1": 0.2, "gamma2": 0.0, "shrinkage": "fixed", "mean": mean}
    got = process_covariance(cov, 2, floor=0.5, **args)
    np.testing.assert_allclose(got, normalize_cov(shrink_definite(cov, 0.2, 0.0, 0.5)), rtol=1e-12)
    assert not np.allclose(got, process_covariance(cov, 2, floor=1e-4, **args))


# -- authors mode ---------------------------------------------------------------------------


def test_authors_mode_sets_the_covariance_from_the_first_batch_of_two_rows():
    """A first batch of one row sets the mean and leaves the covariance pending; the next
    batch of two rows averages the mean and sets the covariance from its rows; a third batch
    averages the mean only. A class whose first batch has two rows is not pending: its next
    batch of two rows leaves the covariance alone (rows L2-normalised first)."""
    from clfusion_strategies.common.estimates import process_authors
    from clfusion_strategies.common.prototypes import l2_normalize, sample_covariance

    rng = np.random.default_rng(5)
    b1, b2, b3 = (np.abs(rng.normal(size=(n, 4))) + 0.1 for n in (1, 2, 3))
    model = ExFeCAM(mode="authors")
    for batch in (b1, b2, b3):
        model.partial_fit(batch, np.zeros(len(batch), dtype=np.int64), "v")
        model.partial_fit(
            batch[:2] if len(batch) > 1 else batch, np.ones(min(len(batch), 2), np.int64), "v"
        )
    u1, u2, u3 = (l2_normalize(b) for b in (b1, b2, b3))
    mean, cov = model.prototype("v", 0)
    want_mean = ((u1[0] + u2.mean(0)) / 2 + u3.mean(0)) / 2
    np.testing.assert_allclose(mean, want_mean, rtol=1e-12)
    np.testing.assert_allclose(
        cov, process_authors(sample_covariance(u2), model.gamma1), rtol=1e-12
    )
    # class 1 saw b1 (one row), then b2 (two rows: covariance set), then b3[:2] (mean only)
    mean1, cov1 = model.prototype("v", 1)
    np.testing.assert_allclose(mean1, ((u1[0] + u2.mean(0)) / 2 + u3[:2].mean(0)) / 2, rtol=1e-12)
    np.testing.assert_allclose(
        cov1, process_authors(sample_covariance(u2), model.gamma1), rtol=1e-12
    )
    fresh = ExFeCAM(mode="authors")
    fresh.partial_fit(b2, np.zeros(2, np.int64), "v")
    fresh.partial_fit(b3[:2], np.zeros(2, np.int64), "v")
    np.testing.assert_allclose(
        fresh.prototype("v", 0)[1], process_authors(sample_covariance(u2), 1.0)
    )


def test_authors_pairing_counts_the_rows_offered_over_the_batches():
    """Unlabeled row ``k`` of the experience is paired with buffer row ``k % m``: over three
    batches of one row, the pairing index runs 0, 1, 2, so only the row whose pair is its
    twin is taken (the buffer of one class holds three orthogonal rows)."""
    buffer = np.eye(3) + 0.01
    model = ExFeCAM(mode="authors", threshold=0.99)
    for row in buffer:  # one labeled row per batch: each joins the buffer (at most 6)
        model.partial_fit(row[None], np.zeros(1, np.int64), "v")
    assert len(model.buffer_[("v", 0)]) == 3
    order = [buffer[0], buffer[1], buffer[2]]
    got = [int(model.partial_fit_unlabeled(row[None], "v")[0]) for row in order]
    assert got == [0, 0, 0]  # offered 0, 1, 2: each row meets its twin
    model.end_experience("v")
    for row in buffer:
        model.partial_fit(row[None], np.zeros(1, np.int64), "v")
    shifted = [int(model.partial_fit_unlabeled(row[None], "v")[0]) for row in order[1:] + order[:1]]
    assert shifted == [-1, -1, -1]


# -- merge, state, resume -------------------------------------------------------------------


def test_merge_refuses_in_one_line_and_maps_only_the_classes_named():
    from clfusion.core.errors import UsageError

    X, y = _rows()
    mine = _fitted(X, y)
    for other in (_fitted(X, y, gamma1=0.5), object()):
        with pytest.raises(UsageError) as err:
            mine.merge(other)
        assert str(err.value) == (
            "exfecam models merge only with an exfecam model of the same parameters"
        )
    paper = _fitted(X, y, mode="paper")
    with pytest.raises(UsageError) as err:
        paper.merge(_fitted(X, y, mode="paper"))
    assert str(err.value) == (
        "exfecam mode=paper models cannot be merged exactly (they keep processed "
        "covariances, not counts and scatter matrices); use mode=exact"
    )
    open_rows = _fitted(X, y, end=False)
    with pytest.raises(UsageError) as err:
        open_rows.merge(_fitted(X, y))
    assert str(err.value) == (
        "strategy 'exfecam' has rows not finalised yet: call end_experience (or finalise) "
        "before merging"
    )
    both = _fitted(X, y)
    both.merge(_fitted(X[y < 2], y[y < 2]), classes={0: 7})  # class 1 keeps its number
    assert sorted(k[1] for k in both.moments_) == [0, 1, 2, 3, 7]
    assert both.moments_[("v", 1)].n == 2 * int((y == 1).sum())
    assert both.moments_[("v", 7)].n == int((y == 0).sum())


def test_state_arrays_mid_experience_hold_the_moments_and_paper_covariances():
    """Before any prototype is finalised the scorer holds no domain: the state still
    carries every class's moments (exact) or covariance (paper)."""
    X, y = _rows()
    exact = _fitted(X, y, end=False).state_arrays()
    assert [exact[f"domain|0|v|n|{c}"].tolist() for c in range(4)] == [[7], [4], [3], [1]]
    paper = _fitted(X, y, end=False, mode="paper")
    state = paper.state_arrays()
    for c in range(4):
        np.testing.assert_array_equal(state[f"domain|0|v|cov|{c}"], paper.paper_[("v", c)][1])


def test_resume_state_carries_the_reservoirs_generator():
    first = ExFeCAM(seed=0)
    first._rng.integers(0, 100, size=7)
    state = first.resume_state()
    assert list(state) == ["rng"]
    second = ExFeCAM(seed=9)
    second.restore_resume_state(state)
    assert (
        second._rng.integers(0, 10**9, size=4).tolist()
        == first._rng.integers(0, 10**9, size=4).tolist()
    )
    untouched = ExFeCAM(seed=9)
    untouched.restore_resume_state({})
    assert untouched._rng.integers(0, 10**9) == np.random.default_rng(9).integers(0, 10**9)


# -- pseudo-labelling -----------------------------------------------------------------------


def test_unlabeled_rows_of_another_width_are_refused_within_the_experience():
    from clfusion.core.errors import DataError

    X, y = _rows()
    model = _fitted(X, y, end=False)
    with pytest.raises(DataError, match="has 5 features, this domain was learned with 6"):
        model.partial_fit_unlabeled(X[:3, :5], "v")


@EMPTY_REST
def test_the_gate_never_lets_through_a_row_below_the_threshold():
    """A class's mean passes the gate (nearest prototype, nearest distance) but its cosine
    to the buffered rows is below a threshold of 0.9999: rejected."""
    X, y = _rows()
    model = _fitted(X, y, end=False, gate=1.0, threshold=0.9999)
    row = X[y == 0].mean(axis=0, keepdims=True)
    rows = np.vstack([X[:1], row])  # a buffered row itself (cosine 1), then the mean
    assert model.partial_fit_unlabeled(rows, "v").tolist() == [0, -1]
    loose = _fitted(X, y, end=False, gate=1.0, threshold=0.0)
    assert loose.partial_fit_unlabeled(row, "v").tolist() == [0]  # the gate alone takes it


def test_prototype_with_pooling_is_the_pooled_estimate():
    """With ``pool=1`` a class of two rows or more takes the domain's pooled covariance
    (the scatter over its degrees of freedom), worth ``dof + 1`` rows (Satterthwaite's
    count of the blend of the two estimates at weights by their degrees of freedom)."""
    from clfusion_strategies.common.estimates import process_covariance

    X, y = _rows()
    model = _fitted(X, y, pool=1.0, shrinkage="fixed")  # OAS would take 11 rows to the identity
    Z = model._features(X)
    scatter = sum(
        (Z[y == c] - Z[y == c].mean(0)).T @ (Z[y == c] - Z[y == c].mean(0)) for c in range(3)
    )
    dof = len(y) - 1 - 3  # class 3's one row adds nothing
    mean = Z[y == 1].mean(0)
    want = process_covariance(scatter / dof, dof + 1, gamma1=1.0, gamma2=1.0, floor=1e-4,
                              shrinkage="fixed", mean=mean, scale="trace")  # fmt: skip
    got_mean, got = model.prototype("v", 1)
    np.testing.assert_allclose(got_mean, mean, rtol=1e-12)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert not np.allclose(got, np.diag(np.diag(got)), atol=1e-3)  # not the identity's shape


def test_blend_pooled_by_hand():
    """``(1 - w) S_c + w S_pooled`` and Satterthwaite's row count ``1 / (w_c^2 / dof_c +
    w_o^2 / dof_o) + 1``, with ``w_o = w dof_o / dof`` the other classes' share of the pool:
    a class of 4 rows beside one of 5 (w = 0.3), a class of one row (w = 1, no covariance of
    its own: worth the pool's dof + 1), a class alone in its domain (w = 0.5: the pool is its
    own scatter), and w = 0 (the class's own covariance and count)."""
    from clfusion_strategies.common.pooling import blend_pooled, pooled_scatter
    from clfusion_strategies.common.prototypes import RunningMoments

    rng = np.random.default_rng(6)

    def moments(n):
        m = RunningMoments(3)
        m.update(rng.normal(size=(n, 3)))
        return m

    four, five, one = moments(4), moments(5), moments(1)
    pooled = pooled_scatter([four, five, one], 3)
    scatter, dof = pooled
    assert dof == 7
    blend, rows = blend_pooled(four, pooled, 0.3)
    np.testing.assert_allclose(blend, 0.7 * four.covariance() + 0.3 * scatter / 7, atol=1e-12)
    w_other = 0.3 * 4 / 7
    assert rows == pytest.approx(1 / ((1 - w_other) ** 2 / 3 + w_other**2 / 4) + 1, rel=1e-12)
    blend, rows = blend_pooled(one, pooled, 1.0)
    np.testing.assert_allclose(blend, scatter / 7, atol=1e-12)
    assert rows == pytest.approx(8.0, rel=1e-12)
    alone = pooled_scatter([four], 3)
    blend, rows = blend_pooled(four, alone, 0.5)
    np.testing.assert_allclose(blend, four.covariance(), atol=1e-12)
    assert rows == pytest.approx(3 + 1, rel=1e-12)
    blend, rows = blend_pooled(four, pooled, 0.0)
    np.testing.assert_array_equal(blend, four.covariance())
    assert rows == 4.0 and type(rows) is float


def test_an_exact_prototype_reads_its_class_mean_for_a_dead_feature():
    """``space=tukey`` with ``beta=1`` (rows as they are, no pooling): a feature at 1e8 that
    varies by 1e-5 is dead only by the mean's rule, so the prototype's estimate is the one
    given the class mean, which differs from the one without it."""
    from clfusion_strategies.common.estimates import process_covariance

    rng = np.random.default_rng(8)
    live = rng.normal(size=(12, 1)) + 0.5 * rng.normal(size=(12, 3))
    X = np.column_stack([live, 1e8 + 1e-5 * rng.normal(size=12)])
    model = _fitted(X, np.zeros(12, np.int64), space="tukey", beta=1.0)
    cov, mean = np.cov(X, rowvar=False), X.mean(axis=0)
    args = {"gamma1": 1.0, "gamma2": 1.0, "floor": 1e-4, "shrinkage": "oas"}
    want = process_covariance(cov, 12, mean=mean, **args)
    np.testing.assert_allclose(model.prototype("v", 0)[1], want, rtol=1e-6, atol=1e-9)
    assert not np.allclose(want, process_covariance(cov, 12, **args), rtol=1e-6, atol=1e-9)


def test_predicting_refuses_unfinalised_rows_and_another_width():
    from clfusion.core.errors import DataError, UsageError

    X, y = _rows()
    with pytest.raises(UsageError) as err:
        _fitted(X, y, end=False).decision_function(X, "v")
    assert str(err.value) == (
        "strategy 'exfecam' has rows not finalised yet: call end_experience (or finalise) "
        "before predicting"
    )
    with pytest.raises(DataError, match="has 5 features, this domain was learned with 6"):
        _fitted(X, y).decision_function(X[:, :5], "v")


def test_processed_diagonal_of_a_feature_without_variance_divides_by_one():
    """With ``gamma1 = 0`` a feature constant within the class has no variance even after
    the shrinkage: its scale is taken as 1 (no division by zero), the others' as their
    variance."""
    from clfusion_strategies.common.estimates import processed_diagonal

    cov, _ = _low_rank_case(4, 6)
    cov[3, :] = cov[:, 3] = 0.0
    got = processed_diagonal(cov, 6, gamma1=0.0, gamma2=0.5, shrinkage="fixed")
    ridge = -0.5 * (cov.sum() - np.trace(cov)) / 12
    want = ridge / np.array([*np.diag(cov)[:3], 1.0])
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_authors_mode_pseudo_inverts_a_class_of_identical_rows():
    """The authors' estimate of two identical rows is the zero matrix; its pseudo-inverse is
    zero too, so every row is at distance 0 from that class (their ``np.linalg.pinv``), where
    an inverse would fail."""
    X = np.array([[1.0, 2, 3, 4], [1, 2, 3, 4], [0.5, 1, 0.2, 3], [0.1, 2, 1, 0.3], [2, 0.3, 1, 1]])
    model = _fitted(X, np.array([0, 0, 1, 1, 1]), mode="authors")
    np.testing.assert_array_equal(model.prototype("v", 0)[1], np.zeros((4, 4)))
    scores = np.asarray(model.decision_function(X, "v"))
    assert np.isfinite(scores).all() and (scores[:, 0] == 0).all() and (scores[:, 1] < 0).all()


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"mode": "authors", "beta": 0.7},
         "exfecam mode=authors fixes beta, gamma2, shrinkage, floor; leave beta unset"),
        ({"mode": "paper", "pool": 0.5},
         "exfecam pool needs mode=exact (it sums the classes' streaming scatters), "
         "got mode=paper; leave pool unset or 0"),
        ({"mode": "paper", "space": "unit"},
         "exfecam space=unit needs mode=exact, got mode=paper; leave space unset or tukey"),
    ],
)  # fmt: skip
def test_parameters_that_need_exact_mode_are_refused_in_one_line(params, message):
    from clfusion.core.errors import UsageError

    with pytest.raises(UsageError) as err:
        ExFeCAM(**params)
    assert str(err.value) == message


def test_defaults_take_two_layers_and_a_buffer_of_one_keeps_one_row_a_class():
    assert ExFeCAM().layers == 2
    X, y = _rows()
    model = _fitted(X, y, end=False, buffer_per_class=1)
    assert sorted(model.buffer_) == [("v", c) for c in range(4)]
    assert all(len(rows) == 1 for rows in model.buffer_.values())


def test_the_reservoir_is_vitters_algorithm_r_with_the_models_generator():
    """Per class, the first ``k`` rows fill the buffer; row ``t`` after them (``seen`` rows
    before it) draws ``j`` uniform in ``[0, seen]`` from the seeded generator and replaces
    slot ``j`` when ``j < k``: replayed here with the same generator, row by row."""
    rng = np.random.default_rng(11)
    X = rng.normal(size=(40, 3))
    y = rng.integers(0, 2, size=40)
    model = ExFeCAM(buffer_per_class=3, seed=4)
    model.partial_fit(np.abs(X), y, "v")
    draws, want, seen = np.random.default_rng(4), {0: [], 1: []}, {0: 0, 1: 0}
    for row, cls in zip(np.abs(X), y, strict=True):
        cls = int(cls)
        if seen[cls] < 3:
            want[cls].append(row)
        else:
            j = int(draws.integers(0, seen[cls] + 1))
            if j < 3:
                want[cls][j] = row
        seen[cls] += 1
    for cls in (0, 1):
        np.testing.assert_array_equal(model.buffer_[("v", cls)], np.array(want[cls]))


def test_paper_mode_checks_the_width_and_processes_each_batch_with_its_rows_and_mean():
    """``paper``: a first batch's prototype is the estimate of its rows (their count, not the
    dimension, and their mean, which marks the feature at 1e8 dead); a later batch of
    another width is refused; the scores are the Mahalanobis distances to that estimate's
    inverse (FeCAM's, on L2-normalised rows and mean)."""
    from clfusion_strategies.common.estimates import process_covariance
    from clfusion_strategies.common.prototypes import definite_inverse, mahalanobis

    from clfusion.core.errors import DataError

    rng = np.random.default_rng(8)
    live = rng.normal(size=(12, 1)) + 0.5 * rng.normal(size=(12, 3))
    X = np.column_stack([live, 1e8 + 1e-5 * rng.normal(size=12)])
    model = ExFeCAM(mode="paper", beta=1.0)
    model.partial_fit(X, np.zeros(12, np.int64), "v")
    with pytest.raises(DataError, match="has 3 features, this domain was learned with 4"):
        model.partial_fit(X[:, :3], np.zeros(12, np.int64), "v")
    mean, cov = model.prototype("v", 0)
    args = {"gamma1": 1.0, "gamma2": 1.0, "floor": 1e-4, "shrinkage": "oas"}
    want = process_covariance(np.cov(X, rowvar=False), 12, mean=X.mean(axis=0), **args)
    np.testing.assert_allclose(cov, want, rtol=1e-6, atol=1e-9)
    model.partial_fit(np.abs(X[:6]) + 1, np.ones(6, np.int64), "v")
    model.end_experience("v")
    means = np.stack([model.prototype("v", c)[0] for c in (0, 1)])
    inverses = np.stack([definite_inverse(model.prototype("v", c)[1]) for c in (0, 1)])
    rows = np.abs(X[:4]) + 0.5
    distances = mahalanobis(model._features(rows), means, inverses)
    got = -np.asarray(model.decision_function(rows, "v"), dtype=np.float64)
    np.testing.assert_allclose(got, distances, rtol=1e-3, atol=1e-4)
