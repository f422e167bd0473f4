"""Pre-training, caching and use of a modality's frozen feature extractor.

clfusion pre-trains each extractor itself, on the pre-training rows of the benchmark (disjoint
from the stream's samples), then freezes it; no weights are ever downloaded. A modality that
declares ``pretrained`` (a backbone whose weights a package or the user has on disk) is frozen
with its own weights instead, and nothing is trained or cached. The trained blocks
are cached as safetensors (which loads without executing code) under a key made of everything
that determines them, so a second run, another seed or another strategy reuses them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import capabilities
from clfusion.core.device import current_device
from clfusion.core.errors import UsageError
from clfusion.core.files import atomic_write, file_lock

CACHE_FORMAT = 1
#: how the auxiliary task shares a minibatch (:class:`_Objective`), in the cache key of an
#: objective with one: ``half``, the batch's second half transformed, one forward pass
AUXILIARY_PASS = "half"
#: a block whose flattened output is larger is average-pooled down to at most this many values
#: ("standardised to a fixed dimension", as the paper does before concatenating layers)
MAX_BLOCK_DIM = 512


def cache_root() -> Path:
    """``$CLFUSION_CACHE`` or ``~/.cache/clfusion``."""
    env = os.environ.get("CLFUSION_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "clfusion"


def fingerprint(X: np.ndarray, y: np.ndarray) -> str:
    h = hashlib.sha256()
    for arr in (np.ascontiguousarray(X, dtype=np.float32), np.ascontiguousarray(y, dtype=np.int64)):
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def weights_digest(weights: dict[str, np.ndarray]) -> str:
    """SHA-256 over arrays' names, dtypes, shapes and bytes, in name order: an extractor's
    identity in results.json (:meth:`Extractor.digest`) and in a model bundle."""
    h = hashlib.sha256()
    for name in sorted(weights):
        arr = np.ascontiguousarray(weights[name])
        h.update(f"{name}|{arr.dtype}|{arr.shape}|".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def arrays_digest(arrays: Any) -> str:
    """SHA-256 over a sequence of arrays' dtypes, shapes and bytes, in order: the decoded or
    prepared inputs of a domain (results.json's ``provenance.data``)."""
    h = hashlib.sha256()
    for arr in arrays:
        arr = np.ascontiguousarray(arr)
        h.update(f"{arr.dtype.str}|{arr.shape}|".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def _pool_to_budget(h: Any) -> Any:
    """Flatten one block's output, average-pooling its spatial axes first if it is too large."""
    import torch.nn.functional as F

    if h.dim() > 2 and h[0].numel() > MAX_BLOCK_DIM:
        channels = h.shape[1]
        spatial = h.dim() - 2
        side = max(1, int((MAX_BLOCK_DIM / channels) ** (1.0 / spatial)))
        pool = F.adaptive_avg_pool2d if spatial == 2 else F.adaptive_avg_pool1d
        h = pool(h, (side, side) if spatial == 2 else side)
    return h.flatten(1)


@dataclass
class Extractor:
    """Frozen blocks of a pre-trained network (``None`` for an identity extractor)."""

    modality: str
    blocks: Any | None
    pretrain_accuracy: float | None = None
    pretrain_seconds: float = 0.0
    from_cache: bool = False
    #: why a cache file was not used (damaged, checksum mismatch), empty when all was well
    cache_note: str = ""
    #: the extractor cache key its weights are stored under (results.json's provenance)
    cache_key: str | None = None
    #: per epoch of pre-training ``{"epoch", "loss", "accuracy"}`` (mean training loss, train
    #: accuracy in percent); empty when the weights came from the cache (nothing was trained)
    history: list[dict[str, float]] = field(default_factory=list)
    #: the modality's own pretrained weights, frozen as loaded (nothing trained, no cache)
    pretrained: bool = False

    @property
    def n_blocks(self) -> int:
        return 0 if self.blocks is None else len(self.blocks)

    def digest(self) -> str | None:
        """:func:`weights_digest` of the frozen blocks' state, as a model bundle records it
        (``None`` for an identity extractor): which weights made the features, whatever the
        cache key said."""
        if self.blocks is None:
            return None
        state = self.blocks.state_dict()
        return weights_digest({k: v.detach().cpu().numpy() for k, v in state.items()})

    def features(self, X: np.ndarray, layers: int, batch_size: int = 256) -> np.ndarray:
        """Concatenated flattened outputs of the last ``layers`` blocks (intra-layer feature
        representation), earliest block first, so that the last-k features of any smaller k are
        the tail of this array."""
        if self.blocks is None:
            return np.asarray(X, dtype=np.float32).reshape(len(X), -1)
        if not 1 <= layers <= self.n_blocks:
            raise UsageError(
                f"{self.modality} extractor has {self.n_blocks} layers, "
                f"cannot take the last {layers}"
            )
        import torch

        device = current_device()
        out = []
        self.blocks.eval()
        # the blocks rest on the CPU: moving them there and back is a no-op that still walks
        # every parameter (about 1.5 ms a call: per ROS frame batch and window close)
        first = next(self.blocks.parameters(), None)
        moved = device != "cpu" or (first is not None and first.device.type != "cpu")
        if moved:
            self.blocks.to(device)
        try:
            with torch.inference_mode():
                for start in range(0, len(X), batch_size):
                    h = torch.from_numpy(np.ascontiguousarray(X[start : start + batch_size]))
                    h = h.to(device)
                    parts = []
                    for i, block in enumerate(self.blocks):
                        h = block(h)
                        if i >= self.n_blocks - layers:
                            parts.append(_pool_to_budget(h))
                    out.append(torch.cat(parts, dim=1).cpu().numpy())
        finally:
            if moved:
                self.blocks.to("cpu")
        return np.concatenate(out).astype(np.float32)


def _cache_key(
    modality: Any, input_shape: tuple[int, ...], n_classes: int, seed: int, data: str
) -> str:
    import torch

    blob = json.dumps(
        {
            "format": CACHE_FORMAT,
            "modality": modality.name,
            "config": modality.config(),
            "training": _training_key(modality.training()),
            "input_shape": list(input_shape),
            "n_classes": n_classes,
            "seed": seed,
            "data": data,
            "torch": torch.__version__.split("+")[0],
            # the split of floating-point sums across threads changes the trained weights
            "threads": torch.get_num_threads(),
            # so does a GPU's (the CPU keys of caches made before --device stay valid)
            **({} if current_device() == "cpu" else {"device": current_device()}),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _training_key(settings: Any) -> dict[str, Any]:
    """The pre-training settings that enter the cache key: every field without a default,
    and the others only where they differ from it (an objective added to
    :class:`~clfusion.core.modality.TrainingSettings` later leaves the keys of plain
    cross-entropy, and so every cached extractor, as they were)."""
    out = {}
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if f.default is dataclasses.MISSING or value != f.default:
            out[f.name] = value
    if out.get("auxiliary_classes"):  # the one-pass objective trains other weights
        out["auxiliary_pass"] = AUXILIARY_PASS
        out["optimizer"] = "adam-fused"
    return out


def pretrain(
    modality: Any,
    X: np.ndarray,
    y: np.ndarray,
    seed: int = 0,
    *,
    progress: bool = True,
    cache: Path | None = None,
) -> Extractor:
    """Pre-train (or load from the cache) the modality's extractor on ``X, y``.

    Deterministic on CPU for a given seed: weights, shuffling and dropout all draw from
    generators seeded here.
    """
    import torch
    from safetensors.torch import save_file

    n_classes = int(y.max()) + 1 if len(y) else 0
    torch.manual_seed(seed)
    built = modality.build_network(tuple(X.shape[1:]), max(n_classes, 1))
    if built is None:
        return Extractor(modality.name, None)
    if capabilities.has(modality, "pretrained"):
        return _pretrained(modality, built[0])
    if len(np.unique(y)) < 2:
        raise UsageError(f"{modality.name}: pre-training needs at least two classes of data")
    blocks, head = built
    key = _cache_key(modality, tuple(X.shape[1:]), n_classes, seed, fingerprint(X, y))
    path = (cache or cache_root()) / "extractors" / f"{modality.name}-{key}.safetensors"
    # one process pre-trains; another asking for the same weights waits, then loads them
    with ExitStack() as held:
        locked = _lock_cache(held, path)
        note = ""
        if path.is_file():  # a read-only cache is still read (nobody can be writing it)
            note = _load_cached(blocks, path)
            if not note:
                return Extractor(modality.name, blocks, from_cache=True, cache_key=key)
        usable = locked is None
        if locked is not None:
            _warn_uncached(path, locked)
        start = time.perf_counter()
        acc, history = _train(modality, blocks, head, X, y, seed, progress)
        state = {k: v.contiguous() for k, v in blocks.state_dict().items()}
        meta = {"sha256": _state_digest(state)}
        if usable:
            try:
                atomic_write(path, lambda tmp: save_file(state, str(tmp), metadata=meta))
            except OSError as exc:  # a full cache: the weights are in memory, go on uncached
                _warn_uncached(path, exc)
    blocks.eval()
    seconds = time.perf_counter() - start
    return Extractor(
        modality.name, blocks, acc, seconds, cache_note=note, cache_key=key, history=history
    )


def _pretrained(modality: Any, blocks: Any) -> Extractor:
    """The modality's own weights in its blocks, frozen: nothing is trained on the
    benchmark's rows, so there is nothing to cache either (the weight file is the cache)."""
    modality.load_pretrained(blocks)
    blocks.eval()
    blocks.requires_grad_(False)
    return Extractor(modality.name, blocks, pretrained=True)


#: the cache folders already warned about (a warning once per process, not per extractor)
_WARNED: set[str] = set()


def _lock_cache(held: ExitStack, path: Path) -> OSError | None:
    """Take the cache entry's lock; the error where the cache cannot be written at all (a
    read-only or full file system, no permission): the run then goes on uncached."""
    try:
        held.enter_context(file_lock(path.with_name(path.name + ".lock")))
    except OSError as exc:
        return exc
    return None


def _warn_uncached(path: Path, exc: OSError) -> None:
    root = str(path.parent.parent)
    if root in _WARNED:
        return
    _WARNED.add(root)
    print(
        f"clfusion: warning: the extractor cache {root} cannot be written "
        f"({exc.strerror or exc}); running uncached (set CLFUSION_CACHE to a writable folder)",
        file=sys.stderr,
    )


def _state_digest(state: dict[str, Any]) -> str:
    """SHA-256 over the tensors' names, shapes, dtypes and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous()
        digest.update(f"{name}|{tuple(t.shape)}|{t.dtype}".encode())
        digest.update(t.numpy().tobytes() if t.numel() else b"")
    return digest.hexdigest()


def _load_cached(blocks: Any, path: Path) -> str:
    """Load cached weights into ``blocks`` if the file is whole and its checksum matches;
    otherwise return why it was not used (the caller re-trains over it, never trusting it)."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    try:
        with safe_open(str(path), framework="pt") as fh:
            stored = (fh.metadata() or {}).get("sha256")
        state = load_file(str(path))
    except Exception as exc:  # truncated or not a safetensors file
        return f"cache file {path.name} unreadable ({type(exc).__name__}), re-trained"
    if stored != _state_digest(state):
        return f"cache file {path.name} failed its checksum, re-trained"
    try:
        blocks.load_state_dict(state)
    except Exception as exc:
        return f"cache file {path.name} does not fit the network ({type(exc).__name__}), re-trained"
    blocks.eval()
    return ""


def _train(
    modality: Any, blocks: Any, head: Any, X: np.ndarray, y: np.ndarray, seed: int, progress: bool
) -> tuple[float, list[dict[str, float]]]:
    """Train ``blocks`` and ``head`` on ``X, y``; the last epoch's train accuracy and every
    epoch's mean loss and accuracy (:attr:`Extractor.history`, which the loggers receive)."""
    import torch
    from torch import nn

    from clfusion.core.progress import bar as progress_bar

    settings = modality.training()
    device = current_device()
    body = nn.Sequential(*blocks)
    objective = _Objective(modality, settings, body, head, tuple(X.shape[1:]), seed)
    model = nn.ModuleList([body, head, objective.extra]).to(device)
    opt = _optimizer(settings, model.parameters())
    Xt = torch.from_numpy(np.ascontiguousarray(X, dtype=np.float32)).to(device)
    yt = torch.from_numpy(np.asarray(y, dtype=np.int64)).to(device)
    gen = torch.Generator().manual_seed(seed)
    acc = 0.0
    history: list[dict[str, float]] = []
    epochs = settings.epochs_for(len(Xt))  # a step budget where the modality sets one
    bar = progress_bar(
        range(epochs), desc=f"pre-train {modality.name}", disable=not progress, leave=False
    )
    for epoch in bar:
        model.train()
        order = torch.randperm(len(Xt), generator=gen).to(device)
        correct = seen = 0
        total_loss = 0.0
        for start in range(0, len(Xt), settings.batch_size):
            idx = order[start : start + settings.batch_size]
            if len(idx) < 2:  # batch norm cannot train on a single sample
                continue
            loss, logits, scored = objective(Xt[idx], yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total_loss += loss.item() * len(idx)
            correct += int((logits.argmax(1) == scored).sum())
            seen += len(scored)
        acc = 100.0 * correct / max(seen, 1)
        history.append({"epoch": epoch, "loss": total_loss / len(Xt), "accuracy": acc})
        bar.set_postfix(loss=f"{total_loss / len(Xt):.3f}", acc=f"{acc:.1f}%")
    model.eval()
    model.to("cpu")  # kept, cached and copied on the CPU whatever the device
    return acc, history


def _optimizer(settings: Any, parameters: Any) -> Any:
    """Adam at the modality's learning rate; with an auxiliary task, torch's fused CPU
    implementation (one kernel for every tensor: 2.9 ms a step on the vision network's 2.4 M
    parameters against 18.8 ms, a third of a one-pass step). Plain cross-entropy keeps the
    reference implementation, and so the weights its unchanged cache keys name."""
    import torch

    fused = bool(settings.auxiliary_classes)
    return torch.optim.Adam(parameters, lr=settings.lr, **({"fused": True} if fused else {}))


class _Objective:
    """One minibatch's pre-training loss under a modality's :class:`TrainingSettings`:
    cross-entropy (label-smoothed as set) of the class head on the batch, or on the
    modality's random view of it; with ``auxiliary_classes``, the batch's second half is
    replaced by the modality's auxiliary transforms of it, on which a linear head on the last
    block's flattened output tells the transforms apart (Gidaris et al. 2018's rotation
    prediction is one such task) while the class head learns from the first half.

    One forward pass over the batch serves both tasks (:data:`AUXILIARY_PASS`): on a CPU the
    cost of a pass is its rows, so the earlier second pass over a transformed copy of the
    whole batch doubled pre-training (measured in ``perf/pretrain_cost.py``); the number of
    optimiser steps is unchanged. Random views and transforms draw from their own generator,
    so the shuffling order is the same whatever the objective."""

    def __init__(
        self, modality: Any, settings: Any, body: Any, head: Any, shape: tuple, seed: int
    ) -> None:
        import torch
        from torch import nn

        from clfusion.core.modality import dry_run

        self.modality, self.settings, self.body, self.head = modality, settings, body, head
        self.loss = nn.CrossEntropyLoss(label_smoothing=settings.label_smoothing)
        self.extra: Any = nn.Identity()
        if settings.auxiliary_classes:
            width = int(dry_run(body, shape).flatten(1).shape[1])
            self.extra = nn.Linear(width, settings.auxiliary_classes)
        self.gen = torch.Generator().manual_seed(seed + 1)

    def __call__(self, x: Any, y: Any) -> tuple[Any, Any, Any]:
        """``(loss, class logits, the labels they are scored against)`` of one minibatch (the
        first half's labels when the auxiliary task takes the second half)."""
        import torch

        if self.settings.augment:
            x = self.modality.augment(x, self.gen)
        if not self.settings.auxiliary_classes:
            logits = self.head(self.body(x))
            return self.loss(logits, y), logits, y
        half = (len(x) + 1) // 2
        moved, targets = self.modality.auxiliary(x[half:], self.gen)
        h = self.body(torch.cat([x[:half], moved]))
        logits = self.head(h[:half])
        aux = self.extra(h[half:].flatten(1))
        loss = self.loss(logits, y[:half]) + self.loss(aux, targets.to(aux.device))
        return loss, logits, y[:half]
