"""Runs a strategy over a benchmark's stream and measures it.

Preparation (decode, split, pre-train, extract) happens once per benchmark and is shared by
every seed and strategy. Each seed then replays the stream
(:func:`clfusion.experiment.stream.experiences`,
plain numpy experiences) in a short loop that learns an experience batch by batch between the
lifecycle hooks; evaluation is a plugin on those hooks (:mod:`clfusion.experiment.evaluation`), as
Avalanche's ``EvaluationPlugin`` sits outside its training template.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import capabilities, registry
from clfusion.core.errors import ClfusionError, DataError, SampleError, UsageError
from clfusion.core.source import Source
from clfusion.experiment import metrics, pairing
from clfusion.experiment.evaluation import Evaluator
from clfusion.experiment.extractor import Extractor, pretrain
from clfusion.experiment.ssl import SSLConfig, offer_unlabeled
from clfusion.experiment.ssl import apply as ssl_split
from clfusion.experiment.ssl import seed_record as ssl_seed_record
from clfusion.experiment.ssl import summary as ssl_summary
from clfusion.experiment.stream import (
    DomainFeatures,
    Experience,
    assign_splits,
    experience_plan,
    experiences,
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

    @property
    def n_classes(self) -> int:
        return len(self.source.classes)

    def domains(self, layers: int) -> list[DomainFeatures]:
        return self.features[layers]


def load_raw(modality: Any, item: Any, origin: str) -> np.ndarray:
    """One sample decoded by ``modality`` (an in-memory array as it is), a decoder's error
    naming ``origin``. Shared: :mod:`clfusion.model.model` reads a predicted row the same way."""
    if isinstance(item, np.ndarray):
        return item
    try:
        return modality.load(Path(item))
    except ClfusionError as exc:
        raise DataError(f"{origin}: {exc}") from None
    except Exception as exc:  # a decoder's own exception still names the row
        raise DataError(f"{origin}: cannot read {item}: {exc}") from None


#: seed of the Gaussian input noise of :func:`prepare` (fixed: every stream seed and every
#: strategy then sees the same noisy samples, so a clean and a noisy run differ only by noise)
NOISE_SEED = 0


def check_noise(source: Source, noise: tuple[str, float] | None) -> dict[str, Any] | None:
    """Validate ``(domain, sigma)`` against the source; return results.json's ``noise``."""
    if noise is None:
        return None
    domain, sigma = noise
    names = [d.name for d in source.domains]
    if domain not in names:
        known = ", ".join(names)
        raise UsageError(f"--noise: no domain {domain!r} in {source.name} (domains: {known})")
    if not (np.isfinite(sigma) and sigma >= 0):
        raise UsageError(f"--noise: sigma must be a finite number >= 0, got {sigma!r}")
    return {"domain": domain, "sigma": float(sigma)}


def wrap_sample_errors(dom: Any, call: Any, *args: Any, index: np.ndarray | None = None) -> Any:
    """``call(*args)`` (a modality's ``fit_prepare`` or ``prepare``), naming the failing
    sample's origin; ``index`` maps batch positions back to the domain's samples when the
    batch is a subset (the pre-training rows). Shared: :mod:`clfusion.model.model` prepares a
    saved model's rows with the same error messages."""
    try:
        return call(*args)
    except SampleError as exc:
        i = int(exc.index if index is None else index[exc.index])
        raise DataError(f"domain {dom.name!r}: {dom.origins[i]}: {exc.reason}") from None
    except ClfusionError as exc:
        raise DataError(f"domain {dom.name!r}: {exc}") from None


