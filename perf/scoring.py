"""Scoring and learning cost of the Gaussian prototypes, each as a ratio measured in this
process: factored scoring against the direct formula, a same-flop float32 matrix product and
Avalanche's ``FeCAMClassifier.forward``; the online update against today's dense one."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np
from clfusion_strategies.common.prototypes import (
    PrototypeScorer,
    RunningMoments,
    definite_inverse_factor,
    mahalanobis,
    tukey,
)


def median_time(fn: Callable[[], object], repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def paired_ratio(fn: Callable[[], object], base: Callable[[], object], repeats: int) -> tuple:
    """Median of ``fn``'s time over ``base``'s, the two timed alternately (a neighbour's load
    then slows both alike), with the medians of each time."""
    ratios, ours, theirs = [], [], []
    for _ in range(repeats):
        a = median_time(fn, 1)
        b = median_time(base, 1)
        ratios.append(a / b)
        ours.append(a)
        theirs.append(b)
    return statistics.median(ratios), statistics.median(ours), statistics.median(theirs)


def synthetic(n: int, n_cls: int, dim: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Non-negative (ReLU-like) rows with a class structure, and their labels."""
    rng = np.random.default_rng(seed)
    centres = rng.gamma(2.0, 1.0, size=(n_cls, dim))
    y = rng.integers(0, n_cls, size=n)
    mixing = rng.normal(size=(dim, dim)) / np.sqrt(dim)
    X = np.abs(centres[y] + rng.normal(size=(n, dim)) @ mixing)
    return X, y


def class_model(X: np.ndarray, y: np.ndarray, n_cls: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Per class the Tukey mean and a definite covariance (the sample one, shrunk)."""
    Xt = tukey(X, 0.5)
    means = np.stack([Xt[y == c].mean(0) for c in range(n_cls)])
    covs = []
    for c in range(n_cls):
        cov = np.cov(Xt[y == c], rowvar=False)
        covs.append(cov + np.mean(np.diag(cov)) * np.eye(X.shape[1]))
    return means, covs


def scoring(n: int, n_cls: int, dim: int, repeats: int, avalanche_rows: int) -> dict:
    X, y = synthetic(n, n_cls, dim)
    means, covs = class_model(X, y, n_cls)
    scorer = PrototypeScorer(dtype=np.float32)
    for c in range(n_cls):
        scorer.set_factor("d", c, means[c], definite_inverse_factor(covs[c]))
    inverses = np.stack([scorer.inverse("d", c) for c in range(n_cls)])
    Xt = tukey(X, 0.5)
    ours = lambda: scorer.distances(Xt, "d")  # noqa: E731
    ours()  # stacks the factors once, as the first prediction after an experience does
    a = np.ascontiguousarray(Xt, dtype=np.float32)
    b = np.random.default_rng(1).normal(size=(dim, n_cls * dim)).astype(np.float32)
    row = {"N": n, "C": n_cls, "D": dim}
    # 2 N C D^2 flops, as ours
    row["vs_matmul"], row["ours_s"], row["matmul_s"] = paired_ratio(ours, lambda: a @ b, repeats)
    direct = lambda: mahalanobis(Xt, means, inverses)  # noqa: E731
    row["direct_over_ours"] = 1 / paired_ratio(ours, direct, max(1, repeats // 2))[0]
    got = ours()[0].argmin(1)
    row["same_predictions_as_direct"] = bool(
        (got == mahalanobis(Xt, means, inverses).argmin(1)).all()
    )
    row.update(avalanche(X[:avalanche_rows], means, covs, scorer, repeats))
    return row


def avalanche(X: np.ndarray, means: np.ndarray, covs: list, scorer, repeats: int) -> dict:
    """Avalanche 0.6's FeCAMClassifier.forward on the same rows and prototypes (its means are
    the Tukey means, its covariances ours; it pseudo-inverts them at every call)."""
    try:
        import importlib

        from clfusion.interop.compat import import_avalanche

        import_avalanche()
        fecam = importlib.import_module("avalanche.models.fecam")
    except Exception as exc:  # the test extra is not installed
        return {"avalanche": f"not measured ({type(exc).__name__})"}
    import torch

    clf = fecam.FeCAMClassifier()
    clf.class_means_dict = {c: torch.tensor(m, dtype=torch.float32) for c, m in enumerate(means)}
    clf.class_cov_dict = {c: torch.tensor(v, dtype=torch.float32) for c, v in enumerate(covs)}
    clf.max_class = len(means) - 1
    xt = torch.tensor(X, dtype=torch.float32)
    theirs = clf.forward(xt).numpy()
    Xt = tukey(X, 0.5)
    agree = float((theirs.argmax(1) == scorer.distances(Xt, "d")[0].argmin(1)).mean())
    avalanche_s = median_time(lambda: clf.forward(xt), 1)  # seconds a call: once is enough
    ours_s = median_time(lambda: scorer.distances(Xt, "d"), repeats)
    return {
        "avalanche_rows": len(X),
        "avalanche_s": avalanche_s,
        "ours_same_rows_s": ours_s,
        "prediction_agreement_with_avalanche": agree,
    }


def dense_update(n: int, mean: np.ndarray, m2: np.ndarray, X: np.ndarray) -> tuple:
    """The update before the thin forms (a dense float64 scatter), the baseline."""
    nb = len(X)
    mean_b = X.mean(0)
    centred = X - mean_b
    total = n + nb
    delta = mean_b - mean
    m2 = m2 + centred.T @ centred + np.outer(delta, delta) * (n * nb / total)
    return total, mean + delta * (nb / total), m2


def learning(rows: int, dim: int, batch: int, repeats: int) -> dict:
    """Rows per second of one class's online update, ours against the dense baseline."""
    X = synthetic(rows, 1, dim)[0]

    def ours() -> None:
        m = RunningMoments(dim)
        for start in range(0, rows, batch):
            m.update(X[start : start + batch])

    def dense() -> None:
        n, mean, m2 = 0, np.zeros(dim), np.zeros((dim, dim))
        for start in range(0, rows, batch):
            n, mean, m2 = dense_update(n, mean, m2, X[start : start + batch])

    ours_s, dense_s = median_time(ours, repeats), median_time(dense, repeats)
    return {
        "rows": rows,
        "D": dim,
        "batch": batch,
        "ours_rows_per_s": rows / ours_s,
        "dense_rows_per_s": rows / dense_s,
    }


