"""The unknown flag: ``Model._calibrate`` (the per-class cuts), ``Model.classify`` and the ROS
window predictor's flag, on a one-feature strategy whose scores are worked out by hand.

The strategy scores a row by ``-scale * |x - mean of the class's rows|``, so every cut below is
a quantile of a few hand-computed numbers (mutation testing, tools/mutation.py)."""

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


def _model(scale: float = 1.0, quantile: float = 0.75, cuts=None) -> Model:
    strategy = MeanStrategy(scale)
    names = ["c0", "c1", "c2", "c3", "c4"]
    parts = {"a": Part(), "b": Part(), "t": Part("tactile")}
    return Model(strategy, names, parts, cuts or {}, unknown_quantile=quantile)


def _learn(model, domain, xs, ys):
    model.strategy.partial_fit(np.array(xs, dtype=float)[:, None], np.array(ys), domain)
    model.strategy.end_experience(domain)


# class 0: four rows, alternate rows are the two folds; classes 1 and 4: one row each (no
# out-of-sample score: cut -inf; 1 sorts inside the fitted classes [0, 3], 4 past them);
# class 3: two rows. The rows of the classes interleave: folds alternate within a class.
Y = np.array([0, 1, 0, 3, 0, 3, 4, 0])
X = np.array([0.0, 10.0, 1.0, 20.0, 2.0, 24.0, 30.0, 5.0])[:, None]


@pytest.mark.parametrize("scale", [1.0, 2.0])
def test_cuts_are_the_quantile_of_out_of_sample_scores(scale):
    # class 0, rows 0, 1, 2, 5: fold {1, 5} is scored by the mean of {0, 2} (1): 0, -4; fold
    # {0, 2} by the mean of {1, 5} (3): -3, -1. Quantile 0.25 of [-4, -3, -1, 0]: -3.25.
    # class 3, rows 20, 24: each scored by the other: -4, -4.
    cuts = _model(scale, 0.75)._calibrate("a", X, Y)
    assert cuts == {0: -3.25 * scale, 1: -math.inf, 3: -4.0 * scale, 4: -math.inf}
    assert all(type(k) is int and type(v) is float for k, v in cuts.items())
    # quantile 1: every training row inside its cut, the cut is the lowest score
    assert _model(scale, 1.0)._calibrate("a", X, Y)[0] == -4.0 * scale
    assert _model(scale, 0.5)._calibrate("a", X, Y)[0] == -2.0 * scale


def test_no_class_with_two_rows_gives_no_cut():
    cuts = _model()._calibrate("a", np.array([[1.0], [2.0]]), np.array([0, 3]))
    assert cuts == {0: -math.inf, 3: -math.inf}


def test_calibration_fits_fresh_learners_and_leaves_the_model_alone():
    model = _model()
    _learn(model, "a", [100.0], [2])
    model._calibrate("a", X, Y)
    assert model.strategy.rows == {"a": {2: [100.0]}} and model.strategy.pending == {}


def test_classify_flags_a_row_below_every_cut_and_keeps_one_at_a_cut():
    model = _model(cuts={"a": {0: -1.0, 3: -2.0}})
    _learn(model, "a", [0.0, 10.0], [0, 3])
    names, best, unknown, scores = model.classify("a", [0.5, 5.0, 8.0, 9.0, 4.0])
    # scores to class 0 (mean 0) and 3 (mean 10): 0.5 -> -0.5, -9.5; 5 -> -5, -5;
    # 8 -> -8, -2 (exactly at class 3's cut: inside); 9 -> -9, -1; 4 -> -4, -6 (below both)
    np.testing.assert_array_equal(
        scores, [[-0.5, -9.5], [-5.0, -5.0], [-8.0, -2.0], [-9.0, -1.0], [-4.0, -6.0]]
    )
    assert names == ["c0", "c0", "c3", "c3", "c0"]
    np.testing.assert_array_equal(best, [-0.5, -5.0, -2.0, -1.0, -4.0])
    np.testing.assert_array_equal(unknown, [False, True, False, False, True])


def test_a_class_without_a_cut_accepts_every_finite_score_and_infinite_scores_never_do():
    model = _model(cuts={"a": {0: -1.0}})
    _learn(model, "a", [0.0, 10.0], [0, 3])
    _learn(model, "b", [0.0], [0])
    assert model.classify("a", [50.0])[2].tolist() == [False]  # class 3 has no cut: -inf
    # domain b knows class 0 only: class 3 scores -inf, which no cut (-inf either) accepts;
    # b has no cuts at all, so any finite score to class 0 is known
    _, _, unknown, scores = model.classify("b", [7.0])
    assert scores[0, 1] == -math.inf and unknown.tolist() == [False]
    model.cuts["b"] = {0: -1.0, 3: -math.inf}
    assert model.classify("b", [7.0])[2].tolist() == [True]


