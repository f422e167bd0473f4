"""joint: the upper bound, the paper's offline training of each modality's network on all data.

Not a continual learner. It keeps every training input (the modality's prepared input, not a
frozen feature: the runner hands inputs to a ``uses_inputs`` strategy) of every experience so
far, and whenever an experience of a domain ends it retrains that domain's network from the
start: a fresh copy of the domain's pre-trained extractor, fine-tuned end to end with a new
head (:mod:`clfusion_strategies.common.finetune`), on all the domain's rows seen so far. Each
domain is scored
by its own network; the runner's fused accuracy averages the normalised per-domain scores, as
for every other strategy. The kept inputs count in its memory, the price of the bound.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from clfusion_strategies.common.finetune import FineTuned
from clfusion_strategies.common.fusion_net import TRAINING_CONSTRAINTS

from clfusion.core.errors import DataError, UsageError
from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy, check_labels, class_scores, flatten_state, parse_state
from clfusion.experiment.extractor import Extractor


def _check_inputs(X: Any, shape: tuple[int, ...] | None) -> np.ndarray:
    """A float32 batch of prepared inputs, checked once at the edge."""
    arr = np.asarray(X, dtype=np.float32)
    if arr.ndim < 2 or arr.shape[0] == 0:
        raise DataError(f"inputs must be a non-empty batch (samples x ...), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DataError("inputs contain NaN or infinite values")
    if shape is not None and arr.shape[1:] != shape:
        raise DataError(f"inputs have shape {arr.shape[1:]}, this domain was learned with {shape}")
    return arr


class Joint(Strategy):
    """Per-domain fine-tuned extractor plus head, retrained on all rows so far.

    Parameters:
        hidden: width of the head's hidden layer.
        epochs: passes over the domain's rows at each retraining.
        lr: Adam learning rate (extractor and head).
        minibatch: rows per gradient step.
        seed: seed of the strategy's generator; ``None`` (default) lets ``clfusion bench`` use
            the stream seed (0 when used outside ``bench``).
    """

    name = "joint"
    relative_cost = 23  # CPU s of a 3-seed av-digits run, one thread (exfecam: <1)
    description = "upper bound: each modality's extractor fine-tuned, retrained on all data"
    uses_inputs = True
    parameter_constraints = TRAINING_CONSTRAINTS

    def __init__(
        self,
        hidden: int = 256,
        epochs: int = 15,
        lr: float = 1e-3,
        minibatch: int = 32,
        seed: int | None = None,
    ) -> None:
        import torch

        self.hidden = hidden
        self.epochs = epochs
        self.lr = lr
        self.minibatch = minibatch
        self.seed = seed
        self.gen_ = torch.Generator().manual_seed(0 if seed is None else int(seed))
        self.nets_: dict[str, FineTuned] = {}
        #: every training input so far, per domain in arrival order
        self.store_: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._stale: set[str] = set()
        self._extractors: dict[str, Extractor] = {}

    def set_extractors(self, extractors: dict[str, Any]) -> None:
        self._extractors = dict(extractors)

    # -- learning -------------------------------------------------------------------------
    def partial_fit(self, X: Any, y: Any, domain: str) -> Joint:
        old = self.store_.get(domain)
        X = _check_inputs(X, None if old is None else old[0].shape[1:])
        y = check_labels(y, X.shape[0])
        if old is not None:
            X, y = np.concatenate([old[0], X]), np.concatenate([old[1], y])
        self.store_[domain] = (X, y)
        self._stale.add(domain)
        return self

    def finalise(self) -> None:
        """Retrain every domain that has rows since its last retraining."""
        for dom in [d for d in self.store_ if d in self._stale]:
            self._retrain(dom)
        self._stale.clear()

    @property
    def finalised(self) -> bool:
        return not self._stale

    def _retrain(self, domain: str) -> None:
        if domain not in self._extractors:
            raise UsageError(
                f"joint fine-tunes the pre-trained extractor of domain {domain!r}: call "
                "set_extractors({domain: Extractor}) first (the runner does)"
            )
        X, y = self.store_[domain]
        net = FineTuned.from_extractor(
            self._extractors[domain],
            X.shape[1:],
            sorted(np.unique(y).tolist()),
            self.hidden,
            self.gen_,
        )
        net.fit(X, y, epochs=self.epochs, lr=self.lr, minibatch=self.minibatch, gen=self.gen_)
        self.nets_[domain] = net

    # -- prediction -----------------------------------------------------------------------
    @property
    def classes_(self) -> np.ndarray:
        seen = {c for net in self.nets_.values() for c in net.classes}
        return np.array(sorted(seen), dtype=np.int64)

    def decision_function(self, X: Any, domain: str) -> np.ndarray:
        self.check_finalised("predicting")
        if domain not in self.nets_:
            known = ", ".join(self.nets_) or "none"
            raise UsageError(f"domain {domain!r} has not been learned (learned: {known})")
        net = self.nets_[domain]
        X = _check_inputs(X, net.input_shape)
        return class_scores(net.logits(X), net.classes, self.classes_)

    # -- state ----------------------------------------------------------------------------
    def state_arrays(self) -> dict[str, np.ndarray]:
        domains = {}
        for dom, (X, y) in self.store_.items():
            net = self.nets_[dom].arrays("net") if dom in self.nets_ else {}
            domains[dom] = {"X": X, "y": y, **net}
        return flatten_state(domains, {"rng": self.gen_.get_state().numpy().copy()})

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        import torch

        domains, shared = parse_state(arrays)
        self.gen_.set_state(torch.as_tensor(shared["rng"]))
        for dom, fields in domains.items():
            self.store_[dom] = (fields["X"], fields["y"])
            if "net|classes" in fields:
                self.nets_[dom] = FineTuned.from_arrays(fields, "net")


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [Joint]