def scoring_thin(n: int, n_cls: int, dim: int, rows_per_class: int, repeats: int) -> dict:
    """The case of the benchmarks: exFeCAM learned on fewer rows per class than a third of
    the dimensions keeps diagonal-plus-thin inverses; its predictions against the direct
    formula on the dense processed covariances and Avalanche's forward on the same ones."""
    from clfusion_strategies.exfecam import ExFeCAM

    X, y = synthetic(n + n_cls * rows_per_class, n_cls, dim)
    train = np.concatenate([np.flatnonzero(y == c)[:rows_per_class] for c in range(n_cls)])
    test = np.setdiff1d(np.arange(len(y)), train)[:n]
    model = ExFeCAM().partial_fit(X[train], y[train], "d")
    model.end_experience("d")
    protos = [model.prototype("d", c) for c in range(n_cls)]
    means = np.stack([m for m, _ in protos])
    inverses = np.stack([np.linalg.inv(c) for _, c in protos])
    Xt = tukey(X[test], 0.5)
    ours = lambda: model.scorer_.distances(Xt, "d")  # noqa: E731
    ours()
    direct = lambda: mahalanobis(Xt, means, inverses)  # noqa: E731
    row = {"N": len(test), "C": n_cls, "D": dim, "rows_per_class": rows_per_class}
    row["direct_over_ours"] = 1 / paired_ratio(ours, direct, max(1, repeats // 2))[0]
    row["same_predictions_as_direct"] = bool((ours()[0].argmin(1) == direct().argmin(1)).all())
    row.update(avalanche(X[test], means, [c for _, c in protos], model.scorer_, repeats))
    return row


def bytes_per_class(dim: int, rows_per_class: int) -> dict:
    """Bytes an exFeCAM class keeps, at ``dim`` and rows per class: ``saved`` (its state,
    what ``save`` writes: the moments and means) and ``held`` (``memory_bytes`` after a
    prediction: the state and the scorer's float32 factors, held once in the stacked copy)."""
    from clfusion_strategies.exfecam import ExFeCAM

    n_cls = 2
    X, y = synthetic(n_cls * rows_per_class * 3, n_cls, dim)
    take = np.concatenate([np.flatnonzero(y == c)[:rows_per_class] for c in range(n_cls)])
    model = ExFeCAM().partial_fit(X[take], y[take], "d")
    model.end_experience("d")
    model.scorer_.distances(tukey(X[:2], 0.5), "d")
    saved = sum(a.nbytes for a in model.state_arrays().values())
    return {"saved": saved / n_cls, "held": model.memory_bytes() / n_cls}
