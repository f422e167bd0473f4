"""av-agem: Avalanche's ``AGEM`` (Averaged GEM: gradients projected against a memory's).

A-GEM keeps rows of every experience and, at each step, projects the gradient so that the loss
on a sample of them does not rise. It stores ``per_class`` rows per class of each experience
(Avalanche's ``patterns_per_exp``, set per experience from its class count); ``sample_size``
rows of the memory form the reference gradient.
"""

from __future__ import annotations

from typing import Any, ClassVar

from clfusion_strategies.common.avalanche import Learner, RehearsalStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import POSITIVE_INT
from clfusion.core.strategy import Strategy


class AvAGEM(RehearsalStrategy):
    """``avalanche.training.AGEM``; ``per_class`` and ``sample_size`` as above."""

    name = "av-agem"
    description = "Avalanche A-GEM: gradient projection against a memory of per_class rows"
    plugin_name = "AGEMPlugin"
    own_constraints: ClassVar[dict[str, Any]] = {
        "per_class": POSITIVE_INT,
        "sample_size": POSITIVE_INT,
    }

    def __init__(
        self,
        layers: int = 1,
        hidden: int = 256,
        epochs: int = 10,
        lr: float = 1e-3,
        minibatch: int = 32,
        seed: int | None = None,
        outputs: int = 100,
        per_class: int = 20,
        sample_size: int = 64,
    ) -> None:
        self.sample_size = sample_size
        super().__init__(layers, hidden, epochs, lr, minibatch, seed, outputs, per_class)

    def build(self, dim: int) -> Any:
        from avalanche.training import AGEM

        model, optimizer, criterion = self.network(dim)
        return AGEM(
            model=model,
            optimizer=optimizer,
            criterion=criterion,
            patterns_per_exp=self.per_class,
            sample_size=self.sample_size,
            **self.common(),
        )

    def resize(self, learner: Learner) -> None:
        self._plugin(learner).patterns_per_experience = self.per_class * len(learner.history[-1])

    def rows(self, learner: Learner) -> int:
        return int(sum(len(b) for b in self._plugin(learner).buffers))


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvAGEM]
