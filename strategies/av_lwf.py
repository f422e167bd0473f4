"""av-lwf: Avalanche's ``LwF`` (Learning without Forgetting, rehearsal-free).

LwF distils the previous network's outputs on the new experience's rows into the network it
trains: ``alpha`` weighs the distillation loss, ``temperature`` softens both distributions. It
keeps no rows, only the previous network.
"""

from __future__ import annotations

from typing import Any, ClassVar

from clfusion_strategies.common.avalanche import AvalancheStrategy, Learner, tensor_bytes

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import NON_NEGATIVE, POSITIVE
from clfusion.core.strategy import Strategy


class AvLwF(AvalancheStrategy):
    """``avalanche.training.LwF``; ``alpha`` and ``temperature`` as above."""

    name = "av-lwf"
    description = "Avalanche LwF: distillation from the previous network (rehearsal-free)"
    own_constraints: ClassVar[dict[str, Any]] = {"alpha": NON_NEGATIVE, "temperature": POSITIVE}

    def __init__(
        self,
        layers: int = 1,
        hidden: int = 256,
        epochs: int = 10,
        lr: float = 1e-3,
        minibatch: int = 32,
        seed: int | None = None,
        outputs: int = 100,
        alpha: float = 1.0,
        temperature: float = 2.0,
    ) -> None:
        self.alpha = alpha
        self.temperature = temperature
        super().__init__(layers, hidden, epochs, lr, minibatch, seed, outputs)

    def build(self, dim: int) -> Any:
        from avalanche.training import LwF

        model, optimizer, criterion = self.network(dim)
        return LwF(
            model=model,
            optimizer=optimizer,
            criterion=criterion,
            alpha=self.alpha,
            temperature=self.temperature,
            **self.common(),
        )

    def extra_bytes(self, learner: Learner) -> int:
        """The previous network LwF distils from."""
        from avalanche.training.plugins import LwFPlugin

        plugin = next(p for p in learner.template.plugins if isinstance(p, LwFPlugin))
        return tensor_bytes(plugin.lwf.prev_model)


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvLwF]
