"""av-der: Avalanche's ``DER`` (Dark Experience Replay++: rows and their logits replayed).

The buffer (class-balanced, with the logits the network gave each row when it was stored)
holds ``per_class`` rows per class seen; ``alpha`` weighs the logit-matching loss and
``beta`` the replayed rows' cross-entropy (Avalanche's defaults 0.1 and 0.5).
"""

from __future__ import annotations

from typing import Any, ClassVar

from clfusion_strategies.common.avalanche import Learner, RehearsalStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import NON_NEGATIVE, POSITIVE_INT
from clfusion.core.strategy import Strategy


class AvDER(RehearsalStrategy):
    """``avalanche.training.DER``; ``per_class``, ``alpha`` and ``beta`` as above."""

    name = "av-der"
    description = "Avalanche DER++: replayed rows and their stored logits"
    own_constraints: ClassVar[dict[str, Any]] = {
        "per_class": POSITIVE_INT,
        "alpha": NON_NEGATIVE,
        "beta": NON_NEGATIVE,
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
        alpha: float = 0.1,
        beta: float = 0.5,
    ) -> None:
        self.alpha = alpha
        self.beta = beta
        super().__init__(layers, hidden, epochs, lr, minibatch, seed, outputs, per_class)

    def build(self, dim: int) -> Any:
        from avalanche.training import DER

        model, optimizer, criterion = self.network(dim)
        return DER(
            model=model,
            optimizer=optimizer,
            criterion=criterion,
            mem_size=self.per_class,
            alpha=self.alpha,
            beta=self.beta,
            **self.common(),
        )

    def resize(self, learner: Learner) -> None:
        template = learner.template
        template.mem_size = template.storage_policy.max_size = self.per_class * learner.seen

    def rows(self, learner: Learner) -> int:
        return len(learner.template.storage_policy.buffer)

    def extra_bytes(self, learner: Learner) -> int:
        """The buffer's rows with their float32 logits (``outputs`` each)."""
        return super().extra_bytes(learner) + self.rows(learner) * 4 * self.outputs


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvDER]
