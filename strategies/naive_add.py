"""naive-add: fine-tuning a 3-layer network on summed projected modality features (no CL).

As naive-concat (fused observations of all modalities, paired by the runner), but fusion is
the weighted sum of per-domain linear projections to a common size (weights ``1 / n``, ``n``
modalities), see :mod:`clfusion_strategies.common.fusion_net`. Trained on each new experience only,
from the
current weights; forgetting is expected.
"""

from __future__ import annotations

from clfusion_strategies.common.fusion_net import FusionNetStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class NaiveAdd(FusionNetStrategy):
    """Fine-tuned fused-feature network; ``common`` is the projection size."""

    name = "naive-add"
    relative_cost = 11  # CPU s of a 3-seed av-digits run, one thread (exfecam: <1)
    description = "no CL: 3-layer net on summed projected features, fine-tuned per experience"
    fusion = "add"
    fuses_domains = True

    def __init__(
        self,
        layers: int = 1,
        hidden: int = 256,
        epochs: int = 100,
        lr: float = 1e-3,
        minibatch: int = 32,
        seed: int | None = None,
        common: int = 256,
    ) -> None:
        self.common = common
        super().__init__(layers, hidden, epochs, lr, minibatch, seed)

    def learn(self, blocks):
        if self.net_ is None:
            self.net_ = self.new_net()
        self.train_net(self.net_, blocks)


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [NaiveAdd]
