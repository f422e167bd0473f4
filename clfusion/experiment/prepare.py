"""Preparation, shared by every strategy of a run: decode every sample, apply the pre-training
protocol and the splits, pre-train each domain's extractor (cached) and extract the frozen
features for each number of intra-layer blocks ``k``.

A seed draws its own extractor (:class:`Draws`): pre-training is seeded by the stream seed, so
the seeds cover every random choice of a run, the extractor's included. On av-digits the
extractor moved exFeCAM by more than the gap between methods while the stream order did not
move it at all; a spread over seeds that left the extractor fixed hid that. ``one`` extractor
for every seed (pre-training seed 0) remains an option, named as such: the seeds then vary only
the stream. Samples are decoded once for all draws.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import capabilities, registry
from clfusion.core.errors import DataError, UsageError
from clfusion.core.source import Source
from clfusion.experiment.decode import load_domain, wrap_sample_errors
from clfusion.experiment.extractor import Extractor, arrays_digest, pretrain
from clfusion.experiment.stream import (
    DomainFeatures,
    assign_splits,
    pretrain_overlap,
    pretrain_plan,
)


@dataclass
class Prepared:
    """Frozen features of every domain, per number of intra-layer blocks ``k``."""

    source: Source
    features: dict[int, list[DomainFeatures]]
    extractors: dict[str, Extractor]
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    #: ``{"domain": name, "sigma": std}`` when Gaussian noise was added to a domain's inputs
    noise: dict[str, Any] | None = None
    #: the pre-training protocol: ``protocol``, held-out ``classes`` (names), ``overlap``
    pretrain: dict[str, Any] = field(default_factory=dict)
    #: per domain the SHA-256 of its ``decoded`` samples and of its ``prepared`` inputs
    #: (every row, before any noise): what was measured, in results.json's provenance
    digests: dict[str, dict[str, str]] = field(default_factory=dict)
    #: the seed its extractors were pre-trained with
    pretrain_seed: int = 0

    @property
    def n_classes(self) -> int:
        return len(self.source.classes)

    def domains(self, layers: int) -> list[DomainFeatures]:
        return self.features[layers]

    def pretraining(self) -> dict[str, dict[str, Any]]:
        """Per domain, how its extractor was made: what the ``clfusion_after_pretrain`` hook
        receives (:mod:`clfusion.core.hookspecs`), plain values a logger can write."""
        return {
            name: {
                "modality": ex.modality,
                "network": ex.blocks is not None,
                "from_cache": ex.from_cache,
                "pretrained": ex.pretrained,
                "seconds": float(ex.pretrain_seconds),
                "accuracy": ex.pretrain_accuracy,
                "epochs": [dict(e) for e in ex.history],
            }
            for name, ex in self.extractors.items()
        }


#: seed of the Gaussian input noise of :func:`prepare` (fixed: every stream seed and every
#: strategy then sees the same noisy samples, so a clean and a noisy run differ only by noise)
NOISE_SEED = 0
#: which of a domain's stream rows ``--noise-on`` noises: ``both`` (train, unlabeled and test
#: rows, the default) or ``train`` (train and unlabeled rows only: the authors' code noises the
#: training rows and tests on clean ones)
NOISE_ON = ("both", "train")


def check_noise(source: Source, noise: tuple[Any, ...] | None) -> dict[str, Any] | None:
    """Validate ``(domain, sigma)`` or ``(domain, sigma, on)`` (:data:`NOISE_ON`) against the
    source; return results.json's ``noise`` (``on`` recorded only when it is ``train``, so a
    default run's record is what it always was)."""
    if noise is None:
        return None
    domain, sigma, *rest = noise
    on = rest[0] if rest else "both"
    if on not in NOISE_ON:
        raise UsageError(f"--noise-on must be one of {', '.join(NOISE_ON)}, got {on!r}")
    names = [d.name for d in source.domains]
    if domain not in names:
        known = ", ".join(names)
        raise UsageError(f"--noise: no domain {domain!r} in {source.name} (domains: {known})")
    if not (np.isfinite(sigma) and sigma >= 0):
        raise UsageError(f"--noise: sigma must be a finite number >= 0, got {sigma!r}")
    record: dict[str, Any] = {"domain": domain, "sigma": float(sigma)}
    if on != "both":
        record["on"] = on
    return record


