"""Measure a saved model on real data with classes held out of training (docs/model.md).

For a benchmark, the last ``--unknown`` classes are removed from the data altogether (neither
pre-training nor learning sees them); the rest is split as ``bench --pretrain disjoint`` would
(held-out pre-training classes, train and test rows), a model is fitted on the train rows, saved
and loaded back, and its test rows of learned classes (known) and every row of the removed
classes (unknown) are classified. Writes JSON: per domain the accuracy on known rows, the AUROC
separating known from unknown rows of the p-value (``auroc``, the score the flag is made of)
and of the best class score (``auroc_best_score``), the unknown flag's rate on each, and the
per-sample latency from raw sample to class; the bundle's size in all and per class-domain.
``fused``: the same for observations of every domain at once (a grasp's trial in both
domains; for av-digits, whose domains share no group, the i-th row of a class in one domain
with the i-th of the same class in the other, cycling the shorter), judged by
``Model.observation_unknown``.

``--held-out DIR`` (av-digits only) adds real rows outside the vendored subset, read from the
project's shared data folder: MNIST-5k images and FSDD recordings not vendored, of the learned
classes (known), of the removed classes (unknown) and of the pre-training-only classes.
``--unknown-classes`` names the removed classes (default: the last ``--unknown``).

    python tools/measure_model.py --benchmark av-digits --out perf/model-av-digits.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def _without(source, unknown: list[str]):
    """The source without the rows of ``unknown`` classes (labels re-indexed), and per domain
    those rows' items."""
    keep = [c for c in source.classes if c not in unknown]
    index = {source.classes.index(c): i for i, c in enumerate(keep)}
    domains, held = [], {}
    for d in source.domains:
        mask = np.array([int(lab) in index for lab in d.labels])
        held[d.name] = [d.items[i] for i in np.flatnonzero(~mask)]
        rows = np.flatnonzero(mask)
        domains.append(
            replace(
                d,
                items=[d.items[i] for i in rows],
                labels=np.array([index[int(d.labels[i])] for i in rows]),
                groups=d.groups[rows],
                splits=d.splits[rows],
                origins=[d.origins[i] for i in rows],
            )
        )
    return replace(source, classes=keep, domains=domains), held


def _declare_splits(source) -> None:
    """Fix every row's split as ``bench`` carves it, so fit leaves the test rows out."""
    from clfusion.core import capabilities, registry
    from clfusion.experiment.prepare import source_pretrain_plan
    from clfusion.experiment.stream import assign_splits

    plan = source_pretrain_plan(source, "disjoint", True)
    for d in source.domains:
        trainable = capabilities.has(registry.lookup("modalities", d.modality), "trainable")
        d.splits, _ = assign_splits(
            d.labels, d.groups, d.splits, needs_pretrain=trainable, pretrain_classes=plan.classes
        )


def _raw(modality, item):
    return item if isinstance(item, np.ndarray) else modality.load(Path(item))


def _rates(model, kscores: dict, nscores: dict, domain: str | None = None) -> dict:
    """AUROC of the p-value and of the best score, and the flag's rates, from per-domain
    score matrices of known and unknown rows (one domain, or all fused when ``domain`` is
    None: observation ``i`` is row ``i`` of every domain)."""
    from sklearn.metrics import roc_auc_score

    def judge(scores: dict) -> tuple[np.ndarray, np.ndarray]:
        if domain is not None:
            s = scores[domain]
            return model.known_pvalue(domain, s), s.max(axis=1)
        n = len(next(iter(scores.values())))
        p = [model.observation_unknown({d: s[i : i + 1] for d, s in scores.items()})[0]
             for i in range(n)]  # fmt: skip
        return np.array(p), np.full(n, np.nan)

    kp, kbest = judge(kscores)
    np_, nbest = judge(nscores)
    truth = np.r_[np.zeros(len(kp)), np.ones(len(np_))]
    out = {
        "known_rows": len(kp),
        "unknown_rows": len(np_),
        "auroc": float(roc_auc_score(truth, -np.r_[kp, np_])),
        "unknown_rate_known": float(np.mean(kp < model.alpha)),
        "unknown_rate_unknown": float(np.mean(np_ < model.alpha)),
    }
    if domain is not None:
        out["auroc_best_score"] = float(roc_auc_score(truth, -np.r_[kbest, nbest]))
    return out


