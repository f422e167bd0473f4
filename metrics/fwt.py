"""Forward transfer (FWT, Lopez-Paz & Ranzato 2017), per domain, against chance.

For a domain's experiences ``0 .. T-1``: ``FWT = mean over j >= 1 of R[j-1, j] - b_j``.
``R[j-1, j]`` is the accuracy on experience ``j``'s test rows just before it is learned (the
evaluator scores them before the experience; ``before`` per stream position). The reference
``b_j`` is chance, ``100 / K`` with ``K`` the number of classes of the domain's stream: what
Lopez-Paz & Ranzato's randomly initialised model, with an output for every class, scores in
expectation. A learner that predicts only the classes it has learned scores 0 on a new
experience's classes, so on a class-incremental stream its FWT is exactly ``-100 / K``; only a
learner that can name classes before learning them (a fixed head over all classes, or
knowledge carried from another domain) can do better. Experience 0 of each domain has no
``R[-1, 0]`` (the learner has no model of the domain yet) and is not a term. ``null`` for a
domain of one experience; ``value`` is the mean over the domains where it is defined.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from clfusion.core.hookspecs import hookimpl
from clfusion.experiment import metrics
from clfusion.experiment.evaluation import Measured, Metric


def chance(measured: Measured, domain: str) -> float:
    """``b_j`` of every experience of ``domain``: 100 over the number of its stream's classes."""
    return 100.0 / len(measured.classes(domain))


def domain_fwt(measured: Measured, domain: str) -> float:
    """FWT of ``domain`` over its experiences learned so far."""
    before = measured.before[measured.indices(domain)]
    return metrics.forward_transfer(before, np.full(len(before), chance(measured, domain)))


class ForwardTransfer(Metric):
    name: ClassVar[str] = "fwt"
    description: ClassVar[str] = (
        "forward transfer (Lopez-Paz & Ranzato 2017) per domain, against chance (100/K)"
    )
    per_experience: ClassVar[bool] = True

    def after_experience(self, measured: Measured) -> float:
        """FWT so far of the latest experience's domain (NaN after its first)."""
        return domain_fwt(measured, measured.plan[measured.done - 1].domain)

    def result(self, measured: Measured) -> dict:
        per = {d: domain_fwt(measured, d) for d in measured.domains}
        return {
            "value": metrics.finite_mean(list(per.values())),
            "domains": per,
            "reference": {d: chance(measured, d) for d in measured.domains},
            "before": measured.before[: measured.done].tolist(),
        }


@hookimpl
def clfusion_metrics() -> list[type]:
    return [ForwardTransfer]
