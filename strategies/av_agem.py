"""av-agem: Avalanche's ``AGEM`` (Averaged GEM: gradients projected against a memory's).

A-GEM keeps rows of every experience and, at each step, projects the gradient so that the loss
on a sample of them does not rise. It stores ``per_class`` rows per class of each experience
(Avalanche's ``patterns_per_exp``, set per experience from its class count); ``sample_size``
rows of the memory form the reference gradient.
"""

from __future__ import annotations

from clfusion_strategies.common.avalanche import Learner, Param, RehearsalStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import POSITIVE_INT
from clfusion.core.strategy import Strategy


class AvAGEM(RehearsalStrategy):
    """``avalanche.training.AGEM``; ``per_class`` and ``sample_size`` as above."""

    name = "av-agem"
    description = "Avalanche A-GEM: gradient projection against a memory of per_class rows"
    template = "AGEM"
    buffer_keyword = "patterns_per_exp"
    params = {"sample_size": Param(64, POSITIVE_INT)}
    plugin_name = "AGEMPlugin"

    def resize(self, learner: Learner) -> None:
        self.plugin(learner).patterns_per_experience = self.per_class * len(learner.history[-1])

    def rows(self, learner: Learner) -> int:
        return int(sum(len(b) for b in self.plugin(learner).buffers))


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvAGEM]
