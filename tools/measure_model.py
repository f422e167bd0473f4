"""Measure a saved model on real data with classes held out of training (docs/model.md).

For a benchmark, the last ``--unknown`` classes are removed from the data altogether (neither
pre-training nor learning sees them); the rest is split as ``bench --pretrain disjoint`` would
(held-out pre-training classes, train and test rows), a model is fitted on the train rows, saved
and loaded back, and its test rows of learned classes (known) and every row of the removed
classes (unknown) are classified. Writes JSON: per domain the accuracy on known rows, the AUROC
of the best score separating known from unknown rows, the unknown flag's rate on each, and the
per-sample latency from raw sample to class; the bundle's size in all and per class-domain.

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


def measure(benchmark: str, n_unknown: int, quantile: float, latency_rows: int = 30) -> dict:
    from sklearn.metrics import roc_auc_score

    from clfusion import Model
    from clfusion.core import registry

    source = registry.lookup("benchmarks", benchmark).build(None)
    unknown = source.classes[-n_unknown:]
    known_source, held = _without(source, unknown)
    _declare_splits(known_source)
    start = time.perf_counter()
    model = Model.fit_source(
        "exfecam", known_source, pretrain_protocol="disjoint", unknown_quantile=quantile
    )
    fit_seconds = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        path = model.save(Path(tmp) / "model")
        size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
        extractor_bytes = sum(f.stat().st_size for f in path.rglob("extractor.safetensors"))
        model = Model.load(path)
    result = {
        "benchmark": benchmark,
        "unknown_classes": unknown,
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
    class_domains = 0
    for d in known_source.domains:
        modality = registry.lookup("modalities", d.modality)
        test = np.flatnonzero(d.splits == "test")
        known_raw = [_raw(modality, d.items[i]) for i in test]
        novel_raw = [_raw(modality, item) for item in held[d.name]]
        names, kscore, kflag, _ = model.classify(d.name, known_raw)
        _, nscore, nflag, _ = model.classify(d.name, novel_raw)
        truth = [known_source.classes[int(d.labels[i])] for i in test]
        is_novel = np.r_[np.zeros(len(kscore)), np.ones(len(nscore))]
        times = []
        for item in [d.items[i] for i in test[:latency_rows]]:
            t0 = time.perf_counter()
            model.classify(d.name, [_raw(modality, item)])
            times.append(time.perf_counter() - t0)
        class_domains += len(model.cuts.get(d.name, {}))
        result["domains"][d.name] = {
            "modality": d.modality,
            "known_rows": len(kscore),
            "unknown_rows": len(nscore),
            "accuracy_known": 100.0 * float(np.mean(np.array(names) == np.array(truth))),
            "auroc": float(roc_auc_score(is_novel, -np.r_[kscore, nscore])),
            "unknown_rate_known": float(np.mean(kflag)),
            "unknown_rate_unknown": float(np.mean(nflag)),
            "latency_ms_median": 1000.0 * float(np.median(times)),
            "latency_includes_file_decoding": not isinstance(d.items[0], np.ndarray),
        }
    result["class_domains"] = class_domains
    result["bundle_bytes_per_class_domain"] = size / max(class_domains, 1)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--benchmark", default="av-digits")
    parser.add_argument("--unknown", type=int, default=2, help="classes held out entirely")
    parser.add_argument("--unknown-quantile", type=float, default=0.95)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    result = measure(args.benchmark, args.unknown, args.unknown_quantile)
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
