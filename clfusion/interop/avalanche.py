"""Interoperability with Avalanche (the optional extra ``clfusion[avalanche]``).

clfusion's own stream is plain numpy (:func:`clfusion.experiment.stream.experiences`) and nothing
on the
path of ``clfusion bench``, ``list`` or ``tune`` imports Avalanche. This module converts in both
directions, for code that lives in the Avalanche world:

* :func:`to_avalanche`: a clfusion stream (its prepared features and experience plan) as an
  Avalanche scenario, one train and one test experience per plan entry, each carrying its
  ``domain`` and ``classes_in_this_experience``;
* :func:`experience_of`: one experience's rows (what a clfusion strategy is handed) as a
  one-experience Avalanche stream item, so an Avalanche strategy trains on it through its own
  training loop (the ``av-*`` strategies, :mod:`clfusion_strategies.common.avalanche`);
* :func:`evaluate_on_avalanche`: a clfusion strategy learned and evaluated on an Avalanche
  benchmark (for instance one built from tensors with ``benchmark_from_datasets``), giving the
  accuracy matrix, a_t per domain and forgetting as :mod:`clfusion.experiment.metrics` defines them.

Avalanche is imported only here, through :func:`clfusion.interop.compat.import_avalanche`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from clfusion.core.errors import UsageError
from clfusion.experiment import metrics
from clfusion.experiment.stream import DomainFeatures, ExperienceInfo

#: the domain of an Avalanche experience that does not carry a ``domain`` attribute
DEFAULT_DOMAIN = "avalanche"


def require_avalanche() -> Any:
    """The ``avalanche`` package, or a one-line :class:`UsageError` saying how to install it."""
    from clfusion.interop.compat import import_avalanche

    try:
        return import_avalanche()
    except ImportError:
        raise UsageError(
            "the Avalanche interop needs avalanche-lib: pip install 'clfusion[avalanche]'"
        ) from None


def to_avalanche(prepared: Any, plan: list[ExperienceInfo], layers: int = 1) -> Any:
    """The stream of ``plan`` as an Avalanche ``CLScenario`` (``train_stream`` and
    ``test_stream``, one experience per plan entry with its ``domain`` and
    ``classes_in_this_experience``; datasets of ``(features, target)`` tensors with a
    ``targets`` attribute).

    ``prepared`` is a :class:`clfusion.experiment.prepare.Prepared` (its features for ``layers``) or
    the
    list of :class:`~clfusion.experiment.stream.DomainFeatures` the plan was made from."""
    require_avalanche()
    from avalanche.benchmarks.scenarios import benchmark_from_datasets

    domains = prepared if isinstance(prepared, list) else prepared.domains(layers)
    by_name = {d.name: d for d in domains}
    train = [_dataset(by_name[e.domain], "train", e.classes) for e in plan]
    test = [_dataset(by_name[e.domain], "test", e.classes) for e in plan]
    scenario = benchmark_from_datasets(train=train, test=test)
    for stream in (scenario.train_stream, scenario.test_stream):
        for exp, info in zip(stream, plan, strict=True):
            exp.domain = info.domain
            exp.classes_in_this_experience = info.classes
    return scenario


def _dataset(dom: DomainFeatures, split: str, classes: list[int]) -> Any:
    """One experience's rows of ``split`` as an Avalanche dataset with ``targets``."""
    import torch
    from avalanche.benchmarks.utils import DataAttribute, make_avalanche_dataset
    from torch.utils.data import TensorDataset

    mask = np.isin(dom.y[split], classes)
    X = torch.from_numpy(dom.X[split][mask])
    y = torch.from_numpy(dom.y[split][mask])
    return make_avalanche_dataset(
        TensorDataset(X, y), data_attributes=[DataAttribute(y.tolist(), "targets")]
    )


