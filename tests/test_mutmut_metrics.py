"""``clfusion.experiment.metrics``: the cases mutation testing found unpinned
(tools/mutation.py)."""

from __future__ import annotations

import math

import numpy as np

from clfusion.experiment import metrics

INF = np.inf


def test_mean_std_reads_a_resumed_seeds_null_as_nan():
    # a checkpoint stores NaN as JSON null (results.strict), so a resumed run's finished seeds
    # can hand None here: it is a missing value, not a TypeError
    got = metrics.mean_std([1.0, None])
    assert math.isnan(got["mean"]) and math.isnan(got["std"])
    single = metrics.mean_std([None])
    assert math.isnan(single["mean"]) and single["std"] == 0.0