def prepare(
    source: Source,
    layers: set[int],
    *,
    pretrain_seed: int = 0,
    progress: bool = True,
    cache: Path | None = None,
    noise: tuple[Any, ...] | None = None,
    pretrain_protocol: str = "disjoint",
    keep_inputs: bool = False,
    raws: list[list[np.ndarray]] | None = None,
) -> Prepared:
    """Decode, split, pre-train each domain's extractor and extract features for each ``k``.

    Every sample of every domain is decoded first, so a broken file is named before any
    protocol is applied or any network trained. ``pretrain_protocol``
    (:data:`clfusion.experiment.stream.PRETRAIN_PROTOCOLS`): ``disjoint`` holds whole classes out
    of the
    stream for pre-training, ``shared`` carves pre-training rows from the stream's classes.

    ``noise=(domain, sigma)`` adds Gaussian noise of std ``sigma`` (prepared-input units) to
    that domain's train, test and unlabeled inputs, never to its pre-training inputs (the
    paper's noise experiment: a clean extractor, degraded sensor readings);
    ``(domain, sigma, "train")`` spares the test inputs, as the authors' code does. ``keep_inputs``
    also keeps the prepared inputs in ``DomainFeatures.inputs`` (for ``uses_inputs``).
    ``raws``: the samples :func:`decode` gave, for a caller preparing several draws.
    """
    start = time.perf_counter()
    noise_info = check_noise(source, noise)
    modalities = [registry.lookup("modalities", dom.modality) for dom in source.domains]
    trainable = [capabilities.has(m, "trainable") for m in modalities]
    raws = raws if raws is not None else decode(source, progress)
    plan = source_pretrain_plan(source, pretrain_protocol, any(trainable))
    held = plan.classes if plan.protocol == "disjoint" else None
    notes = [_pretrain_note(plan, source.classes)]
    feats: dict[int, list[DomainFeatures]] = {k: [] for k in layers}
    extractors: dict[str, Extractor] = {}
    all_splits: list[np.ndarray] = []
    opts = {"seed": pretrain_seed, "progress": progress, "cache": cache, "noise": noise_info}
    digests: dict[str, dict[str, str]] = {}
    for j, dom in enumerate(source.domains):
        splits, extractor, made, dom_notes, prepared = _prepare_domain(
            j, dom, modalities[j], raws[j], trainable[j], held, layers, keep_inputs, opts
        )
        digests[dom.name] = {"decoded": arrays_digest(raws[j]), "prepared": prepared}
        all_splits.append(splits)
        extractors[dom.name] = extractor
        notes += dom_notes
        for k, domain_features in made.items():
            feats[k].append(domain_features)
    overlap = pretrain_overlap([d.labels for d in source.domains], all_splits)
    record = {"protocol": plan.protocol, "classes": [source.classes[c] for c in plan.classes]}
    record["overlap"] = overlap
    seconds = time.perf_counter() - start
    return Prepared(
        source, feats, extractors, notes, seconds, noise_info, record, digests, pretrain_seed
    )


def decode(source: Source, progress: bool = True) -> list[list[np.ndarray]]:
    """Every sample of every domain decoded by its modality (a broken file named by its row)."""
    modalities = [registry.lookup("modalities", dom.modality) for dom in source.domains]
    return [load_domain(d, m, progress) for d, m in zip(source.domains, modalities, strict=True)]


#: how a run's seeds draw extractors: ``per-seed`` (each seed pre-trains its own, seeded by
#: the stream seed; the default) or ``one`` (pre-training seed 0 for every seed: the seeds
#: vary only the stream)
EXTRACTOR_DRAWS = ("per-seed", "one")


@dataclass
class Draws:
    """Every seed's preparation (module docstring): ``by_seed`` maps a stream seed to the
    :class:`Prepared` whose extractors it uses; ``mode`` is one of :data:`EXTRACTOR_DRAWS`."""

    by_seed: dict[int, Prepared]
    mode: str

    @classmethod
    def one(cls, prepared: Prepared, seeds: range | list[int] = range(1)) -> Draws:
        """One preparation for every seed (the caller's own, or the ``one`` mode)."""
        return cls({s: prepared for s in seeds}, "one")

    def for_seed(self, seed: int) -> Prepared:
        """The preparation of stream seed ``seed`` (``one`` mode: the one there is)."""
        if seed in self.by_seed:
            return self.by_seed[seed]
        if self.mode == "one":
            return self.first
        raise KeyError(f"no extractor was drawn for seed {seed}")

    @property
    def first(self) -> Prepared:
        """The first seed's preparation: what the draws share (source, splits, protocol,
        notes on the data) is read from it."""
        return next(iter(self.by_seed.values()))

    def distinct(self) -> list[Prepared]:
        """Each preparation once, in seed order."""
        return list({id(p): p for p in self.by_seed.values()}.values())

    @property
    def notes(self) -> list[str]:
        """The first draw's notes, then each later draw's lines that it does not share (how its
        extractors were made, marked with its seed): the protocol and splits are every draw's."""
        first, *rest = self.distinct()
        lines = list(first.notes)
        for p in rest:
            lines += [f"{n} (seed {p.pretrain_seed})" for n in p.notes if n not in first.notes
                      or "extractor" in n]  # fmt: skip
        return lines

    @property
    def seconds(self) -> float:
        return float(sum(p.seconds for p in self.distinct()))

    def map(self, change: Any) -> Draws:
        """The draws with ``change(prepared)`` applied to each preparation once."""
        made = {id(p): change(p) for p in self.distinct()}
        return Draws({s: made[id(p)] for s, p in self.by_seed.items()}, self.mode)


