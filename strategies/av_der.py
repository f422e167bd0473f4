"""av-der: Avalanche's ``DER`` (Dark Experience Replay++: rows and their logits replayed).

The buffer (class-balanced, with the logits the network gave each row when it was stored)
holds ``per_class`` rows per class seen; ``alpha`` weighs the logit-matching loss and
``beta`` the replayed rows' cross-entropy (Avalanche's defaults 0.1 and 0.5).
"""

from __future__ import annotations

from clfusion_strategies.common.avalanche import Learner, Param, RehearsalStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import NON_NEGATIVE
from clfusion.core.strategy import Strategy


class AvDER(RehearsalStrategy):
    """``avalanche.training.DER``; ``per_class``, ``alpha`` and ``beta`` as above. DER keeps
    its buffer on the template itself (no plugin named)."""

    name = "av-der"
    description = "Avalanche DER++: replayed rows and their stored logits"
    template = "DER"
    params = {"alpha": Param(0.1, NON_NEGATIVE), "beta": Param(0.5, NON_NEGATIVE)}

    def extra_bytes(self, learner: Learner) -> int:
        """The buffer's rows with their float32 logits (``outputs`` each)."""
        return super().extra_bytes(learner) + self.rows(learner) * 4 * self.outputs


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvDER]
