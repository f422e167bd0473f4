"""The unknown test on hand-made cases (docs/model.md, "Unknown objects"): per class a conformal
p-value against the known classes' calibration scores, each put on its class's scale (minus the
median, over the median absolute deviation) and pooled: ``(1 + k) / (m + 1)`` with ``k`` of the
``m`` pooled scores at most the row's; a row is unknown when its best class p-value is below
``alpha``; an observation's domains are combined per class by Fisher's method, so one class must
fit every domain at once. The same rule for ``Model.classify``, ``predict``'s groups and a ROS
window.

The strategy's scores are the row itself (classes 0, 1, 2)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from fakebundle import FakeBundle

from clfusion.experiment import fusion
from clfusion.model.model import Model
from clfusion.ros.windows import Window, predict_window

#: per class its sorted out-of-sample own scores; class 1 has none. Class 0: median -2,
#: deviation 1; class 2: median -12, deviation 4; both standardise to -1, 0, 1, so the pooled
#: scores are -1, -1, 0, 0, 1, 1 and a p-value is (1 + k) / 7
CAL = {0: np.array([-3.0, -2.0, -1.0]), 2: np.array([-16.0, -12.0, -8.0])}
INF = np.inf


def _fisher2(a: float, b: float) -> float:
    """Fisher's combination of two p-values, by hand: chi2(4).sf(-2 ln ab) = ab (1 - ln ab)."""
    return a * b * (1.0 - math.log(a * b))


def test_class_pvalues_pool_the_standardised_calibration_scores():
    cal = [CAL[0], None, CAL[2]]
    rows = [
        [-2.0, 5.0, -14.0],  # class 0: z 0, four pooled at most 0: 5/7; class 2: z -0.5: 3/7
        [-5.0, -INF, -30.0],  # below every pooled score: 1/7; no score: NaN
        [0.0, 0.0, -8.0],  # z 2 and z 1 (ties count): 7/7; class 1 uncalibrated: 1
    ]
    got = fusion.class_pvalues(np.array(rows), cal)
    expect = [[5 / 7, 1.0, 3 / 7], [1 / 7, np.nan, 1 / 7], [1.0, 1.0, 1.0]]
    np.testing.assert_allclose(got, expect, equal_nan=True)
    np.testing.assert_allclose(fusion.known_pvalue(got), [1.0, 1 / 7, 1.0])
    assert fusion.known_pvalue(np.array([[np.nan, np.nan]])).tolist() == [0.0]
    # a class with fewer than three calibration scores is not judged: 1 for a finite score
    two = fusion.class_pvalues(np.array([[-100.0, -100.0]]), [CAL[0], np.array([-1.0, 0.0])])
    np.testing.assert_allclose(two, [[0.25, 1.0]])


def test_class_pvalues_follow_calibration_scores_changed_in_place():
    """The pooled calibration is cached by content (a ROS window asks four times): the same
    array changed in place, or a learn's new array, gives the p-values of its new scores."""
    cal = [CAL[0].copy(), None, CAL[2].copy()]
    row = np.array([[-2.0, 5.0, -14.0]])
    np.testing.assert_allclose(fusion.class_pvalues(row, cal), [[5 / 7, 1.0, 3 / 7]])
    cal[0] += 10.0  # class 0's median now 8: the row's z is -10, below every pooled score
    np.testing.assert_allclose(fusion.class_pvalues(row, cal), [[1 / 7, 1.0, 3 / 7]])
    cal[1] = np.array([5.0, 6.0, 7.0])  # class 1 judged (5: z -1, ties count) and pooled
    np.testing.assert_allclose(fusion.class_pvalues(row, cal), [[1 / 10, 4 / 10, 4 / 10]])


def test_unknown_is_strictly_below_alpha():
    p, flag = fusion.unknown_rows(np.array([[-5.0, -30.0], [-2.5, -30.0]]), [CAL[0], CAL[2]], 1 / 7)
    np.testing.assert_allclose(p, [1 / 7, 3 / 7])  # -2.5: z -0.5, two pooled below
    assert flag.tolist() == [False, False]  # 1/7 is not below 1/7
    assert fusion.unknown_rows(np.array([[-5.0, -30.0]]), [CAL[0], CAL[2]], 0.2)[1].tolist() == [
        True
    ]


def test_fisher_combination_by_hand_and_missing_domains():
    a = np.array([[0.1, 0.5, np.nan]])
    b = np.array([[0.2, np.nan, np.nan]])
    got = fusion.combine_pvalues([a, b])
    np.testing.assert_allclose(got[0, :2], [_fisher2(0.1, 0.2), 0.5])  # 0.0982..., one domain
    assert np.isnan(got[0, 2])
    three = fusion.combine_pvalues([np.array([0.1]), np.array([0.2]), np.array([0.3])])
    t = -math.log(0.1 * 0.2 * 0.3)  # chi2(6).sf(2t) = e^-t (1 + t + t^2/2)
    np.testing.assert_allclose(three, [0.006 * (1 + t + t * t / 2)])
    assert fusion.combine_pvalues([np.array([1.0]), np.array([1.0])])[0] == 1.0


class ScoresAreFeatures:
    """Stands in for a fitted strategy: a row's features are its class scores."""

    layers = 1
    classes_ = np.array([0, 1, 2])

    def decision_function(self, X, domain):
        return np.asarray(X, dtype=np.float64)


