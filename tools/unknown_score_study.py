"""Would another unknown score, on the library's own features, flag never-seen digits better?

docs/model.md ("Unknown objects") falls short of AUROC 0.95 per av-digits domain with exfecam's
own best class score on its default 2 blocks. ``tools/extractor_study.py`` changed the
extractor's pre-training; this study keeps the library's extractors (its objectives, pre-trained
from seeds 0, 1 and 2; seed 0 is the library's) and the measurement of ``tools/measure_model.py``
(8 and 9 removed from the data, the split of ``bench --pretrain disjoint``) and changes only the
score computed from the learned classes' training rows' features:

* ``exfecam-kK``: exfecam (defaults) on the last K blocks (the library uses 2);
* ``sum-z-kK``: exfecam on each of the last K blocks alone, each block's class scores
  standardised by the median and spread of its training rows' own-class scores, then summed
  (per-layer scores in the manner of Lee et al. 2018, with equal weights: no outlier rows to
  fit weights on);
* ``tied-l2-kK``: one covariance shared by the classes (Ledoit-Wolf), on L2-normalised
  features of the last K blocks (Lee et al. 2018's tied Gaussian);
* ``exfecam-l2-kK``: exfecam on L2-normalised features (Mahalanobis++, Mueller and Hein 2025).

Per candidate, domain and seed: the AUROC of the best class score (known test rows against
every row of 8 and 9), the same on the real rows outside the repository that
``measure_model --held-out`` reads, known accuracy, and the class-held-out AUROC (each
training row scored out of sample by the model's calibration folds, against the same scores
without its own class's column: what ``clfusion.model.calibration.scale_evidence`` checks).
Only that last figure could choose a candidate without looking at 8 and 9.

    OMP_NUM_THREADS=1 python tools/unknown_score_study.py --held-out ../shared/data \\
        --out perf/unknown-score-study.json
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: a candidate: training features and labels (and block widths) -> a scorer of feature rows
Scorer = Callable[[np.ndarray], np.ndarray]


def _tail(X: np.ndarray, widths: np.ndarray, k: int) -> np.ndarray:
    """The last ``k`` blocks' features (widths[k-1] columns from the end)."""
    return X[:, X.shape[1] - int(widths[k - 1]) :]


def _block(X: np.ndarray, widths: np.ndarray, b: int) -> np.ndarray:
    """Block ``b`` counted from the last (0: the last block) alone."""
    end = X.shape[1] - (int(widths[b - 1]) if b else 0)
    return X[:, X.shape[1] - int(widths[b]) : end]


def _l2(X: np.ndarray) -> np.ndarray:
    return X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-12)


def _exfecam(X: np.ndarray, y: np.ndarray) -> Scorer:
    """exfecam with its defaults on one block (``layers=1``: ``X`` is already the slice)."""
    from clfusion.core import registry

    cls = registry.lookup("strategies", "exfecam")
    strategy = cls.from_params({**cls().get_params(), "layers": 1})
    for c in np.unique(y):
        strategy.partial_fit(X[y == c], y[y == c], "d")
    strategy.end_experience("d")
    return lambda Z: np.asarray(strategy.decision_function(Z, "d"), dtype=np.float64)


def _tied(X: np.ndarray, y: np.ndarray) -> Scorer:
    """Negative Mahalanobis distance to each class mean under one shared Ledoit-Wolf covariance."""
    from sklearn.covariance import LedoitWolf

    classes = np.unique(y)
    means = np.stack([X[y == c].mean(0) for c in classes])
    precision = LedoitWolf(assume_centered=True).fit(X - means[np.searchsorted(classes, y)])
    P = precision.get_precision()

    def score(Z: np.ndarray) -> np.ndarray:
        return np.stack([-np.einsum("ij,jk,ik->i", Z - m, P, Z - m) for m in means], axis=1)

    return score


