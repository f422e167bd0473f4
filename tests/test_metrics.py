"""``clfusion.experiment.metrics`` on hand-computed values (the stream-level values:
test_golden.py)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from clfusion.experiment import metrics

NAN = np.nan
INF = np.inf


def test_accuracy_in_percent_and_nan_without_samples():
    assert metrics.accuracy(np.array([0, 1, 2, 2]), np.array([0, 1, 1, 2])) == 75.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "mean of empty slice" on the way
        assert math.isnan(metrics.accuracy(np.array([], int), np.array([], int)))


def test_forgetting_is_the_drop_from_the_best_earlier_row_to_the_last():
    R = np.array(
        [
            [80.0, NAN, NAN, NAN],
            [90.0, 70.0, NAN, NAN],
            [60.0, 75.0, 50.0, NAN],
            [40.0, 70.0, 55.0, 99.0],
        ]
    )
    # experience 0: best of 80, 90, 60 is 90 -> 90 - 40; experience 1: best of 70, 75 -> 75 - 70;
    # experience 2: only row 2 -> 50 - 55 (a gain is negative forgetting); the last: none
    np.testing.assert_array_equal(metrics.forgetting(R), [50.0, 5.0, -5.0])
    assert metrics.forgetting(np.array([[70.0]])).size == 0


def test_mean_and_sample_std_over_seeds():
    # mean 7/3; squared deviations 16/9, 1/9, 25/9 sum to 42/9; ddof=1: / 2 -> std sqrt(7/3)
    got = metrics.mean_std([1.0, 2.0, 4.0])
    assert got["mean"] == pytest.approx(7 / 3, abs=1e-12)
    assert got["std"] == pytest.approx(math.sqrt(7 / 3), abs=1e-12)
    assert metrics.mean_std([1, 3]) == {"mean": 2.0, "std": pytest.approx(math.sqrt(2), abs=1e-12)}
    assert metrics.mean_std([5.5]) == {"mean": 5.5, "std": 0.0}


def test_reference_levels_of_the_end_to_end_tests():
    """The chance and pure-forgetting A_T the end-to-end tests compare with (tests/realdata)."""
    from realdata import levels

    plan = [
        {"domain": "a", "classes": [0, 1]},
        {"domain": "a", "classes": [2, 3]},
        {"domain": "b", "classes": [0, 1, 2, 3, 4]},
        {"domain": "b", "classes": [5, 6, 7, 8, 9]},
    ]
    got = levels({"domains": ["a", "b"], "per_seed": [{"plan": plan}]})
    # a: chance (100/2 + 100/4) / 2, forgetting (100 + 100 * 2/4) / 2; b: (20 + 10) / 2, 75
    assert got == {
        "a": {"chance": 37.5, "forgetting": 75.0},
        "b": {"chance": 15.0, "forgetting": 75.0},
        "A_D": {"chance": 26.25, "forgetting": 75.0},
    }
