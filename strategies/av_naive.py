"""av-naive: Avalanche's ``Naive`` (fine-tuning, no continual-learning protection).

The lower bound of the Avalanche baselines: naive's network on one domain's frozen features,
fine-tuned on each new experience by Avalanche's training loop, nothing kept from earlier ones
(:mod:`clfusion_strategies.common.avalanche` says what every ``av-*`` strategy shares).
"""

from __future__ import annotations

from clfusion_strategies.common.avalanche import AvalancheStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class AvNaive(AvalancheStrategy):
    """``avalanche.training.Naive``; parameters as :class:`AvalancheStrategy`'s."""

    name = "av-naive"
    description = "Avalanche Naive: fine-tuning per experience, no CL (rehearsal-free)"
    template = "Naive"


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvNaive]
