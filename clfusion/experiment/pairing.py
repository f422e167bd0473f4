"""Pairing the rows of several domains into multimodal observations.

A clfusion benchmark holds each modality as its own domain, so a sample of one modality is a
row of one domain. Strategies that fuse modalities before learning (the naive baselines) and
the runner's fused accuracy need *observations* that every modality saw. The rule, for rows of
one split:

* **By group**, where the domains share group ids (icub-grasp: the trial id of a grasp is its
  group in both domains): the rows of a group in every domain form that group's observations.
  A group whose rows differ in class across domains cannot be one object and is an error.
* **By class** otherwise (av-digits: MNIST images and FSDD recordings are different samples of
  the same digit): each class's rows of every domain are put in a seeded order and paired
  position by position.

Either way a side with fewer rows is cycled up to the longest, so every row is used at least
once; a group or class missing from any domain forms no observation.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from clfusion.core.errors import DataError
from clfusion.experiment.stream import DomainFeatures

SPLITS = ("train", "test", "unlabeled")


@dataclass
class Pairs:
    """Observations over several domains: ``index[j][r]`` is the row of domain ``j`` that
    observation ``r`` holds; ``y`` and ``groups`` are the observations' class and group."""

    index: list[np.ndarray]
    y: np.ndarray
    groups: np.ndarray


def shared_groups(groups: list[np.ndarray]) -> list[str]:
    """Sorted non-empty group ids present in every domain (empty: pair by class)."""
    sets = [set(g[g != ""].tolist()) for g in groups]
    return sorted(set.intersection(*sets)) if sets else []


def _cycled(rows: list[np.ndarray]) -> list[np.ndarray]:
    n = max(len(r) for r in rows)
    return [np.resize(r, n) for r in rows]


def by_class(labels: list[np.ndarray], classes: Iterable[int], rng: np.random.Generator) -> Pairs:
    """Each class's rows of every domain in a seeded order, paired position by position.

    ``classes`` are visited in the given order and every domain's rows of a class are permuted
    by ``rng`` in turn, so the same ``rng`` state always draws the same pairs."""
    index: list[list[np.ndarray]] = [[] for _ in labels]
    truth: list[np.ndarray] = []
    for c in classes:
        rows = [rng.permutation(np.flatnonzero(y == c)) for y in labels]
        if any(len(r) == 0 for r in rows):
            continue
        for part, r in zip(index, _cycled(rows), strict=True):
            part.append(r)
        truth.append(np.full(len(index[0][-1]), int(c), dtype=np.int64))
    return _pairs(index, truth, [np.full(len(t), "", dtype=object) for t in truth])


def by_group(labels: list[np.ndarray], groups: list[np.ndarray], rng: np.random.Generator) -> Pairs:
    """The rows of each shared group in every domain, paired in a seeded order."""
    index: list[list[np.ndarray]] = [[] for _ in labels]
    truth: list[np.ndarray] = []
    names: list[np.ndarray] = []
    for g in shared_groups(groups):
        rows = [rng.permutation(np.flatnonzero(gr == g)) for gr in groups]
        found = {int(v) for y, r in zip(labels, rows, strict=True) for v in y[r]}
        if len(found) > 1:
            raise DataError(
                f"group {g!r} holds rows of classes {sorted(found)} across the domains; "
                "rows of one group must be one class to be paired as one observation"
            )
        for part, r in zip(index, _cycled(rows), strict=True):
            part.append(r)
        truth.append(np.full(len(index[0][-1]), found.pop(), dtype=np.int64))
        names.append(np.full(len(truth[-1]), g, dtype=object))
    return _pairs(index, truth, names)


def _pairs(index: list[list[np.ndarray]], truth: list[np.ndarray], names: list) -> Pairs:
    def cat(parts: list[np.ndarray], dtype: type) -> np.ndarray:
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype=dtype)

    return Pairs([cat(p, np.int64) for p in index], cat(truth, np.int64), cat(names, str))


def pair(labels: list[np.ndarray], groups: list[np.ndarray], rng: np.random.Generator) -> Pairs:
    """By group where the domains share group ids, else by class (rows labelled -1, the
    declared unlabeled ones, form no class)."""
    if shared_groups(groups):
        return by_group(labels, groups, rng)
    present = sorted({int(c) for y in labels for c in np.unique(y) if c >= 0})
    return by_class(labels, present, rng)


def split_rng(seed: int, split: str) -> np.random.Generator:
    """The pairing generator of a split. Test rows use ``seed + 7919``, the generator of the
    runner's fused accuracy, so a fusing strategy is tested on exactly the observations whose
    per-domain scores the other strategies average."""
    if split == "test":
        return np.random.default_rng(seed + 7919)
    return np.random.default_rng([seed, 7919, SPLITS.index(split)])


def fused_view(domains: list[DomainFeatures], seed: int) -> list[DomainFeatures]:
    """The domains as a fusing strategy sees them: each split's rows of all ``domains``
    paired into observations (:func:`pair`), an observation's features concatenated in domain
    order. Every domain of the view holds the same observations; what differs is only its name
    and its classes, those of its own that have paired training rows, so the stream's plan,
    per-domain evaluation and masks keep their meaning."""
    X, y, groups = {}, {}, {}
    for split in SPLITS:
        labels = [d.y[split] for d in domains]
        pairs = pair(labels, [d.groups[split] for d in domains], split_rng(seed, split))
        X[split] = (
            np.concatenate([d.X[split][i] for d, i in zip(domains, pairs.index, strict=True)], 1)
            if len(pairs.y)
            else np.zeros((0, 0), np.float32)
        )
        y[split], groups[split] = pairs.y, pairs.groups
    return [
        DomainFeatures(d.name, X, y, groups, np.intersect1d(d.classes, np.unique(y["train"])))
        for d in domains
    ]