def prepare_draws(
    source: Source, layers: set[int], seeds: list[int], mode: str = "per-seed", **options: Any
) -> Draws:
    """:func:`prepare` for each seed's extractor (:data:`EXTRACTOR_DRAWS`), the samples
    decoded once; ``options`` go to :func:`prepare`. Where no domain has an extractor to
    pre-train, every seed shares one preparation (there is nothing to draw)."""
    if mode not in EXTRACTOR_DRAWS:
        known = ", ".join(EXTRACTOR_DRAWS)
        raise UsageError(f"extractor draws must be one of {known}, got {mode!r}")
    raws = decode(source, options.get("progress", True))
    modalities = [registry.lookup("modalities", dom.modality) for dom in source.domains]
    if mode == "one" or not any(capabilities.has(m, "trainable") for m in modalities):
        return Draws.one(prepare(source, layers, raws=raws, **options), seeds)
    return Draws(
        {s: prepare(source, layers, pretrain_seed=s, raws=raws, **options) for s in seeds},
        mode,
    )


def source_pretrain_plan(source: Source, protocol: str, trainable: bool) -> Any:
    """:func:`clfusion.experiment.stream.pretrain_plan` over every domain of ``source``. Shared:
    :meth:`clfusion.model.model.Model.fit` pre-trains by the same plan as ``bench``."""
    labels = [d.labels for d in source.domains]
    splits = [d.splits for d in source.domains]
    return pretrain_plan(labels, splits, len(source.classes), protocol, trainable=trainable)


def _prepare_domain(
    j: int,
    dom: Any,
    modality: Any,
    raws: list[np.ndarray],
    trainable: bool,
    held: tuple[int, ...] | None,
    layers: set[int],
    keep_inputs: bool,
    opts: dict[str, Any],
) -> tuple[np.ndarray, Extractor, dict[int, DomainFeatures], list[str], str]:
    """One domain of :func:`prepare`: its splits, its pre-trained extractor, its features per
    ``k`` (noised where ``opts["noise"]`` names it), the notes to print and the digest of its
    prepared inputs (before noise)."""
    splits, split_notes = assign_splits(
        dom.labels, dom.groups, dom.splits, needs_pretrain=trainable, pretrain_classes=held
    )
    notes = [f"{dom.name}: {n}" for n in split_notes]
    X_all, extractor, how = _pretrain_domain(
        dom, modality, raws, splits, opts["seed"], opts["progress"], opts["cache"]
    )
    notes += how
    digest = arrays_digest([X_all])
    inputs = {s: X_all[splits == s] for s in ("train", "test", "unlabeled")}
    noise = opts["noise"]
    if noise is not None and noise["domain"] == dom.name:
        on = ("train", "unlabeled") if noise.get("on") == "train" else tuple(inputs)
        notes.append(_add_noise(inputs, noise["sigma"], dom.name, j, on))
    made = _features(dom, extractor, inputs, splits, layers, keep_inputs)
    return splits, extractor, made, notes, digest


