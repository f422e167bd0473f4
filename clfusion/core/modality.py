"""What a modality plugin provides: decoding, fixed-shape preparation and an extractor network.

The core owns pre-training, caching and feature extraction (:mod:`clfusion.experiment.extractor`),
so a
modality only says how its data looks and which network suits it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:  # torch is imported where a network is built, not by `clfusion list`
    import torch
    from torch import nn


def dry_run(
    blocks: nn.Module, input_shape: tuple[int, ...], body: Callable[[Any], Any] | None = None
) -> torch.Tensor:
    """What ``body`` (default: each of ``blocks`` in turn) gives for a zero batch of two
    samples of ``input_shape``: how a network sizes the head over its blocks. Runs in eval
    mode without gradients (no batch-norm statistic updated, no random number drawn, so a
    seeded initialisation stays reproducible) and restores ``blocks``' mode, on error too."""
    import torch

    was_training = blocks.training
    blocks.eval()
    try:
        with torch.no_grad():
            x = torch.zeros((2, *input_shape))
            if body is not None:
                return body(x)
            for block in blocks:
                x = block(x)
            return x
    finally:
        blocks.train(was_training)


@runtime_checkable
class Modality(Protocol):
    """A sensor kind. Instances are returned by the ``clfusion_modalities`` hook.

    Attributes:
        name: registry name, also the manifest's ``modality`` value.
        description: one line for ``clfusion list``.
        extensions: file endings (lower case, with dot) this modality can load.
        trainable: whether :meth:`build_network` returns a network to pre-train.

    Capabilities (``trainable``, ``takes_readings``, ``takes_frames``, ``takes_waveform``) are
    boolean class attributes read only through :func:`clfusion.core.capabilities.has`, which
    supplies the default of a tag a modality leaves out (:data:`clfusion.core.capabilities.TAGS`).

    Optional (see :class:`ModalityBase`): ``expand(path)``, for files that hold several
    samples, such as the frames of a video.
    """

    name: str
    description: str
    extensions: tuple[str, ...]
    trainable: bool

    def load(self, path: Path) -> np.ndarray:
        """Decode one file into an array of any shape; raise ``DataError`` naming the file."""

    def prepare(
        self, raws: Sequence[np.ndarray], state: dict[str, np.ndarray] | None
    ) -> np.ndarray:
        """Turn decoded samples into one float32 batch of fixed shape ``(N, *input_shape)``.

        ``state`` is what :meth:`fit_prepare` learned on pre-training data (``None`` for
        modalities that need none), so test data never shapes the preprocessing.
        """

    def fit_prepare(self, raws: Sequence[np.ndarray]) -> dict[str, np.ndarray] | None:
        """Learn preprocessing statistics from pre-training samples only (or return ``None``)."""

    def build_network(
        self, input_shape: tuple[int, ...], n_classes: int
    ) -> tuple[nn.ModuleList, nn.Module] | None:
        """Return ``(blocks, head)`` to pre-train, or ``None`` for an identity extractor.

        ``blocks`` run in order; the features of a sample are the flattened outputs of the
        last ``k`` blocks. ``head`` maps the last block's flattened output to class logits and is
        dropped after pre-training.
        """

    def config(self) -> dict[str, Any]:
        """Everything besides data, seed and :meth:`training` that determines the pre-trained
        weights (architecture, preprocessing); part of the weight cache key."""

    def training(self) -> TrainingSettings:
        """How the extractor is pre-trained (part of the weight cache key too)."""