def prepare(
    source: Source,
    layers: set[int],
    *,
    pretrain_seed: int = 0,
    progress: bool = True,
    cache: Path | None = None,
    noise: tuple[str, float] | None = None,
    pretrain_protocol: str = "disjoint",
    keep_inputs: bool = False,
) -> Prepared:
    """Decode, split, pre-train each domain's extractor and extract features for each ``k``.

    Every sample of every domain is decoded first, so a broken file is named before any
    protocol is applied or any network trained. ``pretrain_protocol``
    (:data:`clfusion.experiment.stream.PRETRAIN_PROTOCOLS`): ``disjoint`` holds whole classes out
    of the
    stream for pre-training, ``shared`` carves pre-training rows from the stream's classes.

    ``noise=(domain, sigma)`` adds Gaussian noise of std ``sigma`` (prepared-input units) to
    that domain's train, test and unlabeled inputs, never to its pre-training inputs (the
    paper's noise experiment: a clean extractor, degraded sensor readings). ``keep_inputs``
    also keeps the prepared inputs in ``DomainFeatures.inputs`` (for ``uses_inputs``).
    """
    start = time.perf_counter()
    noise_info = check_noise(source, noise)
    modalities = [registry.lookup("modalities", dom.modality) for dom in source.domains]
    trainable = [capabilities.has(m, "trainable") for m in modalities]
    raws = [load_domain(d, m, progress) for d, m in zip(source.domains, modalities, strict=True)]
    plan = source_pretrain_plan(source, pretrain_protocol, any(trainable))
    held = plan.classes if plan.protocol == "disjoint" else None
    notes = [_pretrain_note(plan, source.classes)]
    feats: dict[int, list[DomainFeatures]] = {k: [] for k in layers}
    extractors: dict[str, Extractor] = {}
    all_splits: list[np.ndarray] = []
    opts = {"seed": pretrain_seed, "progress": progress, "cache": cache, "noise": noise_info}
    for j, dom in enumerate(source.domains):
        splits, extractor, made, dom_notes = _prepare_domain(
            j, dom, modalities[j], raws[j], trainable[j], held, layers, keep_inputs, opts
        )
        all_splits.append(splits)
        extractors[dom.name] = extractor
        notes += dom_notes
        for k, domain_features in made.items():
            feats[k].append(domain_features)
    overlap = pretrain_overlap([d.labels for d in source.domains], all_splits)
    record = {"protocol": plan.protocol, "classes": [source.classes[c] for c in plan.classes]}
    record["overlap"] = overlap
    seconds = time.perf_counter() - start
    return Prepared(source, feats, extractors, notes, seconds, noise_info, record)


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
) -> tuple[np.ndarray, Extractor, dict[int, DomainFeatures], list[str]]:
    """One domain of :func:`prepare`: its splits, its pre-trained extractor, its features per
    ``k`` (noised where ``opts["noise"]`` names it) and the notes to print."""
    splits, split_notes = assign_splits(
        dom.labels, dom.groups, dom.splits, needs_pretrain=trainable, pretrain_classes=held
    )
    notes = [f"{dom.name}: {n}" for n in split_notes]
    X_all, extractor, how = _pretrain_domain(
        dom, modality, raws, splits, opts["seed"], opts["progress"], opts["cache"]
    )
    notes += how
    inputs = {s: X_all[splits == s] for s in ("train", "test", "unlabeled")}
    noise = opts["noise"]
    if noise is not None and noise["domain"] == dom.name:
        notes.append(_add_noise(inputs, noise["sigma"], dom.name, j))
    made = _features(dom, extractor, inputs, splits, layers, keep_inputs)
    return splits, extractor, made, notes


def load_domain(dom: Any, modality: Any, progress: bool) -> list[np.ndarray]:
    """Every sample of one domain decoded by its modality, a bad file named by its row.
    Shared: :mod:`clfusion.model.model` decodes the data it fits and learns the same way."""
    from tqdm.auto import tqdm

    pairs = list(zip(dom.items, dom.origins, strict=True))
    bar = tqdm(pairs, desc=f"load {dom.name}", disable=not progress, leave=False)
    return [load_raw(modality, item, origin) for item, origin in bar]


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


