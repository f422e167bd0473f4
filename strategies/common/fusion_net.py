"""A 3-layer feed-forward classifier over fused per-modality features, for network baselines.

The paper compares exFeCAM with baselines that fuse the feature vectors of the modalities and
train one small network on them. This module holds that network once, so every strategy that
uses it trains exactly the same thing and differs only in *what* it trains on and *when*.

Fusion works on per-domain *slots*. A row fills the slots it has: every slot for a fused
observation (naive-concat and naive-add: the runner pairs the modalities' rows, see
:mod:`clfusion.experiment.pairing`), its own domain's slot only for a one-modality row
(joint-frozen).

* ``concat``: the network input is ``[slot_1 | slot_2 | ...]`` in the order the domains arrived,
  zeros for absent slots. When a new domain arrives the first layer gains input columns for it
  (freshly initialised) and keeps its old weights, so what was learned for earlier domains is
  not reset by the mere arrival of a modality.
* ``add``: each domain has its own linear projection to a common size; the fused vector is the
  weighted sum of the present slots' projections, weights ``1 / n_present``.

Network: ``Linear(fused, hidden) - ReLU - Linear(hidden, hidden) - ReLU - Linear(hidden,
n_classes)``. The output layer grows by one row per new class (old rows kept). Every random
draw (initialisation and shuffling) comes from the network's own seeded ``torch.Generator``,
so a run is reproducible and never disturbs torch's global random state.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, ClassVar
from urllib.parse import quote, unquote

import numpy as np

from clfusion.core import capabilities
from clfusion.core.device import current_device
from clfusion.core.errors import DataError, UsageError
from clfusion.core.params import LAYERS, OPTIONAL_SEED, POSITIVE, POSITIVE_INT
from clfusion.core.strategy import (
    Strategy,
    check_features,
    check_labels,
    class_scores,
    flatten_state,
    parse_state,
)

FUSIONS = ("concat", "add")
#: rows to train on: ``({domain: features}, labels)``, the same rows in every part
Block = tuple[dict[str, np.ndarray], np.ndarray]


@contextmanager
def _one_thread() -> Iterator[None]:
    """Run torch single-threaded for the duration. The matrices here are tiny (a batch of 32
    by a few hundred features), so intra-op threads only add synchronisation, and on a shared
    CPU their spin-waits dominate: measured 2.3 ms per training step with one thread against
    15-190 ms with two on a loaded 2-core machine."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextmanager
def _back_to_cpu(net: Any) -> Iterator[None]:
    """Move ``net`` (anything with ``to(device)``) back to the CPU at the end, on error too:
    networks are kept, grown and saved on the CPU whatever ``--device`` trains them on."""
    try:
        yield
    finally:
        net.to("cpu")


def _linear(n_in: int, n_out: int, gen: Any) -> Any:
    """``nn.Linear`` initialised from ``gen`` with torch's default bound ``1/sqrt(n_in)``
    (built by ``skip_init``: the default initialisation would draw from the global generator)."""
    import torch
    from torch import nn

    layer = nn.utils.skip_init(nn.Linear, n_in, n_out)
    bound = 1.0 / max(n_in, 1) ** 0.5
    with torch.no_grad():
        layer.weight.uniform_(-bound, bound, generator=gen)
        layer.bias.uniform_(-bound, bound, generator=gen)
    return layer