@dataclass(frozen=True)
class TrainingSettings:
    """Pre-training settings of a modality's extractor: Adam with cross-entropy for
    ``epochs`` passes in minibatches of ``batch_size`` at learning rate ``lr``. Declared apart
    from :meth:`Modality.config`, so the core never digs them out of a cache key.

    The objective may add, per minibatch: a random view from the modality's
    :meth:`ModalityBase.augment` (``augment``), label smoothing, and a self-supervised
    auxiliary task (:meth:`ModalityBase.auxiliary`) telling ``auxiliary_classes`` transforms
    apart from the last block's features. Features trained so flag never-seen classes better
    than plain cross-entropy's (docs/model.md, "Is it the features?"). Only fields that differ
    from their defaults enter the cache key, so plain cross-entropy keeps its old keys.

    ``reference_rows`` makes ``epochs`` a budget of optimiser steps rather than of passes:
    the epochs are those of a pool of that many rows, and a larger pool of ``n`` rows trains
    ``epochs * reference_rows / n`` of them (rounded, at least one; :meth:`epochs_for`), so a
    benchmark whose pre-training pool grows costs about what it did. A smaller pool keeps
    ``epochs``: many more passes over a few rows would over-fit them, and a small user
    folder would pre-train for longer than the default benchmark. 0 keeps ``epochs`` as
    passes over any pool.
    """

    epochs: int
    batch_size: int
    lr: float
    augment: bool = False
    label_smoothing: float = 0.0
    auxiliary_classes: int = 0
    reference_rows: int = 0

    def epochs_for(self, rows: int) -> int:
        """The passes over a pool of ``rows`` rows: ``epochs``, or fewer where the pool is
        larger than ``reference_rows`` (about ``epochs * reference_rows / batch_size``
        optimiser steps)."""
        if self.reference_rows <= 0 or rows <= self.reference_rows:
            return self.epochs
        return max(1, round(self.epochs * self.reference_rows / rows))


class ModalityBase:
    """Defaults for the optional parts of :class:`Modality`."""

    name = ""
    description = ""
    extensions: tuple[str, ...] = ()
    #: optimiser settings for pre-training; the core reads them through :meth:`training`.
    epochs = 10
    batch_size = 64
    lr = 1e-3
    #: the pre-training objective's extras (:class:`TrainingSettings`): plain cross-entropy
    #: unless a modality sets them (and, for the first and last, defines the hooks below)
    augment_batches = False
    label_smoothing = 0.0
    auxiliary_classes = 0
    #: the pool size ``epochs`` is meant for (:attr:`TrainingSettings.reference_rows`); 0: none
    reference_rows = 0
    #: capabilities (:mod:`clfusion.core.capabilities`): False for identity extractors, for
    #: which no pre-training rows are carved; whether ROS carries its samples as readings or
    #: as frames or as a waveform (none: ``ros classify`` refuses its domains)
    trainable = True
    takes_readings = False
    takes_frames = False
    takes_waveform = False

    def fit_prepare(self, raws: Sequence[np.ndarray]) -> dict[str, np.ndarray] | None:
        return None

    def expand(self, path: Path) -> list[np.ndarray] | None:
        """Optional hook: the samples one file holds, when it holds several (a video's
        frames), or ``None`` for a file that is one sample, decoded later by :meth:`load`.

        Called by the manifest loader for every row of the modality, because the number of
        samples (and so the labels, groups and splits of each) must be known when the domain
        is built. The samples of one file share a group (the row's, or else the file's path).
        """
        return None

    def config(self) -> dict[str, Any]:
        return {}

    def training(self) -> TrainingSettings:
        return TrainingSettings(
            int(self.epochs),
            int(self.batch_size),
            float(self.lr),
            augment=bool(self.augment_batches),
            label_smoothing=float(self.label_smoothing),
            auxiliary_classes=int(self.auxiliary_classes),
            reference_rows=int(self.reference_rows),
        )

    def augment(self, x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Optional hook: a random training view of a prepared minibatch ``x`` (same shape),
        drawn from ``generator`` (a seeded CPU generator, so pre-training stays reproducible).
        Called only when :attr:`augment_batches` is set."""
        return x

    def auxiliary(
        self, x: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Optional hook: a self-supervised task on a minibatch, ``(transformed x, targets)``
        with integer targets in ``range(auxiliary_classes)`` saying which transform each sample
        got (a rotation, say). A linear head on the last block's flattened output learns to tell
        them apart beside the class head; both heads are dropped after pre-training."""
        raise NotImplementedError(f"{self.name} declares auxiliary_classes but no auxiliary()")

    def load_pretrained(self, blocks: nn.ModuleList) -> None:
        """Optional hook of a modality that declares ``pretrained = True``: fill ``blocks`` (as
        :meth:`build_network` built them) with the modality's own weights, in place. The core
        calls it instead of pre-training, so a backbone trained elsewhere (ImageNet, say) is
        frozen as it was shipped; a saved model later restores the same weights from its
        bundle without calling it."""
        raise NotImplementedError(f"{self.name} declares pretrained but no load_pretrained()")