def _summed(X: np.ndarray, y: np.ndarray, widths: np.ndarray, k: int) -> Scorer:
    """exfecam per block of the last ``k``, each standardised by its own-class training scores."""
    parts = []
    for b in range(k):
        score = _exfecam(_block(X, widths, b), y)
        own = score(_block(X, widths, b))[np.arange(len(y)), np.searchsorted(np.unique(y), y)]
        parts.append((b, score, float(np.median(own)), float(np.std(own)) + 1e-12))
    return lambda Z: sum((s(_block(Z, widths, b)) - m) / sd for b, s, m, sd in parts)


def candidate(name: str, widths: np.ndarray) -> Callable[[np.ndarray, np.ndarray], Scorer]:
    """The fitter of candidate ``name`` (module docstring) on full-width feature rows."""
    kind, _, k = name.rpartition("-k")
    blocks = len(widths) if k == "all" else int(k)
    if kind == "sum-z":
        return lambda X, y: _summed(X, y, widths, blocks)
    if kind not in ("exfecam", "exfecam-l2", "tied-l2"):
        raise ValueError(f"unknown candidate {name!r}")
    estimator = _tied if kind == "tied-l2" else _exfecam

    def view(X: np.ndarray) -> np.ndarray:
        part = _tail(X, widths, blocks)
        return _l2(part) if kind.endswith("l2") else part

    def fitted(X: np.ndarray, y: np.ndarray) -> Scorer:
        score = estimator(view(X), y)
        return lambda Z: score(view(Z))

    return fitted


def class_held_out(fit: Callable, X: np.ndarray, y: np.ndarray) -> float:
    """AUROC of the best score of each training row scored out of sample (the model's
    calibration folds) against the same with its own class's column removed (a learner that
    never saw it): :func:`clfusion.model.calibration.scale_evidence`'s check on raw scores."""
    from clfusion.model import calibration

    classes = np.unique(y)
    fold = calibration.folds(y)
    S = np.zeros((len(y), len(classes)))
    for f in range(calibration.CALIBRATION_FOLDS):
        S[fold == f] = fit(X[fold != f], y[fold != f])(X[fold == f])
    novel = S.copy()
    novel[np.arange(len(y)), np.searchsorted(classes, y)] = -np.inf
    return calibration.auroc(S.max(1), novel.max(1))


def _auroc(known: np.ndarray, novel: np.ndarray) -> float:
    """AUROC of the best class score: known rows against never-seen rows."""
    from clfusion.model import calibration

    return calibration.auroc(known.max(1), novel.max(1))


def evaluate(name: str, rows: dict) -> dict:
    """One candidate on one domain's rows (:func:`domain_rows`)."""
    fit = candidate(name, rows["widths"])
    score = fit(rows["train"], rows["train_y"])
    test = score(rows["test"])
    classes = np.unique(rows["train_y"])
    out = {
        "accuracy_known": 100.0 * float(np.mean(classes[test.argmax(1)] == rows["test_y"])),
        "auroc_best_score": _auroc(test, score(rows["novel"])),
        "class_held_out_auroc": class_held_out(fit, rows["train"], rows["train_y"]),
    }
    if "outside_known" in rows:
        out["outside_auroc_best_score"] = _auroc(
            score(rows["outside_known"]), score(rows["outside_novel"])
        )
    return out


def _model(seed: int, source):
    """The library's exfecam model of ``source``, its extractors pre-trained from ``seed``."""
    from extractor_study import _fit

    return _fit("library", seed, source, None)[0]


