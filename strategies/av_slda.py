"""av-slda: Avalanche's ``StreamingLDA`` (Deep Streaming LDA, Hayes and Kanan 2020).

Streaming LDA on the frozen features themselves (its feature network is the identity): one
running mean per class and one shared covariance, updated one row at a time, predicting with
the LDA rule through the shrunk (``shrinkage``) pseudo-inverse of the shared covariance. No
network is trained and no row kept (rehearsal-free).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from clfusion_strategies.common.avalanche import Learner, Param, StatisticsStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import POSITIVE
from clfusion.core.strategy import Strategy

#: the template's learned tensors (muK and cK per class, the shared Sigma) and its count
STATE = ("muK", "cK", "Sigma")


class AvSLDA(StatisticsStrategy):
    """``avalanche.training.StreamingLDA``; ``shrinkage`` is its ``shrinkage_param``."""

    name = "av-slda"
    description = "Avalanche Streaming LDA on the frozen features (rehearsal-free)"
    template = "StreamingLDA"
    params = {"shrinkage": Param(1e-4, POSITIVE, keyword="shrinkage_param")}

    def build(self, dim: int) -> Any:
        """Avalanche builds it without an optimizer, over the identity, one row at a time."""
        from avalanche.training import StreamingLDA
        from torch import nn

        common = {**self.common(), "train_mb_size": 1}  # its fit takes one row at a time
        return StreamingLDA(
            slda_model=nn.Identity(),
            criterion=nn.CrossEntropyLoss(),
            input_size=dim,
            num_classes=self.outputs,
            **self.keywords(),
            **common,
        )

    def scores(self, learner: Learner, X: Any) -> Any:
        return learner.template.predict(X.to(learner.template.device))

    def extra_state(self, learner: Learner) -> dict[str, np.ndarray]:
        template = learner.template
        arrays = {f"slda.{k}": getattr(template, k).cpu().numpy() for k in STATE}
        arrays["slda.num_updates"] = np.array([template.num_updates], dtype=np.int64)
        return arrays

    def load_extra_state(self, learner: Learner, fields: dict[str, np.ndarray]) -> None:
        import torch

        for key in STATE:
            setattr(learner.template, key, torch.from_numpy(np.array(fields[f"slda.{key}"])))
        learner.template.num_updates = int(fields["slda.num_updates"][0])
        learner.template.prev_num_updates = -1  # the pseudo-inverse is recomputed

    def extra_bytes(self, learner: Learner) -> int:
        """The class means, counts, shared covariance and its cached pseudo-inverse."""
        template = learner.template
        return int(sum(getattr(template, k).nbytes for k in (*STATE, "Lambda")))


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvSLDA]