def test_a_window_is_unknown_only_when_every_domain_with_samples_is():
    model = _model(cuts={"a": {0: -1.0, 3: -1.0}, "b": {0: -1.0}})
    _learn(model, "a", [0.0, 10.0], [0, 3])
    _learn(model, "b", [0.0], [0])
    # domain a: samples 4 and 6, mean scores (-5, -5): below both cuts; domain b: sample
    # 0.5, score -0.5 to class 0 (inside), -inf to class 3
    window = Window(3, 0.0, 1.0, {"a": [np.array(4.0), np.array(6.0)], "b": [np.array(0.5)]})
    window.closed_by = "duration"
    got = predict_window(model, window, ["a", "b", "c"])
    assert got["per_domain"] == {
        "a": {"label": "c0", "unknown": True},
        "b": {"label": "c0", "unknown": False},
    }
    assert got["unknown"] is False
    # fused (clfusion.experiment.fusion): each sample's scores min-max scaled to [0, 1], a
    # domain's samples averaged, then the domains: a's samples (-4, -6) -> (1, 0) and (-6, -4)
    # -> (0, 1), mean (0.5, 0.5); b's one finite score is its best (1) and -inf scales to 0:
    # (1, 0); over the two domains (0.75, 0.25)
    assert got["scores"] == {"c0": 0.75, "c3": 0.25}
    assert got["label"] == "c0" and got["window"] == 3 and got["closed_by"] == "duration"
    assert got["domains"] == ["a", "b"] and got["silent"] == ["c"]
    assert got["samples"] == {"a": 2, "b": 1, "c": 0}
    only_a = predict_window(model, Window(4, 0.0, 1.0, {"a": [np.array(4.0)]}), ["a", "b"])
    assert only_a["unknown"] is True and only_a["silent"] == ["b"]
    assert only_a["scores"] == {"c0": 1.0, "c3": 0.0}  # (-4, -6) scaled
    with pytest.raises(ValueError) as info:
        predict_window(model, Window(5, 0.0, 1.0, {"a": []}), ["a"])
    assert str(info.value) == "window has no samples"


def test_window_flag_cuts_origins_and_a_tactile_series():
    model = _model(cuts={"a": {0: -1.0}, "t": {0: -2.0, 3: -2.0, 4: -2.0}})
    _learn(model, "a", [0.0, 10.0, 20.0], [0, 3, 4])
    _learn(model, "t", [0.0, 10.0, 20.0], [0, 3, 4])
    _learn(model, "b", [0.0, 10.0, 20.0], [0, 3, 4])
    # domain a: sample 9 scores -9, -1, -11: below class 0's cut, class 3 and 4 have none
    # (-inf: inside); domain b has no cuts at all; the silent domain comes first
    window = Window(7, 0.0, 1.0, {"a": [np.array(9.0)], "b": [np.array(9.0)]})
    got = predict_window(model, window, ["t", "a", "b"])
    assert got["per_domain"]["a"] == {"label": "c3", "unknown": False}
    assert got["per_domain"]["b"] == {"label": "c3", "unknown": False}
    assert got["domains"] == ["a", "b"] and got["silent"] == ["t"]
    # a and b both score (-9, -1, -11): scaled over their span of 10, (0.2, 1, 0)
    assert got["scores"] == {"c0": 0.2, "c3": 1.0, "c4": 0.0}
    assert model.domains["a"].origins == ["window 7 a sample 0"]
    # at a cut is inside; the tactile series is one sample: the mean of its two readings (12)
    tactile = Window(8, 0.0, 1.0, {"t": [np.array([11.0]), np.array([13.0])]})
    got = predict_window(model, tactile, ["t"])
    assert got["per_domain"]["t"] == {"label": "c3", "unknown": False}  # -2 at cut -2
    assert model.domains["t"].origins == ["window 8 t sample 0"]
    assert got["scores"] == pytest.approx({"c0": 0.0, "c3": 1.0, "c4": 0.4})  # (-12, -2, -8)


def test_a_window_no_domain_could_score_has_no_label():
    """Every score of every sample -inf (domain b has learned no class): the fused scores are
    all 0 after scaling, so without the ``scored`` guard the first class would be the label."""
    model = _model(cuts={"a": {0: -1.0}})
    _learn(model, "a", [0.0, 10.0], [0, 3])
    model.strategy.rows["b"] = {}  # b learned no class: its scores are all -inf
    got = predict_window(model, Window(9, 0.0, 1.0, {"b": [np.array(1.0)]}), ["a", "b"])
    assert got["label"] is None and got["unknown"] is True
    assert got["scores"] == {"c0": 0.0, "c3": 0.0}
