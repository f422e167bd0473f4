"""Backward transfer (BWT, Lopez-Paz & Ranzato 2017), per domain over its own accuracy matrix.

For a domain whose experiences are ``0 .. T-1`` (its rows and columns of the stream's
accuracy matrix ``R``): ``BWT = mean over j < T-1 of R[T-1, j] - R[j, j]``, the accuracy on
each earlier experience after the domain's last one minus right after it was learned; negative
is forgetting. Each experience counts alike, whatever its number of test rows. Later domains
are outside a domain's matrix (the stream-wide drop is ``forgetting``). Undefined (``null``)
for a domain of one experience; ``value`` is the mean over the domains where it is defined.
"""

from __future__ import annotations

from typing import ClassVar

from clfusion.core.hookspecs import hookimpl
from clfusion.experiment import metrics
from clfusion.experiment.evaluation import Measured, Metric


class BackwardTransfer(Metric):
    name: ClassVar[str] = "bwt"
    description: ClassVar[str] = (
        "backward transfer (Lopez-Paz & Ranzato 2017) per domain, on its own accuracy matrix"
    )
    per_experience: ClassVar[bool] = True

    def after_experience(self, measured: Measured) -> float:
        """BWT so far of the latest experience's domain (NaN after its first)."""
        domain = measured.plan[measured.done - 1].domain
        return metrics.backward_transfer(measured.domain_matrix(domain))

    def result(self, measured: Measured) -> dict:
        per = {d: metrics.backward_transfer(measured.domain_matrix(d)) for d in measured.domains}
        return {"value": metrics.finite_mean(list(per.values())), "domains": per}


@hookimpl
def clfusion_metrics() -> list[type]:
    return [BackwardTransfer]
