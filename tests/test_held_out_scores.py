"""``ExFeCAM.held_out_scores``: a learned row's own-class score is the one a learner of the
other half of its class (and every other class, pooled statistics included) gives it; the
other columns are the model's own. Checked against learners fitted here on those rows."""

from __future__ import annotations

import numpy as np
import pytest
from clfusion_strategies.exfecam import ExFeCAM

from clfusion.core.strategy import Strategy


def _rows(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centres = rng.normal(scale=3.0, size=(3, 6))
    y = np.repeat(np.arange(3), 10)
    return np.abs(centres[y] + rng.normal(size=(30, 6))), y


def _fit(params: dict, X: np.ndarray, y: np.ndarray) -> ExFeCAM:
    model = ExFeCAM(**params)
    model.partial_fit(X, y, "d")
    model.end_experience("d")
    return model


@pytest.mark.parametrize("params", [{}, {"space": "unit"}, {"space": "unit", "pool": 0.5}])
def test_own_scores_are_those_of_a_learner_without_the_rows_half(params):
    X, y = _rows()
    model = _fit(params, X, y)
    got = model.held_out_scores(X, y, "d")
    full = model.decision_function(X, "d")
    for c in range(3):
        mine = np.flatnonzero(y == c)
        for half in (mine[0::2], mine[1::2]):
            keep = np.setdiff1d(np.arange(len(y)), half)
            alone = _fit(params, X[keep], y[keep])
            want = alone.decision_function(X[half], "d")[:, c]
            np.testing.assert_allclose(got[half, c], want, rtol=1e-4, atol=1e-5)
    others = np.ones_like(full, dtype=bool)
    others[np.arange(len(y)), y] = False
    np.testing.assert_array_equal(got[others], full[others])
    own = np.arange(len(y)), y
    assert got[own].mean() < full[own].mean()  # held out, a row is farther from its class


def test_other_modes_and_the_default_strategy_score_in_sample():
    X, y = _rows(1)
    paper = _fit({"mode": "paper"}, X, y)
    np.testing.assert_array_equal(paper.held_out_scores(X, y, "d"), paper.decision_function(X, "d"))
    assert ExFeCAM.held_out_scores is not Strategy.held_out_scores