def experience_of(
    X: np.ndarray, y: np.ndarray, *, index: int, history: list[list[int]], outputs: int
) -> Any:
    """The rows ``X, y`` as the ``index``-th training experience of a class-incremental
    Avalanche stream, for an Avalanche strategy's ``train``.

    The dataset is Avalanche's task-aware tensor classification dataset (task label 0: no task
    identities), the one its own replay buffers build, so batches of rows and of a buffer
    collate together. ``history`` is the classes of every experience so far, this one last;
    ``classes_in_this_experience`` and ``current_experience`` come from it, and ``benchmark``
    carries the ``n_classes_per_exp`` and ``classes_order`` that iCaRL reads. The stream's
    future is unknown, so the classes not seen yet are counted as one last experience of the
    remaining ``outputs`` classes: iCaRL sizes its class means by their sum, which is then the
    head's fixed width whatever comes later."""
    from types import SimpleNamespace

    import torch

    require_avalanche()
    from avalanche.benchmarks.scenarios import benchmark_from_datasets
    from avalanche.benchmarks.utils.classification_dataset import (
        _make_taskaware_tensor_classification_dataset as tensor_dataset,
    )

    data = tensor_dataset(
        torch.as_tensor(X, dtype=torch.float32), torch.as_tensor(y, dtype=torch.long), task_labels=0
    )
    exp = benchmark_from_datasets(train=[data]).train_stream[0]
    seen = [c for classes in history for c in classes]
    rest = [c for c in range(outputs) if c not in set(seen)]
    exp.current_experience = index
    exp.classes_in_this_experience = list(history[-1])
    exp.benchmark = SimpleNamespace(
        n_classes_per_exp=[len(c) for c in history] + [len(rest)], classes_order=seen + rest
    )
    return exp


def arrays(dataset: Any) -> tuple[np.ndarray, np.ndarray]:
    """Features and integer targets of an Avalanche (or any indexable ``(x, y)``) dataset."""
    import torch

    if len(dataset) == 0:
        return np.zeros((0, 0), np.float32), np.zeros(0, np.int64)
    xs, ys = zip(*[(dataset[i][0], dataset[i][1]) for i in range(len(dataset))], strict=True)
    X = torch.stack([torch.as_tensor(x) for x in xs]).numpy()
    return X, np.asarray([int(y) for y in ys], dtype=np.int64)


def evaluate_on_avalanche(strategy: Any, benchmark: Any, batch_size: int = 32) -> dict[str, Any]:
    """Learn ``benchmark.train_stream`` experience by experience with a clfusion ``strategy``
    (batches in the dataset's order, then ``end_experience``), evaluating after each one on
    the test experiences seen so far (``test_stream``, position by position).

    An experience's domain is its ``domain`` attribute (set by :func:`to_avalanche`), else
    :data:`DEFAULT_DOMAIN`. Returns ``matrix`` (R[i][j], percent, ``None`` above the
    diagonal), ``a_t`` per domain, ``A_T``, ``A_D`` and ``forgetting``."""
    require_avalanche()
    train, test = list(benchmark.train_stream), list(benchmark.test_stream)
    if len(train) != len(test):
        raise UsageError(
            f"the benchmark has {len(train)} train and {len(test)} test experiences; "
            "evaluate_on_avalanche pairs them position by position"
        )
    tests = [arrays(exp.dataset) for exp in test]
    domains = [getattr(exp, "domain", None) or DEFAULT_DOMAIN for exp in train]
    matrix = np.full((len(train), len(train)), np.nan)
    a_t: dict[str, list[float]] = {d: [] for d in dict.fromkeys(domains)}
    for i, exp in enumerate(train):
        X, y = arrays(exp.dataset)
        for b in range(0, len(y), batch_size):
            strategy.partial_fit(X[b : b + batch_size], y[b : b + batch_size], domains[i])
        strategy.end_experience(domains[i])
        right = total = 0
        for j in range(i + 1):
            pred = strategy.predict(tests[j][0], domains[j])
            matrix[i, j] = metrics.accuracy(tests[j][1], pred)
            if domains[j] == domains[i]:
                right, total = right + int((pred == tests[j][1]).sum()), total + len(pred)
        a_t[domains[i]].append(100.0 * right / total if total else float("nan"))
    return _summary(matrix, a_t)


def _summary(matrix: np.ndarray, a_t: dict[str, list[float]]) -> dict[str, Any]:
    A_T = {d: float(np.mean(v)) for d, v in a_t.items()}
    forg = metrics.forgetting(matrix)
    return {
        "matrix": np.where(np.isnan(matrix), None, matrix).tolist(),
        "a_t": a_t,
        "A_T": A_T,
        "A_D": float(np.mean(list(A_T.values()))),
        "forgetting": float(np.mean(forg)) if len(forg) else 0.0,
    }
