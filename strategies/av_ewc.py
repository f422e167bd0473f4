"""av-ewc: Avalanche's ``EWC`` (Elastic Weight Consolidation, rehearsal-free).

EWC adds ``ewc_lambda`` times a Fisher-weighted distance to the weights learned on earlier
experiences to the loss (Avalanche's ``separate`` mode: one penalty per past experience). It
keeps no rows, only the importances and a copy of the weights.
"""

from __future__ import annotations

from typing import Any, ClassVar

from clfusion_strategies.common.avalanche import AvalancheStrategy, Learner, tensor_bytes

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import NON_NEGATIVE
from clfusion.core.strategy import Strategy


class AvEWC(AvalancheStrategy):
    """``avalanche.training.EWC``; ``ewc_lambda`` is the regularisation strength."""

    name = "av-ewc"
    description = "Avalanche EWC: Fisher-weighted penalty on earlier weights (rehearsal-free)"
    own_constraints: ClassVar[dict[str, Any]] = {"ewc_lambda": NON_NEGATIVE}

    def __init__(
        self,
        layers: int = 1,
        hidden: int = 256,
        epochs: int = 10,
        lr: float = 1e-3,
        minibatch: int = 32,
        seed: int | None = None,
        outputs: int = 100,
        ewc_lambda: float = 100.0,
    ) -> None:
        self.ewc_lambda = ewc_lambda
        super().__init__(layers, hidden, epochs, lr, minibatch, seed, outputs)

    def build(self, dim: int) -> Any:
        from avalanche.training import EWC

        model, optimizer, criterion = self.network(dim)
        return EWC(
            model=model,
            optimizer=optimizer,
            criterion=criterion,
            ewc_lambda=self.ewc_lambda,
            **self.common(),
        )

    def extra_bytes(self, learner: Learner) -> int:
        """The importances and saved weights of every past experience."""
        from avalanche.training.plugins import EWCPlugin

        plugin = next(p for p in learner.template.plugins if isinstance(p, EWCPlugin))
        return tensor_bytes([plugin.importances, plugin.saved_params])


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvEWC]