def _pairs(labels: dict, groups: dict) -> dict[str, np.ndarray]:
    """Per domain the row of each observation: rows of one group across the domains where
    every domain has one row per group, else the i-th row of a class in every domain
    (cycling the shorter)."""
    names = list(labels)
    keyed = [dict(zip(groups[d], range(len(groups[d])), strict=True)) for d in names]
    one_each = all(len(k) == len(groups[d]) for k, d in zip(keyed, names, strict=True))
    common = set(keyed[0]).intersection(*keyed[1:]) - {"", None}
    if one_each and common:
        order = sorted(common, key=str)
        return {d: np.array([k[g] for g in order]) for k, d in zip(keyed, names, strict=True)}
    out: dict[str, list[int]] = {d: [] for d in names}
    for c in sorted(set(labels[names[0]]).intersection(*(labels[d] for d in names[1:]))):
        rows = {d: np.flatnonzero(np.asarray(labels[d]) == c) for d in names}
        for i in range(max(len(r) for r in rows.values())):
            for d in names:
                out[d].append(int(rows[d][i % len(rows[d])]))
    return {d: np.array(v, dtype=np.int64) for d, v in out.items()}


def _fused(model, known: dict, novel: dict) -> dict:
    """:func:`_rates` of observations paired by :func:`_pairs` from per-domain
    ``(scores, labels, groups)``."""
    kp = _pairs({d: v[1] for d, v in known.items()}, {d: v[2] for d, v in known.items()})
    np_ = _pairs({d: v[1] for d, v in novel.items()}, {d: v[2] for d, v in novel.items()})
    return _rates(
        model,
        {d: known[d][0][kp[d]] for d in known},
        {d: novel[d][0][np_[d]] for d in novel},
    )


def measure(
    benchmark: str,
    n_unknown: int,
    quantile: float,
    latency_rows: int = 30,
    unknown: list[str] | None = None,
    held_out: Path | None = None,
    cache: Path | None = None,
) -> dict:
    """Fit without the ``unknown`` classes, save, load back, and measure (module docstring)."""
    from clfusion.core import registry

    source = registry.lookup("benchmarks", benchmark).build(None)
    unknown = unknown or source.classes[-n_unknown:]
    known_source, held = _without(source, unknown)
    _declare_splits(known_source)
    model, result = _fit_saved(known_source, quantile, cache)
    result = {"benchmark": benchmark, "unknown_classes": unknown, **result}
    known_all, novel_all = {}, {}
    for d in known_source.domains:
        known_all[d.name], novel_all[d.name], entry = _domain(
            model, source, known_source, d, held[d.name], unknown, latency_rows
        )
        result["domains"][d.name] = entry
    result["fused"] = _fused(model, known_all, novel_all)
    if held_out is not None:
        result["held_out"] = held_out_rates(model, held_out, unknown)
    class_domains = sum(len(model.calibration.get(d, {})) for d in result["domains"])
    result["class_domains"] = class_domains
    result["bundle_bytes_per_class_domain"] = result["bundle_bytes"] / max(class_domains, 1)
    return result


def _fit_saved(known_source, quantile: float, cache: Path | None):
    """The exfecam model of ``known_source``, saved and loaded back, with what the result
    says of it: sizes, fit time, classes."""
    from clfusion import Model

    start = time.perf_counter()
    model = Model.fit_source(
        "exfecam",
        known_source,
        pretrain_protocol="disjoint",
        unknown_quantile=quantile,
        cache=cache,
    )
    fit_seconds = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        path = model.save(Path(tmp) / "model")
        size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
        extractor_bytes = sum(f.stat().st_size for f in path.rglob("extractor.safetensors"))
        model = Model.load(path)
    return model, {
        "unknown_quantile": quantile,
        "pretrain_only_classes": model.pretrain_classes,
        "learned_classes": sorted(
            {model.classes[int(c)] for c in model.strategy.classes_}, key=model.classes.index
        ),
        "fit_seconds": fit_seconds,
        "bundle_bytes": size,
        "extractor_bytes": extractor_bytes,
        "domains": {},
    }


def _domain(model, source, known_source, d, novel_items, unknown, latency_rows: int):
    """One domain's known and never-seen ``(scores, labels, groups)`` and its result entry."""
    from clfusion.core import registry
    from clfusion.model.calibration import SCALES, choose_scale

    modality = registry.lookup("modalities", d.modality)
    test = np.flatnonzero(d.splits == "test")
    names, _, _, kscores = model.classify(d.name, [_raw(modality, d.items[i]) for i in test])
    _, _, _, nscores = model.classify(d.name, [_raw(modality, item) for item in novel_items])
    truth = [known_source.classes[int(d.labels[i])] for i in test]
    whole = next(x for x in source.domains if x.name == d.name)
    novel_rows = [i for i, lab in enumerate(whole.labels) if source.classes[lab] in unknown]
    known = (kscores, truth, [str(d.groups[i]) for i in test])
    novel = (
        nscores,
        [source.classes[whole.labels[i]] for i in novel_rows],
        [str(whole.groups[i]) for i in novel_rows],
    )
    evidence = model.scale_evidence.get(d.name)
    entry = {
        "modality": d.modality,
        "accuracy_known": 100.0 * float(np.mean(np.array(names) == np.array(truth))),
        **_rates(model, {d.name: kscores}, {d.name: nscores}, d.name),
        "scale": SCALES[0] if choose_scale(evidence) else SCALES[1],
        "scale_evidence": None if evidence is None else [float(v) for v in evidence],
        "latency_ms_median": _latency(model, modality, d, test[:latency_rows]),
        "latency_includes_file_decoding": not isinstance(d.items[0], np.ndarray),
    }
    return known, novel, entry


