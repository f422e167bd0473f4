"""joint-frozen: retraining the slot-wise network on the frozen features of everything so far.

The replay bound over frozen features, kept beside ``joint`` (the paper's offline training,
which fine-tunes the extractors) to separate what fine-tuning adds from what replay adds.
Not a continual learner: it keeps every training feature of every experience (all domains)
and, at the end of each experience, trains a freshly initialised network of
:mod:`clfusion_strategies.common.fusion_net` (concatenation fusion, as naive-concat) on all of
them. What it
stores is counted in its memory, since that is the price of the bound.
"""

from __future__ import annotations

import numpy as np
from clfusion_strategies.common.fusion_net import FusionNetStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class JointFrozen(FusionNetStrategy):
    """Offline retraining on all data so far; parameters as :class:`FusionNetStrategy`'s."""

    name = "joint-frozen"
    relative_cost = 31  # CPU s of a 3-seed av-digits run, one thread (exfecam: <1)
    description = "replay bound: 3-layer net on frozen features, retrained on all rows so far"
    fusion = "concat"

    def _reset_state(self) -> None:
        super()._reset_state()
        #: every training row so far, per domain in arrival order
        self.store_: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def learn(self, blocks):
        for parts, y in blocks:
            ((dom, X),) = parts.items()  # one-modality rows: a block has its domain's slot
            if dom in self.store_:
                old_X, old_y = self.store_[dom]
                X, y = np.concatenate([old_X, X]), np.concatenate([old_y, y])
            self.store_[dom] = (X, y)
        self.net_ = self.new_net()
        self.train_net(self.net_, [({dom: X}, y) for dom, (X, y) in self.store_.items()])

    def rehearsal_rows(self) -> int:
        """Every training row it keeps: the whole stream so far is its rehearsal buffer."""
        return int(sum(len(y) for _, y in self.store_.values()))

    def domain_state(self) -> dict[str, dict[str, np.ndarray]]:
        domains = {dom: {"X": X, "y": y} for dom, (X, y) in self.store_.items()}
        for dom, fields in super().domain_state().items():
            domains.setdefault(dom, {}).update(fields)
        return domains

    def load_domain_state(self, domains: dict[str, dict[str, np.ndarray]]) -> None:
        super().load_domain_state(domains)
        self.store_ = {dom: (f["X"], f["y"]) for dom, f in domains.items() if "X" in f}


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [JointFrozen]