def _pretrain_domain(
    dom: Any,
    modality: Any,
    raws: list[np.ndarray],
    splits: np.ndarray,
    seed: int,
    progress: bool,
    cache: Path | None,
) -> tuple[np.ndarray, Extractor, list[str]]:
    """Fit the modality's preprocessing and its extractor on the domain's pretrain rows only;
    return every row's prepared input, the frozen extractor and a note on how it was made."""
    pre = np.flatnonzero(splits == "pretrain")
    state = (
        wrap_sample_errors(dom, modality.fit_prepare, [raws[i] for i in pre], index=pre)
        if len(pre)
        else None
    )
    X_all = wrap_sample_errors(dom, modality.prepare, raws, state)
    pre_labels = dom.labels[pre]
    remap = {c: i for i, c in enumerate(np.unique(pre_labels))}
    if capabilities.has(modality, "trainable") and len(remap) < 2:
        raise DataError(
            f"domain {dom.name!r}: pre-training needs rows of at least two classes "
            "(mark rows split=pretrain, or leave splits empty to let clfusion carve them)"
        )
    targets = np.array([remap[c] for c in pre_labels], dtype=np.int64)
    extractor = pretrain(modality, X_all[pre], targets, seed, progress=progress, cache=cache)
    if extractor.blocks is None:
        return X_all, extractor, []
    if extractor.pretrained:  # the input side says which configuration of the weights ran
        side = "x".join(str(n) for n in X_all.shape[1:])
        note = f"{dom.name}: {modality.name} pretrained extractor, frozen, input {side}"
        return X_all, extractor, [note]
    how = (
        "loaded from cache"
        if extractor.from_cache
        else (
            f"pre-trained in {extractor.pretrain_seconds:.1f} s, "
            f"train accuracy {extractor.pretrain_accuracy:.1f}%"
        )
    )
    notes = [f"{dom.name}: {modality.name} extractor on {len(pre)} pretrain rows, {how}"]
    if extractor.cache_note:
        notes.append(f"{dom.name}: {extractor.cache_note}")
    return X_all, extractor, notes


def _add_noise(
    inputs: dict[str, np.ndarray], sigma: float, name: str, index: int, on: tuple[str, ...]
) -> str:
    """Add the run's seeded Gaussian noise to a domain's stream inputs of the splits ``on``,
    in place. The draws are made for every split in the same order whatever ``on`` says, so a
    training row gets the same noise under ``train`` as under ``both``."""
    rng = np.random.default_rng([NOISE_SEED, index])
    for split, arr in inputs.items():
        draw = rng.normal(0.0, sigma, arr.shape)
        if split in on:
            inputs[split] = (arr + draw).astype(np.float32)
    n_noisy = sum(len(inputs[s]) for s in on)
    return (
        f"{name}: Gaussian noise sigma={sigma:g} added to {n_noisy} {'/'.join(on)} inputs "
        "(not to pre-training inputs)"
    )


def _features(
    dom: Any,
    extractor: Extractor,
    inputs: dict[str, np.ndarray],
    splits: np.ndarray,
    layers: set[int],
    keep_inputs: bool,
) -> dict[int, DomainFeatures]:
    """The domain's frozen features per ``k``, from one forward pass at the largest ``k``
    (the last-k features of a smaller k are the tail of the widest); with ``keep_inputs`` each
    also carries the prepared inputs."""
    idx = {split: np.flatnonzero(splits == split) for split in inputs}
    y = {split: dom.labels[i] for split, i in idx.items()}
    groups = {split: dom.groups[i] for split, i in idx.items()}
    if not len(y["train"]) or not len(y["test"]):
        raise DataError(f"domain {dom.name!r} has no train or no test rows")
    widest = max(layers) if extractor.blocks is not None else 1
    full = {
        split: extractor.features(arr, widest) if len(arr) else np.zeros((0, 0), np.float32)
        for split, arr in inputs.items()
    }
    probe = inputs["train"][:1]
    out = {}
    for k in sorted(layers):
        width = extractor.features(probe, min(k, widest)).shape[1]
        X = {
            split: arr[:, arr.shape[1] - width :] if len(arr) else arr
            for split, arr in full.items()
        }
        kept = inputs if keep_inputs else {}
        out[k] = DomainFeatures(dom.name, X, y, groups, np.unique(y["train"]), kept)
    return out


def check_ablation(prepared: Prepared, values: list[int]) -> None:
    """Refuse an ablation value ``k`` larger than a domain's extractor has blocks (an identity
    extractor has one): its features would be clamped to the widest ``k`` there, and the
    ablation would silently repeat the same run."""
    for name, extractor in prepared.extractors.items():
        have = max(1, extractor.n_blocks)
        if max(values) > have:
            kind = "an identity extractor" if extractor.blocks is None else "an extractor"
            raise UsageError(
                f"--ablate-layers {max(values)}: domain {name!r} has {kind} with {have} "
                f"layer{'s' if have > 1 else ''}, so k can be at most {have}"
            )


def _pretrain_note(plan: Any, classes: list[str]) -> str:
    """One line for the output: which protocol, which classes pre-train only."""
    if not plan.classes:
        return f"pre-training: {plan.protocol} ({plan.note})"
    names = ", ".join(classes[c] for c in plan.classes)
    return (
        f"pre-training: {plan.protocol}, classes {names} pre-train only and never enter the "
        f"stream ({plan.note})"
    )
