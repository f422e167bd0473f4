"""Per-class accuracy of every domain at the end of the stream.

Per domain, one value per class index (results.json's ``classes`` names them): the accuracy
(percent) on that class's test rows after the last experience, ``null`` for a class the
domain has no test rows of (a pre-training class, a class the domain lacks). Over seeds, each
class's ``{"mean", "std"}``.
"""

from __future__ import annotations

from typing import ClassVar

from clfusion.core.hookspecs import hookimpl
from clfusion.experiment import metrics
from clfusion.experiment.evaluation import Measured, Metric


class PerClassAccuracy(Metric):
    name: ClassVar[str] = "per_class"
    description: ClassVar[str] = "accuracy per class and domain at the end of the stream"

    def result(self, measured: Measured) -> dict:
        return {
            d: metrics.per_class_accuracy(y_true, y_pred, measured.n_classes).tolist()
            for d, (y_true, y_pred) in measured.final.items()
        }


@hookimpl
def clfusion_metrics() -> list[type]:
    return [PerClassAccuracy]