def _latency(model, modality, d, rows) -> float:
    """Median milliseconds of ``Model.classify`` on one raw sample (load to class)."""
    times = []
    for item in [d.items[i] for i in rows]:
        t0 = time.perf_counter()
        model.classify(d.name, [_raw(modality, item)])
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times))


def _held_rows(shared: Path, vendored: set[str]) -> dict[str, list[tuple[Path | np.ndarray, str]]]:
    """Per domain ``(raw or file, class)`` of real rows outside the vendored av-digits subset:
    60 MNIST-5k images per digit (seeded draw) and every third FSDD take (by take number)."""
    rng = np.random.default_rng(1)
    table = np.loadtxt(shared / "mnist5k" / "mnist_5k.csv.gz", delimiter=",", dtype=np.int64)
    vision = []
    for digit in range(10):
        rows = [
            int(i)
            for i in np.flatnonzero(table[:, -1] == digit)
            if f"vision/{digit}_{i}.png" not in vendored
        ]
        for i in rng.permutation(rows)[:60]:
            vision.append((table[i, :-1].reshape(28, 28).astype(np.uint8), str(digit)))
    audio = []
    for f in sorted((shared / "fsdd" / "recordings").glob("*.wav")):
        digit, _, take = f.stem.split("_")
        # vendored as FLAC, kept under its own stem
        if f"audio/{f.stem}.flac" not in vendored and int(take) % 3 == 0:
            audio.append((f, digit))
    if not vision or not audio:  # av-digits vendors the whole MNIST-5k subset and FSDD
        raise SystemExit(
            f"--held-out: {shared} has no rows outside the vendored av-digits "
            f"({len(vision)} images, {len(audio)} recordings): nothing to hold out"
        )
    return {"vision": vision, "audio": audio}


def held_out_rates(model, shared: Path, unknown: list[str]) -> dict:
    """:func:`_rates` on real av-digits rows the repository does not hold (:func:`_held_rows`):
    learned classes are known; the removed classes, and apart the pre-training-only classes,
    are never-seen."""
    import csv

    from clfusion_benchmarks.av_digits import data_dir

    from clfusion.core import registry

    with open(data_dir() / "manifest.csv", newline="") as fh:
        vendored = {r["path"] for r in csv.DictReader(fh)}
    rows = _held_rows(shared, vendored)
    learned = set(model.learned_classes)
    out: dict = {"source": str(shared), "domains": {}}
    scored = {}
    for name, items in rows.items():
        modality = registry.lookup("modalities", model.domains[name].modality)
        raws = [_raw(modality, it) for it, _ in items]
        labels = np.array([c for _, c in items])
        _, _, _, scores = model.classify(name, raws)
        scored[name] = (scores, labels)
        known = np.isin(labels, sorted(learned))
        entry = _rates(model, {name: scores[known]}, {name: scores[np.isin(labels, unknown)]}, name)
        pre = np.isin(labels, model.pretrain_classes)
        entry["pretrain_only"] = _rates(model, {name: scores[known]}, {name: scores[pre]}, name)
        out["domains"][name] = entry
    fused_known = {d: (s[np.isin(y, sorted(learned))], y[np.isin(y, sorted(learned))], None)
                   for d, (s, y) in scored.items()}  # fmt: skip
    fused_novel = {d: (s[np.isin(y, unknown)], y[np.isin(y, unknown)], None)
                   for d, (s, y) in scored.items()}  # fmt: skip
    for v in (fused_known, fused_novel):
        for d, (s, y, _) in v.items():
            v[d] = (s, list(y), [""] * len(y))
    out["fused"] = _fused(model, fused_known, fused_novel)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--benchmark", default="av-digits")
    parser.add_argument("--unknown", type=int, default=2, help="classes held out entirely")
    parser.add_argument("--unknown-quantile", type=float, default=0.95)
    parser.add_argument("--unknown-classes", default="", help="comma-separated classes to remove")
    parser.add_argument("--held-out", type=Path, default=None, help="shared data folder")
    parser.add_argument("--cache", type=Path, default=None, help="extractor cache folder")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    named = [c for c in args.unknown_classes.split(",") if c]
    result = measure(
        args.benchmark,
        args.unknown,
        args.unknown_quantile,
        unknown=named,
        held_out=args.held_out,
        cache=args.cache,
    )
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