@dataclass
class PassThrough:
    """Stands in for a domain's extractor: a raw sample is its feature vector."""

    modality: str = "features"

    def features(self, raws, layers, origins):
        return np.stack(raws)


def _model(quantile: float = 0.8) -> Model:
    cal = {"d": dict(CAL), "e": {0: np.arange(-9.0, 0.0), 2: np.arange(-9.0, 0.0)}}
    return Model(
        ScoresAreFeatures(),
        ["a", "b", "c"],
        {"d": PassThrough(), "e": PassThrough()},
        cal,
        unknown_quantile=quantile,
    )


#: (scores of classes 0, 1, 2), predicted class, p-value, unknown at alpha 0.2
CASES = [
    ([-2.0, -INF, -20.0], 0, 5 / 7, False),
    ([-5.0, -INF, -30.0], 0, 1 / 7, True),  # untypical of both calibrated classes
    ([-15.0, -INF, -14.0], 2, 3 / 7, False),  # predicted 2: z -0.5 (class 0: z -13)
    ([-3.0, 5.0, -9.0], 1, 1.0, False),  # class 1 uncalibrated: a finite score gives 1
]


def test_classify_flags_by_the_best_class_pvalue():
    rows = [np.array(r) for r, *_ in CASES]
    model = _model()
    names, best, unknown, scores = model.classify("d", rows)
    assert names == ["abc"[c] for _, c, _, _ in CASES]
    np.testing.assert_allclose(model.known_pvalue("d", scores), [p for *_, p, _ in CASES])
    assert unknown.tolist() == [u for *_, u in CASES]
    # a looser alpha (quantile 0.9: alpha 0.1) keeps 1/7 known
    assert not _model(0.9).classify("d", rows)[2].any()


def test_a_window_combines_its_domains_per_class():
    """Domain d fits class 0 and domain e fits class 2, each alone typical (p 1); no one class
    fits both, so the window is unknown: neither domain's own flag can see that."""
    wide = {0: np.arange(-99.0, 0.0), 2: np.arange(-99.0, 0.0)}  # 198 pooled: p from 1/199
    model = _model(0.9)  # alpha 0.1
    model.calibration = {"d": dict(wide), "e": dict(wide)}
    d_row, e_row = np.array([0.0, -INF, -100.0]), np.array([-100.0, -INF, 0.0])
    window = Window(index=0, start=0.0, samples={"d": [d_row], "e": [e_row]})
    record = predict_window(model, window, ["d", "e"])
    assert record["per_domain"]["d"] == {"label": "a", "unknown": False, "p_known": 1.0}
    assert record["per_domain"]["e"] == {"label": "c", "unknown": False, "p_known": 1.0}
    # standardised by median -50 and deviation 25: 0 is z 2, above all 198 pooled (p 1); -100
    # is z -2, below all (1/199). Class 0: d 1, e 1/199; class 2 the same: Fisher 0.032
    assert record["p_known"] == pytest.approx(_fisher2(1.0, 1 / 199))
    assert record["unknown"] is True
    agree = Window(index=1, start=0.0, samples={"d": [d_row], "e": [d_row]})
    got = predict_window(model, agree, ["d", "e"])
    assert got["p_known"] == 1.0 and got["unknown"] is False
    # one domain alone: its own p-value (a window of d only)
    alone = predict_window(model, Window(index=2, start=0.0, samples={"d": [e_row]}), ["d", "e"])
    assert alone["p_known"] == 1.0 and alone["silent"] == ["e"]
    # the same observation through predict's groups: observation_unknown is the one rule
    p, flag = model.observation_unknown({"d": d_row[None], "e": e_row[None]})
    assert (p, flag) == (record["p_known"], True)


def test_old_cuts_load_with_the_flags_they_were_saved_with():
    """A bundle of the per-class cut rule: a score below every class's cut was unknown, a class
    with cut -inf accepted every finite score. Loaded, the p-value rule flags the same rows."""
    from clfusion.model.reading import read_calibration

    old = {"d": {"classes": np.array([0, 2]), "cuts": np.array([-2.0, -10.0])}}
    for alpha in (0.05, 0.3):
        cal = read_calibration(FakeBundle(old), alpha)["d"]
        model = _model(1.0 - alpha)
        model.calibration = {"d": cal}
        rows = [[-2.5, -INF, -11.0], [-2.0, -INF, -11.0], [-2.5, -INF, -10.0], [-9.0, 3.0, -20.0]]
        # below both cuts; at class 0's cut; at class 2's; class 1 had no cut (every row known)
        got = model.classify("d", [np.array(r) for r in rows])[2]
        assert got.tolist() == [True, False, False, False]
    cal = read_calibration(
        FakeBundle({"d": {"classes": np.array([0]), "cuts": np.array([-INF])}}), 0.05
    )
    assert cal["d"][0].size == 0  # a class without a cut: nothing to judge it by
    new = {"d": {"classes": np.array([0]), "counts": np.array([2]), "scores": np.array([1.0, 0.0])}}
    np.testing.assert_array_equal(read_calibration(FakeBundle(new), 0.05)["d"][0], [0.0, 1.0])
    from clfusion.core.errors import DataError

    bad = {"d": {"classes": np.array([0]), "counts": np.array([3]), "scores": np.array([1.0])}}
    with pytest.raises(DataError, match="not the model's unknown calibration"):
        read_calibration(FakeBundle(bad), 0.05)
