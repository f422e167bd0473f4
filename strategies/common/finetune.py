"""A modality's pre-trained extractor fine-tuned end to end under a new head (the joint bound).

The paper's joint baseline is offline training of each modality's network on the entire data.
Here that network is a *copy* of the domain's pre-trained extractor blocks (the same start the
frozen-feature strategies get, so the bound measures what training on the stream's data adds)
with a head ``Linear(feature, hidden) - ReLU - Linear(hidden, n_classes)`` over the last block's
output, flattened and pooled exactly as the frozen features are
(:mod:`clfusion.experiment.extractor`).

Every random draw comes from a ``torch.Generator`` the caller owns (initialisation, shuffling)
or from a seed drawn from it (dropout, which only reads torch's global generator, is run inside
``torch.random.fork_rng`` so the global state is left as it was); training runs on one thread.
On CPU the result is then the same for the same generator state. Weights are saved as named
arrays; loading rebuilds the blocks' architecture from the registered modality plugin, so no
code or pickle is read from the file.
"""

from __future__ import annotations

import copy
from typing import Any
from urllib.parse import quote, unquote

import numpy as np
from clfusion_strategies.common.fusion_net import _back_to_cpu, _linear, _one_thread

from clfusion.core import registry
from clfusion.core.device import current_device
from clfusion.core.errors import DataError
from clfusion.core.modality import dry_run
from clfusion.experiment.extractor import Extractor, _pool_to_budget


class FineTuned:
    """Blocks (``None``: an identity extractor, the head sees the flattened input) and head.

    ``classes`` are the class indices of the head's output rows, in order.
    """

    def __init__(
        self,
        modality: str,
        blocks: Any,
        input_shape: tuple[int, ...],
        classes: list[int],
        hidden: int,
        gen: Any,
    ) -> None:
        from torch import nn

        self.modality = modality
        self.blocks = blocks
        self.input_shape = tuple(int(s) for s in input_shape)
        self.classes = [int(c) for c in classes]
        self.hidden = int(hidden)
        self.head = nn.Sequential(
            _linear(self._feature_width(), self.hidden, gen),
            nn.ReLU(),
            _linear(self.hidden, len(self.classes), gen),
        )

    @classmethod
    def from_extractor(
        cls,
        extractor: Extractor,
        input_shape: tuple[int, ...],
        classes: list[int],
        hidden: int,
        gen: Any,
    ) -> FineTuned:
        """A fresh network over a deep copy of ``extractor``'s blocks (the original is never
        trained: every run and every retraining starts from the same pre-trained weights)."""
        blocks = None if extractor.blocks is None else copy.deepcopy(extractor.blocks)
        return cls(extractor.modality, blocks, input_shape, classes, hidden, gen)

    # -- computing ------------------------------------------------------------------------
    def body(self, x: Any) -> Any:
        """The feature the head reads: the last block's output, pooled as the frozen one."""
        if self.blocks is None:
            return x.flatten(1)
        for block in self.blocks:
            x = block(x)
        return _pool_to_budget(x)

    def _feature_width(self) -> int:
        """Width of :meth:`body`, from a dry run (:func:`~clfusion.core.modality.dry_run`)."""
        if self.blocks is None:
            return int(np.prod(self.input_shape))
        return int(dry_run(self.blocks, self.input_shape, self.body).shape[1])

    def modules(self) -> list[Any]:
        return [m for m in (self.blocks, self.head) if m is not None]

    def train(self, mode: bool = True) -> None:
        for m in self.modules():
            m.train(mode)

    def to(self, device: str) -> None:
        """Move the blocks and head to ``device`` (:mod:`clfusion.core.device`)."""
        for m in self.modules():
            m.to(device)

    def fit(
        self, X: np.ndarray, y: np.ndarray, *, epochs: int, lr: float, minibatch: int, gen: Any
    ) -> None:
        """Adam and cross-entropy over the head's classes, every parameter trained."""
        import torch
        from torch.nn.functional import cross_entropy

        device = current_device()
        row_of = {c: i for i, c in enumerate(self.classes)}
        Xt = torch.as_tensor(np.ascontiguousarray(X, dtype=np.float32)).to(device)
        yt = torch.as_tensor([row_of[int(c)] for c in y], dtype=torch.long).to(device)
        self.to(device)
        opt = torch.optim.Adam([p for m in self.modules() for p in m.parameters()], lr=lr)
        dropout_seed = int(torch.randint(2**31 - 1, (1,), generator=gen))
        with _one_thread(), torch.random.fork_rng(devices=[]), _back_to_cpu(self):
            torch.manual_seed(dropout_seed)
            self.train()
            for _ in range(int(epochs)):
                order = torch.randperm(len(yt), generator=gen).to(device)
                for start in range(0, len(order), int(minibatch)):
                    idx = order[start : start + int(minibatch)]
                    if len(idx) < 2:  # batch norm cannot train on a single sample
                        continue
                    loss = cross_entropy(self.head(self.body(Xt[idx])), yt[idx])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
        self.train(False)

    def logits(self, X: np.ndarray, batch_size: int = 256) -> np.ndarray:
        """Scores ``(n, len(classes))`` in eval mode (batch norm's running statistics)."""
        import torch

        device = current_device()
        self.train(False)
        self.to(device)
        out = []
        with torch.no_grad(), _one_thread(), _back_to_cpu(self):
            for start in range(0, len(X), batch_size):
                x = torch.as_tensor(np.ascontiguousarray(X[start : start + batch_size]))
                out.append(self.head(self.body(x.to(device).float())).cpu().numpy())
        return np.concatenate(out).astype(np.float64)

    # -- state ----------------------------------------------------------------------------
    def arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """Weights (batch-norm statistics included), classes, input shape and modality."""
        out = {
            f"{prefix}|classes": np.array(self.classes, dtype=np.int64),
            f"{prefix}|shape": np.array(self.input_shape, dtype=np.int64),
            f"{prefix}|modality|{quote(self.modality, safe='')}": np.array([self.hidden]),
        }
        for part, module in (("blocks", self.blocks), ("head", self.head)):
            if module is not None:
                for key, value in module.state_dict().items():
                    out[f"{prefix}|{part}|{key}"] = value.detach().numpy().copy()
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str) -> FineTuned:
        """Rebuild what :meth:`arrays` wrote; the blocks' architecture comes from the
        registered modality plugin, which must still build the same network."""
        import torch

        tag = next(k for k in arrays if k.startswith(f"{prefix}|modality|"))
        modality, hidden = unquote(tag.split("|")[-1]), int(arrays[tag][0])
        shape = tuple(int(s) for s in arrays[f"{prefix}|shape"])
        classes = [int(c) for c in arrays[f"{prefix}|classes"]]
        blocks = None
        with torch.random.fork_rng(devices=[]):  # building draws initial weights: not ours
            if any(k.startswith(f"{prefix}|blocks|") for k in arrays):
                built = registry.lookup("modalities", modality).build_network(shape, 2)
                blocks = built[0]
            net = cls(modality, blocks, shape, classes, hidden, torch.Generator())
        for part, module in (("blocks", net.blocks), ("head", net.head)):
            if module is None:
                continue
            start = f"{prefix}|{part}|"
            state = {
                k[len(start) :]: torch.as_tensor(v)
                for k, v in arrays.items()
                if k.startswith(start)
            }
            try:
                module.load_state_dict(state)
            except RuntimeError:
                raise DataError(
                    f"the saved {modality} network does not match the installed {modality} "
                    "plugin's architecture"
                ) from None
        net.train(False)
        return net