def domain_rows(model, source, held: dict, outside: dict | None) -> dict[str, dict]:
    """Per domain the features of every block: train rows and labels, known test rows and
    labels, rows of the removed classes, and (given) the known and removed rows outside."""
    from measure_model import _raw

    from clfusion.core import registry

    out = {}
    for d in source.domains:
        modality = registry.lookup("modalities", d.modality)
        part = model.domains[d.name]
        n = part.extractor.n_blocks

        def features(items, part=part, modality=modality, n=n):
            raws = [_raw(modality, it) for it in items]
            return part.features(raws, n, [""] * len(raws))

        train, test = np.flatnonzero(d.splits == "train"), np.flatnonzero(d.splits == "test")
        one = [_raw(modality, d.items[train[0]])]
        rows = {
            "widths": np.array([part.features(one, k, [""]).shape[1] for k in range(1, n + 1)]),
            "train": features([d.items[i] for i in train]), "train_y": d.labels[train],
            "test": features([d.items[i] for i in test]), "test_y": d.labels[test],
            "novel": features(held[d.name]),
        }  # fmt: skip
        if outside is not None:
            items, labels = outside[d.name]
            known = np.flatnonzero(np.isin(labels, sorted(model.learned_classes)))
            novel = np.flatnonzero(np.isin(labels, outside["unknown"]))
            rows["outside_known"] = features([items[i] for i in known])
            rows["outside_novel"] = features([items[i] for i in novel])
        out[d.name] = rows
    return out


def _sources(shared: Path | None):
    """The av-digits source without 8 and 9 (split as ``measure_model``), the removed rows'
    items per domain, and the outside rows per domain (``(items, labels)``) where asked."""
    from measure_model import _declare_splits, _held_rows, _without

    from clfusion.core import registry

    source = registry.lookup("benchmarks", "av-digits").build(None)
    unknown = source.classes[-2:]
    known, held = _without(source, unknown)
    _declare_splits(known)
    if shared is None:
        return known, held, None
    from clfusion_benchmarks.av_digits import data_dir

    with open(data_dir() / "manifest.csv", newline="") as fh:
        vendored = {r["path"] for r in csv.DictReader(fh)}
    outside: dict = {"unknown": unknown}
    for name, items in _held_rows(shared, vendored).items():
        outside[name] = ([it for it, _ in items], np.array([c for _, c in items]))
    return known, held, outside


def names(widths: np.ndarray) -> list[str]:
    """Every candidate for a domain of ``len(widths)`` blocks."""
    n = len(widths)
    out = [f"exfecam-k{k}" for k in range(1, n + 1)]
    out += [f"sum-z-k{k}" for k in range(2, n + 1)]
    return out + [f"{kind}-k{k}" for kind in ("exfecam-l2", "tied-l2") for k in (2, n)]


def summarise(per_seed: list[dict]) -> dict:
    """Means over seeds of each figure, with the AUROC's range and every seed's run."""
    keys = per_seed[0]["result"].keys()
    out: dict = {k: float(np.mean([r["result"][k] for r in per_seed])) for k in keys}
    aurocs = [r["result"]["auroc_best_score"] for r in per_seed]
    return {**out, "auroc_best_score_range": [min(aurocs), max(aurocs)], "per_seed": per_seed}


def _library_blocks() -> int:
    """The blocks exfecam's default score uses (its ``layers``)."""
    from clfusion.core import registry

    return int(registry.lookup("strategies", "exfecam")().get_params()["layers"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument("--seeds", default="0,1,2", help="pre-training seeds, comma-separated")
    parser.add_argument("--held-out", type=Path, default=None, help="shared data folder")
    parser.add_argument("--out", type=Path, default=Path("perf/unknown-score-study.json"))
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    source, held, outside = _sources(args.held_out)
    runs: dict[str, dict[str, list[dict]]] = {}
    for seed in (int(s) for s in args.seeds.split(",")):
        rows = domain_rows(_model(seed, source), source, held, outside)
        for domain, r in rows.items():
            for name in names(r["widths"]):
                result = evaluate(name, r)
                runs.setdefault(domain, {}).setdefault(name, []).append(
                    {"seed": seed, "result": result}
                )
                print(seed, domain, name, json.dumps(result), flush=True)
    study = {
        "threads": torch.get_num_threads(),
        "library_blocks": _library_blocks(),
        "domains": {d: {n: summarise(v) for n, v in c.items()} for d, c in runs.items()},
    }
    args.out.write_text(json.dumps(study, indent=2) + "\n")


if __name__ == "__main__":
    main()
