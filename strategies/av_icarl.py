"""av-icarl: Avalanche's ``ICaRL`` (herded exemplars, distillation, nearest-mean prediction).

iCaRL trains naive's feature network and a linear head with distillation from the previous
network, keeps exemplars chosen by herding (``per_class`` rows per class seen: Avalanche's
``fixed_memory`` split of ``memory_size`` over the classes), and predicts with the
nearest-mean-of-exemplars classifier on the network's L2-normalised features.
"""

from __future__ import annotations

from typing import Any

from clfusion_strategies.common.avalanche import Learner, RehearsalStrategy, body

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class AvICaRL(RehearsalStrategy):
    """``avalanche.training.ICaRL``; ``per_class`` exemplars per class seen. Avalanche builds
    it from a feature extractor and a head apart, so it says how."""

    name = "av-icarl"
    description = "Avalanche iCaRL: herded exemplars, distillation, nearest-mean prediction"
    template = "ICaRL"
    buffer_keyword = "memory_size"
    plugin_name = "_ICaRLPlugin"

    def build(self, dim: int) -> Any:
        import torch
        from avalanche.training import ICaRL
        from torch import nn

        features = body(dim, self.hidden)
        head = nn.Linear(self.hidden, self.outputs)
        params = [*features.parameters(), *head.parameters()]
        return ICaRL(
            feature_extractor=features,
            classifier=head,
            optimizer=torch.optim.Adam(params, lr=self.lr),
            buffer_transform=None,
            fixed_memory=True,
            **self.keywords(),
            **self.common(),
        )

    def resize(self, learner: Learner) -> None:
        self.plugin(learner).memory_size = self.per_class * learner.seen

    def rows(self, learner: Learner) -> int:
        return int(sum(len(x) for x in self.plugin(learner).x_memory))


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvICaRL]
