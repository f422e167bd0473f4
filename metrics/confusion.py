"""Confusion matrix of every domain at the end of the stream.

Per domain, counts ``[true class][predicted class]`` over all its test rows after the last
experience (class indices as results.json's ``classes``), so row ``c`` sums to the number of
test rows of class ``c``. Over seeds the counts are summed (each row then sums to the seeds
times the class's test rows), which ``clfusion report`` draws as a heat map per domain.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from clfusion.core.hookspecs import hookimpl
from clfusion.experiment import metrics
from clfusion.experiment.evaluation import Measured, Metric


class ConfusionMatrix(Metric):
    name: ClassVar[str] = "confusion"
    description: ClassVar[str] = "confusion matrix per domain at the end of the stream (counts)"

    def result(self, measured: Measured) -> dict:
        return {
            d: metrics.confusion_matrix(y_true, y_pred, measured.n_classes).tolist()
            for d, (y_true, y_pred) in measured.final.items()
        }

    @classmethod
    def summary(cls, values: list[Any]) -> dict:
        """Counts summed over the seeds, per domain."""
        return {d: np.sum([v[d] for v in values], axis=0).tolist() for d in values[0]}


@hookimpl
def clfusion_metrics() -> list[type]:
    return [ConfusionMatrix]