def _add_noise(inputs: dict[str, np.ndarray], sigma: float, name: str, index: int) -> str:
    """Add the run's seeded Gaussian noise to a domain's stream inputs, in place."""
    rng = np.random.default_rng([NOISE_SEED, index])
    for split, arr in inputs.items():
        inputs[split] = (arr + rng.normal(0.0, sigma, arr.shape)).astype(np.float32)
    n_noisy = sum(len(a) for a in inputs.values())
    return (
        f"{name}: Gaussian noise sigma={sigma:g} added to {n_noisy} train/test/unlabeled inputs "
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


def strategy_view(strategy: Any, prepared: Prepared, seed: int) -> list[DomainFeatures]:
    """The domains as ``strategy`` learns them: its ``layers``' frozen features, paired into
    fused observations for a ``fuses_domains`` strategy, the prepared inputs in place of the
    features for a ``uses_inputs`` one (``Strategy``'s docstring says what each receives).
    Hands such a strategy what it declared it needs, once, before the stream."""
    domains = prepared.domains(int(strategy.layers))
    if capabilities.has(strategy, "uses_inputs"):
        if any(not d.inputs for d in domains):
            raise UsageError(
                f"strategy {strategy.name!r} learns from the prepared inputs, which this run "
                "did not keep (prepare(..., keep_inputs=True))"
            )
        strategy.set_extractors({d.name: prepared.extractors[d.name] for d in domains})
        domains = [DomainFeatures(d.name, d.inputs, d.y, d.groups, d.classes) for d in domains]
    if capabilities.has(strategy, "fuses_domains"):
        strategy.set_fused_layout({d.name: int(d.X["train"].shape[1]) for d in domains})
        domains = pairing.fused_view(domains, seed)
    return domains


def run_seed(
    strategy: Any,
    prepared: Prepared,
    seed: int,
    *,
    n_experiences: int | None = None,
    batch_size: int = 32,
    run_info: dict | None = None,
    progress: bool = True,
    ssl: SSLConfig | None = None,
    checkpoint: Any = None,
    resumed: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Replay the stream once for ``seed`` and return that seed's measurements.

    The loop learns each experience of :func:`clfusion.experiment.stream.experiences` and calls the
    lifecycle hooks (:mod:`clfusion.core.hookspecs`); what a run measures is recorded by a
    :class:`clfusion.experiment.evaluation.Evaluator` registered on those hooks for this seed, and
    the
    results are assembled from it. ``run_info`` is what the hooks' ``run`` holds (``seed``
    added), except ``out``: the output folder, handed to the hooks as their own argument.

    With an active ``ssl`` protocol, the seed's labeled/unlabeled split is made here (not in
    :func:`prepare`, which all seeds share), and each experience's unlabeled rows are offered
    to ``strategy.partial_fit_unlabeled`` after all its labeled batches, before
    ``end_experience``.

    Resuming (:mod:`clfusion.experiment.resume`): ``checkpoint(progress, strategy)`` is called after
    every experience with the seed's progress (:func:`seed_progress`); ``resumed``, such a
    progress with ``resumed["arrays"]`` the strategy's saved state, continues the seed after
    its last learned experience. The stream is replayed from its seed, the learned
    experiences skipped (their hooks are not called again), so the rest of the run sees
    exactly what an uninterrupted one would.
    """
    hook = registry.get_plugin_manager().hook
    domains, hidden = _seed_domains(strategy, prepared, seed, ssl)
    plan = experience_plan(domains, prepared.n_classes, n_experiences, seed)
    run = dict(run_info or {}, seed=seed)
    ctx = {"run": run, "out": run.pop("out", None), "strategy": strategy}
    ctx["params"] = strategy.get_params()
    routing = ssl.unlabeled if hidden else "pool"
    stream = experiences(domains, plan, seed, hidden=hidden, routing=routing)
    evaluator = Evaluator(run, domains, plan, prepared.n_classes, seed)
    ctx["resume"] = _restore(strategy, evaluator, resumed, checkpoint)
    with _registered(evaluator):
        ssl_rows = _replay(stream, len(plan), evaluator, ctx, batch_size, progress)
        hook.clfusion_after_stream(**ctx)
    result = evaluator.results()
    if hidden:
        result["ssl"] = ssl_seed_record(ssl, [d.name for d in domains], ssl_rows)
    hook.clfusion_after_run(results=result, **ctx)
    return result


def _seed_domains(
    strategy: Any, prepared: Prepared, seed: int, ssl: SSLConfig | None
) -> tuple[list[DomainFeatures], dict[str, np.ndarray]]:
    """The domains as this seed's ``strategy`` learns them, and per domain the hidden labels
    of its unlabeled pool (empty without an active ``ssl`` protocol)."""
    domains = strategy_view(strategy, prepared, seed)
    if ssl is None or not ssl.active:
        return domains, {}
    domains, hidden_list = ssl_split(domains, ssl, seed)
    return domains, {d.name: h for d, h in zip(domains, hidden_list, strict=True)}


@contextmanager
def _registered(evaluator: Evaluator):
    """``evaluator`` registered on the lifecycle hooks for the duration of one seed."""
    pm = registry.get_plugin_manager()
    name = f"clfusion-evaluator-{id(evaluator)}"
    pm.register(evaluator, name=name)
    try:
        yield evaluator
    finally:
        pm.unregister(name=name)


def _replay(
    stream: Any, total: int, evaluator: Evaluator, ctx: dict, batch_size: int, progress: bool
) -> list[dict]:
    """The run loop: learn each experience between its lifecycle hooks; return per experience
    what its unlabeled rows gave (empty without a semi-supervised protocol)."""
    from tqdm.auto import tqdm

    hook = registry.get_plugin_manager().hook
    desc = f"{ctx['run'].get('strategy')} seed {ctx['run']['seed']}"
    done, ssl_rows, save = ctx.pop("resume")
    for exp in tqdm(stream, total=total, desc=desc, disable=not progress, leave=False):
        if exp.index < done:  # learned before the interruption: replayed, not relearned
            continue
        at = {**ctx, "experience": exp.as_dict(), "exp": exp}
        hook.clfusion_before_experience(**at)
        ssl_rows += _learn(ctx["strategy"], exp, batch_size)
        hook.clfusion_after_training_experience(**at)
        if save is not None:
            save(seed_progress(ctx["run"]["seed"], exp.index + 1, evaluator, ssl_rows, ctx))
        hook.clfusion_after_experience(metrics=evaluator.metrics(exp.index), **at)
    return ssl_rows


def seed_progress(
    seed: int, done: int, evaluator: Evaluator, ssl_rows: list[dict], ctx: dict
) -> dict[str, Any]:
    """One seed's progress after ``done`` experiences, as a checkpoint stores it (JSON)."""
    strategy = ctx["strategy"]
    return {
        "seed": seed,
        "done": done,
        "evaluator": evaluator.state(),
        "ssl_rows": ssl_rows,
        "strategy": strategy.resume_state(),
        "arrays": strategy.state_arrays(),
    }


