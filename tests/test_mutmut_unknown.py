"""The unknown flag: ``Model._calibrate`` (each class's out-of-sample scores), ``Model.classify``
and the ROS window predictor's flag, on a one-feature strategy whose scores are worked out by
hand.

The strategy scores a row by ``-scale * |x - mean of the class's rows|``, so every calibration
score and p-value below is a few hand-computed numbers (mutation testing, tools/mutation.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clfusion.core.errors import UsageError
from clfusion.core.strategy import Strategy
from clfusion.model.model import Model
from clfusion.ros.windows import Window, predict_window


class MeanStrategy(Strategy):
    name = "mean-1d"
    description = "score: minus scale times the distance to the class mean (tests only)"
    layers = 1

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale
        self.rows: dict[str, dict[int, list[float]]] = {}
        self.pending: dict[str, dict[int, list[float]]] = {}

    def partial_fit(self, X, y, domain):
        # as the prototype strategies: rows count once their experience ends
        for x, c in zip(np.asarray(X)[:, 0], y, strict=True):
            self.pending.setdefault(domain, {}).setdefault(int(c), []).append(float(x))
        return self

    def end_experience(self, domain):
        for c, xs in self.pending.pop(domain, {}).items():
            self.rows.setdefault(domain, {}).setdefault(c, []).extend(xs)

    @property
    def classes_(self):
        return np.array(sorted({c for t in self.rows.values() for c in t}), dtype=np.int64)

    def decision_function(self, X, domain):
        if domain not in self.rows:  # as PrototypeScorer.scores
            raise UsageError(f"domain {domain!r} has not been learned")
        X = np.asarray(X, dtype=float)
        out = np.full((len(X), len(self.classes_)), -np.inf)
        for j, c in enumerate(self.classes_):
            if c in self.rows.get(domain, {}):
                out[:, j] = -self.scale * np.abs(X[:, 0] - np.mean(self.rows[domain][c]))
        return out

    def state_arrays(self):
        return {}

    def load_state_arrays(self, arrays):
        return None


class Part:
    """A domain part whose features are the raw values themselves (a tactile one: the mean of
    each raw series); it keeps the origins it was handed, which name samples in errors."""

    def __init__(self, modality: str = "features") -> None:
        self.modality = modality
        self.origins: list[str] = []

    def features(self, raws, layers, origins):
        assert layers == 1 and len(origins) == len(raws)
        self.origins += origins
        return np.array([np.mean(r) for r in raws], dtype=float).reshape(-1, 1)


def _model(scale: float = 1.0, quantile: float = 0.4, cal=None) -> Model:
    """Quantile 0.4: alpha 0.6, so one calibration score ``v`` flags a score below it (p 1/2)."""
    strategy = MeanStrategy(scale)
    names = ["c0", "c1", "c2", "c3", "c4"]
    parts = {"a": Part(), "b": Part(), "t": Part("tactile")}
    table = {d: {c: np.array(v, dtype=float) for c, v in t.items()} for d, t in (cal or {}).items()}
    return Model(strategy, names, parts, table, unknown_quantile=quantile)


def _learn(model, domain, xs, ys):
    model.strategy.partial_fit(np.array(xs, dtype=float)[:, None], np.array(ys), domain)
    model.strategy.end_experience(domain)


# class 0: four rows, alternate rows are the two folds; classes 1 and 4: one row each (no
# out-of-sample score: cut -inf; 1 sorts inside the fitted classes [0, 3], 4 past them);
# class 3: two rows. The rows of the classes interleave: folds alternate within a class.
Y = np.array([0, 1, 0, 3, 0, 3, 4, 0])
X = np.array([0.0, 10.0, 1.0, 20.0, 2.0, 24.0, 30.0, 5.0])[:, None]


@pytest.mark.parametrize("scale", [1.0, 2.0])
def test_calibration_keeps_each_class_out_of_sample_scores_sorted(scale):
    # five folds: class 0's rows 0, 1, 2, 5 are one to a fold, each scored by the mean of the
    # other three: 0 by 8/3, 1 by 7/3, 2 by 2, 5 by 1. Class 3, rows 20, 24: each scored by
    # the other: -4, -4. Classes 1 and 4 have one row: no out-of-sample score.
    cal = _model(scale)._calibrate("a", X, Y)
    assert sorted(cal) == [0, 1, 3, 4] and all(type(k) is int for k in cal)
    np.testing.assert_allclose(cal[0], np.array([-4.0, -8 / 3, -4 / 3, 0.0]) * scale)
    np.testing.assert_array_equal(cal[3], np.array([-4.0, -4.0]) * scale)
    assert cal[1].size == 0 and cal[4].size == 0


def test_no_class_with_two_rows_gives_no_calibration():
    cal = _model()._calibrate("a", np.array([[1.0], [2.0]]), np.array([0, 3]))
    assert sorted(cal) == [0, 3] and cal[0].size == 0 and cal[3].size == 0


def test_calibration_fits_fresh_learners_and_leaves_the_model_alone():
    model = _model()
    _learn(model, "a", [100.0], [2])
    model._calibrate("a", X, Y)
    assert model.strategy.rows == {"a": {2: [100.0]}} and model.strategy.pending == {}


def test_classify_flags_a_row_untypical_of_every_class():
    # both classes calibrated by -3, -2, -1 (median -2, deviation 1): pooled standardised
    # scores -1, -1, 0, 0, 1, 1, p (1 + k) / 7; alpha 0.3 flags p 1/7 only (a score below -3)
    model = _model(quantile=0.7, cal={"a": {0: [-3.0, -2.0, -1.0], 3: [-3.0, -2.0, -1.0]}})
    _learn(model, "a", [0.0, 10.0], [0, 3])
    names, best, unknown, scores = model.classify("a", [0.5, 5.0, 8.0, 9.0, 4.0, 2.5])
    # scores to class 0 (mean 0) and 3 (mean 10): 0.5 -> -0.5, -9.5; 5 -> -5, -5;
    # 8 -> -8, -2 (class 3: z 0, 5/7); 9 -> -9, -1; 4 -> -4, -6 (untypical of both);
    # 2.5 -> -2.5, -7.5: class 0 z -0.5, 3/7
    np.testing.assert_array_equal(
        scores,
        [[-0.5, -9.5], [-5.0, -5.0], [-8.0, -2.0], [-9.0, -1.0], [-4.0, -6.0], [-2.5, -7.5]],
    )
    assert names == ["c0", "c0", "c3", "c3", "c0", "c0"]
    np.testing.assert_array_equal(best, [-0.5, -5.0, -2.0, -1.0, -4.0, -2.5])
    np.testing.assert_allclose(
        model.known_pvalue("a", scores), [1.0, 1 / 7, 5 / 7, 1.0, 1 / 7, 3 / 7]
    )
    np.testing.assert_array_equal(unknown, [False, True, False, False, True, False])
    model.unknown_quantile = 0.5  # alpha 0.5: 3/7 is below it
    assert model.classify("a", [5.0, 2.5])[2].tolist() == [True, True]
    model.unknown_quantile = 0.9  # alpha 0.1: 1/7 is not
    assert not model.classify("a", [5.0, 2.5])[2].any()


def test_a_class_without_calibration_accepts_every_finite_score_and_infinite_never_count():
    model = _model(cal={"a": {0: [-1.0]}})
    _learn(model, "a", [0.0, 10.0], [0, 3])
    _learn(model, "b", [0.0], [0])
    assert model.classify("a", [50.0])[2].tolist() == [False]  # class 3 uncalibrated: p 1
    # domain b knows class 0 only: class 3 scores -inf, no evidence either way; b has no
    # calibration, so any finite score to class 0 is known
    _, _, unknown, scores = model.classify("b", [7.0])
    assert scores[0, 1] == -math.inf and unknown.tolist() == [False]
    model.calibration["b"] = {0: np.array([-1.0])}  # one score: too few to judge
    assert model.classify("b", [7.0])[2].tolist() == [False]
    model.calibration["b"] = {0: np.array([-3.0, -2.0, -1.0])}
    assert model.classify("b", [7.0])[2].tolist() == [True]  # -7: below all three, p 1/4


def test_a_window_is_unknown_only_when_every_domain_with_samples_is():
    three = [-3.0, -2.0, -1.0]
    model = _model(cal={"a": {0: three, 3: three}, "b": {0: three}})
    _learn(model, "a", [0.0, 10.0], [0, 3])
    _learn(model, "b", [0.0], [0])
    # domain a: samples 4 and 6, mean scores (-5, -5): p 1/7 to both; domain b: sample
    # 0.5, score -0.5 to class 0 (z 1.5: p 1), -inf to class 3
    window = Window(3, 0.0, 1.0, {"a": [np.array(4.0), np.array(6.0)], "b": [np.array(0.5)]})
    window.closed_by = "duration"
    got = predict_window(model, window, ["a", "b", "c"])
    assert got["per_domain"] == {
        "a": {"label": "c0", "unknown": True, "p_known": 1 / 7},
        "b": {"label": "c0", "unknown": False, "p_known": 1.0},
    }
    # class 0: Fisher of a's 1/7 and b's 1: (1 + ln 7) / 7 = 0.42, below alpha 0.6: the
    # window is unknown though b alone is not; class 3: a's 1/7 alone
    assert got["p_known"] == pytest.approx((1.0 + math.log(7.0)) / 7.0)
    assert got["unknown"] is True
    # fused (clfusion.experiment.fusion): each sample's scores over its domain's temperature
    # (1: this model has no calibration evidence) as log-softmax, a domain's samples averaged,
    # summed over domains, reported as a softmax. a: (-4, -6) and (-6, -4) average to equal
    # log-posteriors; b's -inf takes b's lowest score, -0.5: equal too. A tie: (0.5, 0.5)
    assert got["scores"] == pytest.approx({"c0": 0.5, "c3": 0.5})
    assert got["label"] == "c0" and got["window"] == 3 and got["closed_by"] == "duration"
    assert got["domains"] == ["a", "b"] and got["silent"] == ["c"]
    assert got["samples"] == {"a": 2, "b": 1, "c": 0}
    only_a = predict_window(model, Window(4, 0.0, 1.0, {"a": [np.array(4.0)]}), ["a", "b"])
    assert only_a["unknown"] is True and only_a["silent"] == ["b"]
    # (-4, -6): softmax 1 / (1 + e^-2) = 0.8808 to class 0
    assert only_a["scores"] == pytest.approx({"c0": 1 / (1 + math.exp(-2)), "c3": 0.1192029})
    # a's temperature 2 (its evidence's last number is log 2): (-4, -6) / 2 -> log-softmax
    # (-0.31326, -1.31326), (-7, -3) / 2 -> (-2.12693, -0.12693), mean (-1.22010, -0.72010):
    # class 3 ahead by 0.5, posterior (1 / (1 + e^0.5), e^0.5 / (1 + e^0.5))
    model.scale_evidence["a"] = np.array([0.5, 0.5, 0.0, math.log(2.0)])
    warm = predict_window(model, Window(6, 0.0, 1.0, {"a": [np.array(4.0), np.array(7.0)]}), ["a"])
    assert warm["scores"] == pytest.approx({"c0": 0.3775407, "c3": 0.6224593})
    assert warm["label"] == "c3"
    with pytest.raises(ValueError) as info:
        predict_window(model, Window(5, 0.0, 1.0, {"a": []}), ["a"])
    assert str(info.value) == "window has no samples"


def test_window_flag_calibration_origins_and_a_tactile_series():
    three = [-3.0, -2.0, -1.0]
    model = _model(cal={"a": {0: three}, "t": {0: three, 3: three, 4: three}})
    _learn(model, "a", [0.0, 10.0, 20.0], [0, 3, 4])
    _learn(model, "t", [0.0, 10.0, 20.0], [0, 3, 4])
    _learn(model, "b", [0.0, 10.0, 20.0], [0, 3, 4])
    # domain a: sample 9 scores -9, -1, -11: below class 0's scores (p 1/4), class 3 and 4
    # have none (p 1); domain b has no calibration at all; the silent domain comes first
    window = Window(7, 0.0, 1.0, {"a": [np.array(9.0)], "b": [np.array(9.0)]})
    got = predict_window(model, window, ["t", "a", "b"])
    assert got["per_domain"]["a"] == {"label": "c3", "unknown": False, "p_known": 1.0}
    assert got["per_domain"]["b"] == {"label": "c3", "unknown": False, "p_known": 1.0}
    assert got["domains"] == ["a", "b"] and got["silent"] == ["t"]
    # a and b both score (-9, -1, -11), each at temperature 1 (no evidence): the summed
    # log-softmax is that of (-18, -2, -22), whose softmax is (e^-16, 1, e^-20) / its sum
    total = 1 + math.exp(-16) + math.exp(-20)
    want = {"c0": math.exp(-16) / total, "c3": 1 / total, "c4": math.exp(-20) / total}
    assert got["scores"] == pytest.approx(want, rel=1e-9, abs=0)
    assert model.domains["a"].origins == ["window 7 a sample 0"]
    # at a calibration score is typical; the tactile series is one sample: the mean of its two
    # readings (12)
    tactile = Window(8, 0.0, 1.0, {"t": [np.array([11.0]), np.array([13.0])]})
    got = predict_window(model, tactile, ["t"])
    # -2 to class 3: z 0, 6 of the 9 pooled at most 0: p 7/10
    assert got["per_domain"]["t"] == {"label": "c3", "unknown": False, "p_known": 0.7}
    assert model.domains["t"].origins == ["window 8 t sample 0"]
    total = 1 + math.exp(-10) + math.exp(-6)  # softmax of (-12, -2, -8)
    want = {"c0": math.exp(-10) / total, "c3": 1 / total, "c4": math.exp(-6) / total}
    assert got["scores"] == pytest.approx(want, rel=1e-9, abs=0)


def test_a_window_no_domain_could_score_has_no_label():
    """Every score of every sample -inf (domain b has learned no class): the fused posterior is
    uniform, so without the ``scored`` guard the first class would be the label."""
    model = _model(cal={"a": {0: [-1.0]}})
    _learn(model, "a", [0.0, 10.0], [0, 3])
    model.strategy.rows["b"] = {}  # b learned no class: its scores are all -inf
    got = predict_window(model, Window(9, 0.0, 1.0, {"b": [np.array(1.0)]}), ["a", "b"])
    assert got["label"] is None and got["unknown"] is True
    assert got["scores"] == {"c0": 0.5, "c3": 0.5}