class FusionNet:
    """The fused-feature 3-layer network (see the module docstring).

    Parameters:
        fusion: ``concat`` or ``add``.
        hidden: width of the two hidden layers.
        common: size every domain is projected to (``add`` only).
        seed: seed of the network's generator.
    """

    def __init__(self, fusion: str, hidden: int = 256, common: int = 256, seed: int = 0) -> None:
        import torch

        if fusion not in FUSIONS:
            raise UsageError(f"fusion must be one of {', '.join(FUSIONS)}, got {fusion!r}")
        self.fusion = fusion
        self.hidden = int(hidden)
        self.common = int(common)
        self.gen = torch.Generator().manual_seed(int(seed))
        #: domain -> feature dimension, in arrival order (the slot order of ``concat``)
        self.slots: dict[str, int] = {}
        #: class index of each output row
        self.classes: list[int] = []
        self.proj: dict[str, Any] = {}
        self.first: Any = _linear(self.common, self.hidden, self.gen) if fusion == "add" else None
        self.middle = _linear(self.hidden, self.hidden, self.gen)
        self.head: Any = None

    # -- growing --------------------------------------------------------------------------
    def add_domain(self, domain: str, dim: int) -> None:
        """Give ``domain`` a slot of ``dim`` features (nothing if it has one already)."""
        import torch

        if domain in self.slots:
            if self.slots[domain] != dim:
                raise DataError(
                    f"domain {domain!r} has {dim} features, it was learned with "
                    f"{self.slots[domain]}"
                )
            return
        self.slots[domain] = int(dim)
        if self.fusion == "add":
            self.proj[domain] = _linear(dim, self.common, self.gen)
            return
        total = sum(self.slots.values())
        grown = _linear(total, self.hidden, self.gen)
        if self.first is not None:
            old = self.first.in_features
            with torch.no_grad():
                grown.weight[:, :old] = self.first.weight
                grown.bias[:] = self.first.bias
        self.first = grown

    def add_classes(self, classes: list[int]) -> None:
        """Append an output row for each class not seen yet (old rows kept)."""
        import torch

        new = [int(c) for c in dict.fromkeys(classes) if int(c) not in self.classes]
        if not new:
            return
        grown = _linear(self.hidden, len(self.classes) + len(new), self.gen)
        if self.head is not None:
            with torch.no_grad():
                grown.weight[: len(self.classes)] = self.head.weight
                grown.bias[: len(self.classes)] = self.head.bias
        self.head = grown
        self.classes += new

    # -- computing ------------------------------------------------------------------------
    def modules(self) -> list[Any]:
        layers = (*self.proj.values(), self.first, self.middle, self.head)
        return [m for m in layers if m is not None]

    def to(self, device: str) -> None:
        """Move every layer to ``device`` (:mod:`clfusion.core.device`)."""
        for m in self.modules():
            m.to(device)

    def fuse(self, parts: dict[str, Any]) -> Any:
        """Fused input of rows that have the slots in ``parts`` (same rows in every part)."""
        import torch

        first = next(iter(parts.values()))
        if self.fusion == "add":
            return sum(self.proj[d](x) for d, x in parts.items()) / len(parts)
        fused = torch.zeros(first.shape[0], sum(self.slots.values()), device=first.device)
        start = 0
        for domain, dim in self.slots.items():
            if domain in parts:
                fused[:, start : start + dim] = parts[domain]
            start += dim
        return fused

    def forward(self, parts: dict[str, Any]) -> Any:
        from torch.nn.functional import relu

        return self.head(relu(self.middle(relu(self.first(self.fuse(parts))))))

    def fit(self, blocks: list[Block], *, epochs: int, lr: float, minibatch: int) -> None:
        """Train with Adam and cross-entropy over every output class on the rows of ``blocks``
        (``(parts, y)``: rows that have the slots of ``parts``, one modality for a slot-wise
        baseline, every modality for a fused observation), shuffled together each epoch.

        A fresh optimiser per call: a baseline that fine-tunes starts each experience from the
        current weights, not from stale moment estimates of the previous experience's data.
        """
        import torch
        from torch.nn.functional import cross_entropy

        for parts, y in blocks:
            for domain, X in parts.items():
                self.add_domain(domain, X.shape[1])
            self.add_classes(sorted(np.unique(y).tolist()))
        device = current_device()
        row_of = {c: i for i, c in enumerate(self.classes)}
        Xs = [
            {d: torch.as_tensor(X, dtype=torch.float32).to(device) for d, X in p.items()}
            for p, _ in blocks
        ]
        ys = [
            torch.as_tensor([row_of[int(c)] for c in y], dtype=torch.long).to(device)
            for _, y in blocks
        ]
        block_of = torch.cat([torch.full((len(y),), b, dtype=torch.long) for b, y in enumerate(ys)])
        row_in = torch.cat([torch.arange(len(y)) for y in ys])
        self.to(device)
        params = [p for m in self.modules() for p in m.parameters()]
        opt = torch.optim.Adam(params, lr=lr)
        n, minibatch = len(block_of), int(minibatch)
        with _one_thread(), _back_to_cpu(self):
            for _ in range(int(epochs)):
                order = torch.randperm(n, generator=self.gen)
                for start in range(0, n, minibatch):
                    idx = order[start : start + minibatch]
                    logits, targets = [], []
                    for b in torch.unique(block_of[idx]).tolist():
                        rows = row_in[idx[block_of[idx] == b]].to(device)
                        logits.append(self.forward({d: x[rows] for d, x in Xs[b].items()}))
                        targets.append(ys[b][rows])
                    loss = cross_entropy(torch.cat(logits), torch.cat(targets))
                    opt.zero_grad()
                    loss.backward()
                    opt.step()

    def logits(self, parts: dict[str, np.ndarray]) -> np.ndarray:
        """Output scores ``(n, len(classes))`` of rows that have the slots of ``parts``."""
        import torch

        device = current_device()
        self.to(device)
        with torch.no_grad(), _one_thread(), _back_to_cpu(self):
            out = self.forward(
                {d: torch.as_tensor(X, dtype=torch.float32).to(device) for d, X in parts.items()}
            )
        return out.cpu().numpy().astype(np.float64)

    # -- state ----------------------------------------------------------------------------
    def arrays(self, prefix: str = "net") -> dict[str, np.ndarray]:
        """Weights, slots, classes and the generator state as named arrays (safetensors)."""
        out: dict[str, np.ndarray] = {
            f"{prefix}|size": np.array([self.hidden, self.common], dtype=np.int64),
            f"{prefix}|classes": np.array(self.classes, dtype=np.int64),
            f"{prefix}|rng": self.gen.get_state().numpy().copy(),
        }
        for i, (domain, dim) in enumerate(self.slots.items()):
            out[f"{prefix}|slot|{quote(domain, safe='')}"] = np.array([i, dim], dtype=np.int64)
        named = {"first": self.first, "middle": self.middle, "head": self.head}
        named.update({f"proj|{quote(d, safe='')}": m for d, m in self.proj.items()})
        for name, layer in named.items():
            if layer is not None:
                out[f"{prefix}|{name}|weight"] = layer.weight.detach().numpy().copy()
                out[f"{prefix}|{name}|bias"] = layer.bias.detach().numpy().copy()
        return out

    @classmethod
    def from_arrays(cls, fusion: str, arrays: dict[str, np.ndarray], prefix: str = "net"):
        """Rebuild what :meth:`arrays` wrote."""
        import torch
        from torch import nn

        hidden, common = (int(v) for v in arrays[f"{prefix}|size"])
        net = cls(fusion, hidden, common)
        net.gen.set_state(torch.as_tensor(arrays[f"{prefix}|rng"]))
        net.classes = [int(c) for c in arrays[f"{prefix}|classes"]]
        slots = []
        for key, value in arrays.items():
            if key.startswith(f"{prefix}|slot|"):
                slots.append((int(value[0]), unquote(key.split("|")[2]), int(value[1])))
        net.slots = {domain: dim for _, domain, dim in sorted(slots)}

        def layer(name: str) -> Any:
            w = arrays.get(f"{prefix}|{name}|weight")
            if w is None:
                return None
            lin = nn.Linear(w.shape[1], w.shape[0])
            with torch.no_grad():
                lin.weight.copy_(torch.as_tensor(w))
                lin.bias.copy_(torch.as_tensor(arrays[f"{prefix}|{name}|bias"]))
            return lin

        net.first, net.middle, net.head = layer("first"), layer("middle"), layer("head")
        net.proj = (
            {d: layer(f"proj|{quote(d, safe='')}") for d in net.slots} if fusion == "add" else {}
        )
        return net