def _restore(
    strategy: Any, evaluator: Evaluator, resumed: dict[str, Any] | None, checkpoint: Any
) -> tuple[int, list[dict], Any]:
    """``(experiences done, ssl rows so far, checkpoint callback)`` for :func:`_replay`, the
    strategy and the evaluator brought back to ``resumed`` first."""
    if not resumed or not resumed.get("done"):
        return 0, [], checkpoint
    strategy.load_state_arrays(resumed["arrays"])
    strategy.restore_resume_state(resumed.get("strategy") or {})
    evaluator.restore(resumed["evaluator"])
    return int(resumed["done"]), list(resumed.get("ssl_rows") or []), checkpoint


def _learn(strategy: Any, exp: Experience, batch_size: int) -> list[dict]:
    """One experience: its labeled rows in batches, then its routed unlabeled rows (whose
    outcome is returned as one record), then ``end_experience``."""
    for b in range(0, len(exp.y), batch_size):
        strategy.partial_fit(exp.X[b : b + batch_size], exp.y[b : b + batch_size], exp.domain)
    records = []
    if exp.unlabeled is not None:
        rows = np.arange(len(exp.unlabeled))
        counts = offer_unlabeled(
            strategy, exp.unlabeled, rows, exp.unlabeled_hidden, exp.domain, batch_size
        )
        records.append({"index": exp.index, "domain": exp.domain, **counts})
    strategy.end_experience(exp.domain)
    return records


def summarise(
    strategy_name: str, benchmark: str, params: dict, per_seed: list[dict], prepared: Prepared
) -> dict:
    """Aggregate per-seed results into results.json's shape (mean and std over seeds)."""
    domains = list(per_seed[0]["A_T"])
    return {
        "strategy": strategy_name,
        "params": params,
        "benchmark": benchmark,
        "seeds": [r["seed"] for r in per_seed],
        "classes": prepared.source.classes,
        "domains": domains,
        "A_D": metrics.mean_std([r["A_D"] for r in per_seed]),
        "A_T": {d: metrics.mean_std([r["A_T"][d] for r in per_seed]) for d in domains},
        "a_t": {d: [r["a_t"][d] for r in per_seed] for d in domains},
        "final": {d: metrics.mean_std([r["final"][d] for r in per_seed]) for d in domains},
        "fused": metrics.mean_std([r["fused"] for r in per_seed]),
        "fused_a_t": {d: [r["fused_a_t"][d] for r in per_seed] for d in per_seed[0]["fused_a_t"]},
        "noise": prepared.noise,
        "pretrain_protocol": prepared.pretrain.get("protocol"),
        "pretrain_classes": prepared.pretrain.get("classes", []),
        "pretrain_overlap": prepared.pretrain.get("overlap"),
        "forgetting": metrics.mean_std([r["forgetting"] for r in per_seed]),
        "memory_bytes": int(max(r["memory_bytes"] for r in per_seed)),
        "seconds": metrics.mean_std([r["seconds"] for r in per_seed]),
        "prepare_seconds": prepared.seconds,
        "per_seed": per_seed,
        "notes": prepared.notes,
        "ssl": ssl_summary(per_seed),
    }
