"""One domain of a saved model: its modality, preprocessing state and frozen extractor (raw
file to features), and how it is fitted when a model learns that domain."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from clfusion.core import capabilities, registry
from clfusion.core.errors import DataError
from clfusion.experiment.extractor import Extractor, pretrain, weights_digest

if TYPE_CHECKING:
    from clfusion.model.model import Model


@dataclass
class DomainPart:
    """What one domain needs from raw file to features."""

    name: str
    modality: str
    config: dict[str, Any]
    input_shape: tuple[int, ...]
    n_pretrain_classes: int
    prep_state: dict[str, np.ndarray] | None
    extractor: Extractor

    def weights(self) -> dict[str, np.ndarray]:
        if self.extractor.blocks is None:
            return {}
        return {
            k: v.detach().cpu().numpy().copy()
            for k, v in self.extractor.blocks.state_dict().items()
        }

    def digest(self) -> str:
        return weights_digest(self.weights())

    def features(self, raws: list[np.ndarray], layers: int, origins: list[str]) -> np.ndarray:
        from clfusion.experiment.decode import wrap_sample_errors

        modality = registry.lookup("modalities", self.modality)
        dom = _Origins(self.name, origins)
        X = wrap_sample_errors(dom, modality.prepare, raws, self.prep_state)
        if tuple(X.shape[1:]) != self.input_shape:
            raise DataError(
                f"domain {self.name!r}: prepared inputs have shape {tuple(X.shape[1:])}, the "
                f"model's extractor takes {self.input_shape}"
            )
        width = layers if self.extractor.blocks is not None else 1
        return self.extractor.features(X, width)


@dataclass
class _Origins:
    name: str
    origins: list[str]


def fit_domain(
    dom: Any,
    modality: Any,
    trainable: bool,
    held: tuple[int, ...] | None,
    progress: bool,
    cache: Path | None,
) -> tuple[DomainPart, np.ndarray, np.ndarray]:
    """Pre-train one domain and return its part with the prepared rows it learns and their
    labels: ``train`` rows and undeclared ones (none held out), never ``test`` rows."""
    from clfusion.experiment.decode import load_domain, wrap_sample_errors
    from clfusion.experiment.stream import assign_splits

    declared = np.asarray(dom.splits).copy()
    splits, _ = assign_splits(
        dom.labels, dom.groups, dom.splits, needs_pretrain=trainable, pretrain_classes=held
    )
    learn = (splits == "train") | ((declared == "") & (splits == "test"))
    learn &= dom.labels >= 0
    pre = np.flatnonzero(splits == "pretrain")
    raws = load_domain(dom, modality, progress)
    state = (
        wrap_sample_errors(dom, modality.fit_prepare, [raws[i] for i in pre], index=pre)
        if len(pre)
        else None
    )
    used = np.flatnonzero(learn)
    if not len(used):
        raise DataError(f"domain {dom.name!r}: no train or undeclared rows to learn")
    X_pre = wrap_sample_errors(dom, modality.prepare, [raws[i] for i in pre], state, index=pre)
    X = wrap_sample_errors(dom, modality.prepare, [raws[i] for i in used], state, index=used)
    pre_labels = dom.labels[pre]
    remap = {c: i for i, c in enumerate(np.unique(pre_labels))}
    if trainable and len(remap) < 2:
        raise DataError(f"domain {dom.name!r}: pre-training needs rows of at least two classes")
    targets = np.array([remap[c] for c in pre_labels], dtype=np.int64)
    X_train = X_pre if len(pre) else X
    extractor = pretrain(modality, X_train, targets, 0, progress=progress, cache=cache)
    part = DomainPart(
        dom.name,
        modality.name,
        modality.config(),
        tuple(int(s) for s in X.shape[1:]),
        len(remap),
        state,
        extractor,
    )
    return part, X, dom.labels[used]


def held_classes(model: Model, dom: Any, source: Any) -> tuple[int, ...] | None:
    """For a domain the model lacks, the classes (the data's indices) whose rows pre-train
    its extractor under ``disjoint``: the model's pre-training classes and the classes of
    the domain's declared ``pretrain`` rows; ``None`` under ``shared`` (pre-training rows
    are declared or carved from undeclared ones, as ``fit`` does) and for a known domain.
    A modality without an extractor pre-trains nothing; under ``disjoint`` the model's
    pre-training classes are still not learned. Checked before any file is read."""
    if dom.name in model.domains:
        return None
    modality = registry.lookup("modalities", dom.modality)
    trainable = capabilities.has(modality, "trainable")
    labelled = dom.labels >= 0
    pre = labelled & (np.asarray(dom.splits) == "pretrain")
    names = set(model.pretrain_classes)
    if not trainable:  # no extractor to pre-train; disjoint still never learns its classes
        if model.pretrain_protocol == "shared":
            return None
        return tuple(int(c) for c in np.unique(dom.labels[labelled]) if source.classes[c] in names)
    if model.pretrain_protocol == "shared":
        pool = pre if pre.any() else labelled & (np.asarray(dom.splits) == "")
        if len(np.unique(dom.labels[pool])) < 2:
            raise DataError(
                f"domain {dom.name!r} is new to the model: its extractor pre-trains (shared "
                "protocol) on rows split=pretrain, or carved from rows with an empty split; "
                "add such labelled rows of at least two classes"
            )
        return None
    held = {int(c) for c in np.unique(dom.labels[pre])}
    held |= {int(c) for c in np.unique(dom.labels[labelled]) if source.classes[c] in names}
    learned = set(model.learned_classes)
    overlap = sorted(source.classes[c] for c in held if source.classes[c] in learned)
    if overlap:
        raise DataError(
            f"domain {dom.name!r} is new to the model: under disjoint pre-training its "
            f"extractor may not pre-train on {', '.join(overlap)}, classes the model has "
            "learned (mark rows of other classes split=pretrain)"
        )
    if len(held) < 2:
        have = ", ".join(model.pretrain_classes) or "none"
        raise DataError(
            f"domain {dom.name!r} is new to the model: under disjoint pre-training its "
            f"extractor needs rows of at least two classes the model has not learned (its "
            f"pre-training classes: {have}); add such labelled rows, or mark rows "
            "split=pretrain"
        )
    return tuple(sorted(held))


def labels_not_learned(source: Any, protocol: str) -> tuple[list[str], list[str]]:
    """The labels a fit of ``source`` under ``protocol`` would not learn, before anything is
    read: those ``disjoint`` drew to pre-train only (a protocol for measuring a method, not
    the user's choice), and those whose every row is declared ``pretrain`` or ``test`` (the
    user's choice). A deployed model must learn every label it is given or say which not."""
    from clfusion.experiment.prepare import source_pretrain_plan

    modalities = [registry.lookup("modalities", d.modality) for d in source.domains]
    trainable = any(capabilities.has(m, "trainable") for m in modalities)
    plan = source_pretrain_plan(source, protocol, trainable)
    held = set(plan.classes) if plan.protocol == "disjoint" else set()
    learnable: set[int] = set()
    declared_pretrain: set[int] = set()
    for dom in source.domains:
        splits, labels = np.asarray(dom.splits), np.asarray(dom.labels)
        learnable |= {int(c) for c in labels[np.isin(splits, ["train", ""]) & (labels >= 0)]}
        declared_pretrain |= {int(c) for c in labels[(splits == "pretrain") & (labels >= 0)]}
    # the plan holds out the declared pretrain classes where they leave a stream, else draws
    drawn = sorted(held) if held and held != declared_pretrain else []
    declared = sorted((set(range(len(source.classes))) - learnable) | (held - set(drawn)))
    return [source.classes[c] for c in drawn], [source.classes[c] for c in declared]