#: the constraints of a network strategy's training parameters (``joint`` shares them)
TRAINING_CONSTRAINTS = {
    "layers": LAYERS,
    "hidden": POSITIVE_INT,
    "epochs": POSITIVE_INT,
    "lr": POSITIVE,
    "minibatch": POSITIVE_INT,
    "seed": OPTIONAL_SEED,
    "common": POSITIVE_INT,
}


class FusionNetStrategy(Strategy):
    """The estimator surface around :class:`FusionNet`; subclasses decide what to train on.

    ``partial_fit`` holds the current experience's batches (the network is trained for several
    epochs on the experience, as a network baseline is, not once per batch); at
    ``end_experience`` they are handed to :meth:`learn` and dropped. With ``fuses_domains`` a
    row is a fused observation ``[x_1 | x_2 | ...]`` (layout from :meth:`set_fused_layout`)
    and fills every slot; without it a row fills the slot of its own domain only. Classes
    never learned at an experience of the scored domain score ``-inf``, as the strategy
    surface requires.

    Parameters (the subclass's ``__init__`` declares which it takes):
        layers: how many of the extractor's last blocks form the feature (default 1: last
            block only, as the baselines in the paper).
        hidden: width of the hidden layers.
        epochs: passes over the training rows each time the network is trained.
        lr: Adam learning rate.
        minibatch: rows per gradient step.
        seed: seed of the network; ``None`` (default) lets ``clfusion bench`` use the stream
            seed, so seeds vary the initialisation too (0 when used outside ``bench``).

    A subclass that needs more parameters (naive-add's ``common``) extends ``__init__``; one
    that keeps more learned state extends :meth:`_reset_state`.
    """

    fusion: ClassVar[str] = "concat"
    parameter_constraints = TRAINING_CONSTRAINTS
    #: projection size of the ``add`` fusion (a parameter of naive-add only)
    common: int = 256

    def __init__(
        self,
        layers: int = 1,
        hidden: int = 256,
        epochs: int = 100,
        lr: float = 1e-3,
        minibatch: int = 32,
        seed: int | None = None,
    ) -> None:
        self.layers = layers
        self.hidden = hidden
        self.epochs = epochs
        self.lr = lr
        self.minibatch = minibatch
        self.seed = seed
        self._reset_state()

    def _reset_state(self) -> None:
        """Learned state before any data (attributes ending with ``_``)."""
        self.net_: FusionNet | None = None
        self.domain_classes_: dict[str, set[int]] = {}
        self.buffer_: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        #: widths of the fused row's slices, in order (``fuses_domains`` only)
        self.layout_: dict[str, int] = {}
        self._dims: dict[str, int] = {}

    # -- helpers for subclasses -----------------------------------------------------------
    def new_net(self) -> FusionNet:
        """A freshly initialised network (the same weights for the same seed)."""
        seed = 0 if self.seed is None else int(self.seed)
        return FusionNet(self.fusion, self.hidden, self.common, seed)

    def train_net(self, net: FusionNet, blocks: list[Block]) -> None:
        net.fit(blocks, epochs=self.epochs, lr=self.lr, minibatch=self.minibatch)

    def learn(self, blocks: list[Block]) -> None:
        """Train on one finished experience's rows, ``(parts, y)`` per domain."""
        raise NotImplementedError

    def set_fused_layout(self, dims: dict[str, int]) -> None:
        self.layout_ = {str(d): int(w) for d, w in dims.items()}

    def _width(self, domain: str) -> int | None:
        if capabilities.has(self, "fuses_domains"):
            return sum(self.layout_.values()) or None
        return self._dims.get(domain)

    def _parts(self, X: np.ndarray, domain: str) -> dict[str, np.ndarray]:
        """A batch's rows split into slots: the fused row's slices, or the row itself."""
        if not capabilities.has(self, "fuses_domains"):
            return {domain: X}
        bounds = np.cumsum([0, *self.layout_.values()])
        return {d: X[:, bounds[j] : bounds[j + 1]] for j, d in enumerate(self.layout_)}

    # -- learning -------------------------------------------------------------------------
    def partial_fit(self, X: Any, y: Any, domain: str) -> FusionNetStrategy:
        if capabilities.has(self, "fuses_domains") and not self.layout_:
            raise UsageError(
                f"{self.name} learns fused observations: call set_fused_layout"
                "({domain: width, ...}) first (the runner does)"
            )
        X = check_features(X, n_features=self._width(domain))
        y = check_labels(y, X.shape[0])
        self._dims[domain] = X.shape[1]
        self.buffer_.setdefault(domain, []).append((X.astype(np.float32), y))
        return self

    def finalise(self) -> None:
        """Train on the rows held since the last call (mid-experience: as if the experience
        ended here) and drop them."""
        if not self.buffer_:
            return
        learned = [
            (dom, np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))
            for dom, parts in self.buffer_.items()
        ]
        self.buffer_.clear()
        self.learn([(self._parts(X, dom), y) for dom, X, y in learned])
        for dom, _, y in learned:
            self.domain_classes_.setdefault(dom, set()).update(int(c) for c in y)

    @property
    def finalised(self) -> bool:
        return not self.buffer_

    # -- prediction -----------------------------------------------------------------------
    @property
    def classes_(self) -> np.ndarray:
        seen = set().union(*self.domain_classes_.values()) if self.domain_classes_ else set()
        return np.array(sorted(seen), dtype=np.int64)

    def decision_function(self, X: Any, domain: str) -> np.ndarray:
        self.check_finalised("predicting")
        if domain not in self.domain_classes_ or self.net_ is None:
            known = ", ".join(sorted(self.domain_classes_)) or "none"
            raise UsageError(f"domain {domain!r} has not been learned (learned: {known})")
        X = check_features(X, n_features=self._width(domain))
        logits = self.net_.logits(self._parts(X, domain))
        rows = [i for i, c in enumerate(self.net_.classes) if c in self.domain_classes_[domain]]
        return class_scores(logits[:, rows], [self.net_.classes[i] for i in rows], self.classes_)

    # -- state ----------------------------------------------------------------------------
    def state_arrays(self) -> dict[str, np.ndarray]:
        net = self.net_.arrays() if self.net_ is not None else {}
        return flatten_state(self.domain_state(), net)

    def domain_state(self) -> dict[str, dict[str, np.ndarray]]:
        """The per-domain part of :meth:`state_arrays` (a subclass adds its own fields)."""
        return {
            dom: {"classes": np.array(sorted(classes), dtype=np.int64)}
            for dom, classes in self.domain_classes_.items()
        }

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        domains, net = parse_state(arrays)
        if "net|size" in net:
            self.net_ = FusionNet.from_arrays(self.fusion, net)
            self._dims = dict(self.net_.slots)
            # every slot is a slice of the fused row, in slot order
            if capabilities.has(self, "fuses_domains"):
                self.layout_ = dict(self.net_.slots)
        self.load_domain_state(domains)

    def load_domain_state(self, domains: dict[str, dict[str, np.ndarray]]) -> None:
        """Restore what :meth:`domain_state` returned."""
        for dom, fields in domains.items():
            if "classes" in fields:
                self.domain_classes_[dom] = {int(c) for c in fields["classes"]}
