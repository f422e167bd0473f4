"""What a benchmark plugin returns: the samples of every domain with their declared splits.

A benchmark says what the data is (and which rows are for pre-training); the runner decides
how it becomes a stream (:mod:`clfusion.experiment.stream`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

SPLITS = ("train", "test", "unlabeled", "pretrain", "")


@dataclass
class DomainData:
    """All samples of one domain (one modality seen as one domain over the shared classes).

    ``items`` holds, per sample, a file path or an in-memory array; ``labels`` are indices into
    :attr:`Source.classes`; ``groups`` name the object/recording a sample comes from ('' none);
    ``splits`` are the manifest's values (see :data:`SPLITS`); ``origins`` say where each sample
    was declared ("manifest.csv row 12"), for error messages.
    """

    name: str
    modality: str
    items: list[Any]
    labels: np.ndarray
    groups: np.ndarray
    splits: np.ndarray
    origins: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = len(self.items)
        self.labels = np.asarray(self.labels, dtype=np.int64)
        self.groups = np.asarray(self.groups, dtype=object).astype(str)
        self.splits = np.asarray(self.splits, dtype=object).astype("<U16")
        if not self.origins:
            self.origins = [f"{self.name} sample {i}" for i in range(n)]
        if not (len(self.labels) == len(self.groups) == len(self.splits) == len(self.origins) == n):
            raise ValueError(f"domain {self.name!r}: per-sample fields differ in length")


@dataclass
class Source:
    """A benchmark's data: the classes and the domains in stream order. Which rows pre-train
    is the run's pre-training protocol (:func:`clfusion.experiment.stream.pretrain_plan`)."""

    name: str
    classes: list[str]
    domains: list[DomainData]
    description: str = ""


@runtime_checkable
class Benchmark(Protocol):
    """Returned by the ``clfusion_benchmarks`` hook."""

    name: str
    description: str
    #: whether the benchmark reads ``--data DIR`` (a bring-your-own folder)
    needs_data: bool

    def build(self, data: Path | None) -> Source:
        """Return the data; raise ``DataError`` (naming file and row) if it cannot be used."""
