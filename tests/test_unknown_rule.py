"""The unknown flag on a hand-made case: a row is unknown when its score is below the cut of
*every* class the domain knows (docs/model.md, "Unknown objects"), not only below the cut of
the class it is predicted as. Same rule for ``Model.classify`` and a ROS window.

The strategy's scores are the row itself (classes 0, 1, 2); the cuts are 0, -10 and -1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from clfusion.model.model import Model
from clfusion.ros.windows import Window, predict_window

CUTS = {0: 0.0, 1: -10.0, 2: -1.0}
INF = np.inf
#: (scores of classes 0, 1, 2), predicted class, unknown
CASES = [
    # predicted 0, below its cut 0; but -5 is above class 1's cut -10: known
    ([-1.0, -5.0, -20.0], 0, False),
    # below every cut (-1 < 0, -11 < -10, -2 < -1): unknown
    ([-1.0, -11.0, -2.0], 0, True),
    # predicted 0 above its cut: known
    ([1.0, -20.0, -20.0], 0, False),
    # predicted 2 (-2, below -1), 0 below 0, class 1 not scorable here (-inf): unknown
    ([-3.0, -INF, -2.0], 2, True),
    # predicted 2 below its cut, class 1 exactly at its cut (not below): known
    ([-20.0, -10.0, -2.0], 2, False),
]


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


def _model(cuts=CUTS) -> Model:
    return Model(ScoresAreFeatures(), ["a", "b", "c"], {"d": PassThrough()}, {"d": dict(cuts)})


def test_classify_flags_a_row_below_every_class_cut():
    rows = [np.array(r) for r, _, _ in CASES]
    names, best, unknown, scores = _model().classify("d", rows)
    assert names == ["abc"[p] for _, p, _ in CASES]
    np.testing.assert_array_equal(best, [r[p] for r, p, _ in CASES])
    assert unknown.tolist() == [u for _, _, u in CASES]


def test_a_class_without_a_cut_keeps_every_finite_row_known():
    _, _, unknown, _ = _model({0: 0.0, 1: -10.0}).classify("d", [np.array([-1.0, -11.0, -2.0])])
    assert unknown.tolist() == [False]


@pytest.mark.parametrize(("row", "predicted", "flag"), CASES)
def test_a_window_is_flagged_by_the_same_rule(row, predicted, flag):
    window = Window(index=0, start=0.0, samples={"d": [np.array(row)]})
    record = predict_window(_model(), window, ["d"])
    assert record["per_domain"]["d"] == {"label": "abc"[predicted], "unknown": flag}
    assert record["unknown"] is flag
