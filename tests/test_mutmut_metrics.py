"""``clfusion.experiment.metrics``: the cases mutation testing found unpinned
(tools/mutation.py)."""

from __future__ import annotations

import math
import warnings

import numpy as np

from clfusion.experiment import metrics

INF = np.inf


def test_normalise_scores_of_equal_finite_scores_divides_by_nothing():
    # a row with one known class, and one whose known classes tie: hi == lo, so the span must
    # not be hi - lo = 0 (a 0/0 warns, and numpy warnings are errors in a strict run)
    scores = np.array([[-INF, 3.0, -INF], [2.0, 2.0, -INF]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = metrics.normalise_scores(scores)
    np.testing.assert_array_equal(got, [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])


def test_mean_std_reads_a_resumed_seeds_null_as_nan():
    # a checkpoint stores NaN as JSON null (results.strict), so a resumed run's finished seeds
    # can hand None here: it is a missing value, not a TypeError
    got = metrics.mean_std([1.0, None])
    assert math.isnan(got["mean"]) and math.isnan(got["std"])
    single = metrics.mean_std([None])
    assert math.isnan(single["mean"]) and single["std"] == 0.0
