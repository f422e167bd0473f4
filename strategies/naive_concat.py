"""naive-concat: fine-tuning a 3-layer network on concatenated modality features (no CL).

The paper's lower bound for concatenation fusion: the feature maps of both modalities are
concatenated for each observation of a class (the runner pairs the modalities' rows, by shared
group or else by class, :mod:`clfusion.experiment.pairing`) and the network of
:mod:`clfusion_strategies.common.fusion_net`
over ``[x_1 | x_2 | ...]`` is trained on each new experience only, starting from its current
weights, with nothing to protect what it learned before. The expected outcome is catastrophic
forgetting: high accuracy on the classes just learned, the older ones overwritten.
"""

from __future__ import annotations

from clfusion_strategies.common.fusion_net import FusionNetStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class NaiveConcat(FusionNetStrategy):
    """Fine-tuned fused-feature network; parameters as :class:`FusionNetStrategy`'s."""

    name = "naive-concat"
    relative_cost = 9  # CPU s of a 3-seed av-digits run, one thread (exfecam: <1)
    description = "no CL: 3-layer net on concatenated features, fine-tuned per experience"
    fusion = "concat"
    fuses_domains = True

    def learn(self, blocks):
        if self.net_ is None:
            self.net_ = self.new_net()
        self.train_net(self.net_, blocks)


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [NaiveConcat]
