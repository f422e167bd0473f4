"""The built-in evaluation plugin: what a run measures, kept outside the run loop.

As Avalanche's ``EvaluationPlugin`` sits beside its training template, :class:`Evaluator` is a
plugin on the lifecycle hooks of :mod:`clfusion.core.hookspecs`: after each experience is learned
(``clfusion_after_training_experience``) it predicts the test rows of every domain seen so far
and fills a row of the accuracy matrix, the domain's a_t and, from the second domain on, the
fused accuracy on the classes every domain seen has learned (``fused_a_t``); after the stream
(``clfusion_after_stream``) it measures the final and fused accuracies and the strategy's
memory. The runner registers one per seed and assembles the results from what it recorded
(:meth:`Evaluator.results`). Definitions of the metrics: :mod:`clfusion.experiment.metrics`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from clfusion.core import capabilities
from clfusion.core.hookspecs import hookimpl
from clfusion.experiment import fusion, metrics, pairing
from clfusion.experiment.stream import DomainFeatures, Experience, ExperienceInfo


class Evaluator:
    """Measures one seed's run (``run``, the dict the hooks receive): the accuracy matrix,
    a_t, A_T, A_D, forgetting, final, fused and fused_a_t accuracy, memory and seconds."""

    def __init__(
        self,
        run: dict,
        domains: list[DomainFeatures],
        plan: list[ExperienceInfo],
        n_classes: int,
        seed: int,
        hook: Any = None,
    ) -> None:
        self.run, self.plan, self.n_classes, self.seed = run, plan, n_classes, seed
        #: the hook relay of the experiment's plugin manager it reports prediction batches on
        self.hook = hook
        self.domains = {d.name: d for d in domains}
        self.matrix = np.full((len(plan), len(plan)), np.nan)
        self.a_t: dict[str, list[float]] = {d.name: [] for d in domains}
        # after each experience of a later domain: fused accuracy over the domains learned so
        # far, on the classes every one of them has learned (the paper's noise figure)
        later = list(dict.fromkeys(e.domain for e in plan))[1:]
        self.fused_a_t: dict[str, list[float]] = {name: [] for name in later}
        self.final: dict[str, float] = {}
        self.fused = float("nan")
        self.memory_bytes = 0
        self.start: float | None = None
        self.seconds = 0.0

    def state(self) -> dict[str, Any]:
        """What it has measured so far, as JSON (NaN as ``None``): a checkpoint's share
        (:mod:`clfusion.experiment.resume`), with the stream seconds elapsed."""
        elapsed = time.perf_counter() - self.start if self.start is not None else 0.0
        matrix = np.where(np.isnan(self.matrix), None, self.matrix).tolist()
        return {"matrix": matrix, "a_t": self.a_t, "fused_a_t": self.fused_a_t, "seconds": elapsed}

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state`: the stream clock resumes at the elapsed seconds."""
        self.matrix = np.array(state["matrix"], dtype=float)
        self.a_t = {k: [np.nan if v is None else v for v in vs] for k, vs in state["a_t"].items()}
        self.fused_a_t = {
            k: [np.nan if v is None else v for v in vs] for k, vs in state["fused_a_t"].items()
        }
        self.start = time.perf_counter() - float(state["seconds"])

    def _report_batch(self, **kwargs: Any) -> None:
        """``clfusion_after_predict_batch`` on the experiment's hooks (none: nobody listens)."""
        if self.hook is not None:
            self.hook.clfusion_after_predict_batch(**kwargs)

    @hookimpl
    def clfusion_before_experience(self, run: dict) -> None:
        if self.start is None:
            self.start = time.perf_counter()

    @hookimpl
    def clfusion_after_training_experience(
        self, run: dict, experience: dict, exp: Experience, strategy: Any, out: Any, params: dict
    ) -> None:
        for name, rows in exp.test.items():
            y_pred = strategy.predict(rows.X, name)
            self._report_batch(
                run=run, experience=experience, domain=name, y_true=rows.y, y_pred=y_pred,
                strategy=strategy, out=out, params=params,
            )  # fmt: skip
            for e in rows.experiences:
                sel = np.isin(rows.y, e.classes)
                self.matrix[exp.index, e.index] = metrics.accuracy(rows.y[sel], y_pred[sel])
            if name == exp.domain:
                self.a_t[name].append(metrics.accuracy(rows.y, y_pred))
        if exp.domain in self.fused_a_t:
            learned = [
                {c for e in rows.experiences for c in e.classes} for rows in exp.test.values()
            ]
            so_far = [self.domains[name] for name in exp.test]
            self.fused_a_t[exp.domain].append(
                fused_accuracy(
                    strategy, so_far, self.n_classes, self.seed, set.intersection(*learned)
                )
            )

    @hookimpl
    def clfusion_after_stream(self, run: dict, strategy: Any) -> None:
        self.seconds = time.perf_counter() - (self.start or time.perf_counter())
        self.final = {
            name: metrics.accuracy(d.y["test"], strategy.predict(d.X["test"], name))
            for name, d in self.domains.items()
        }
        self.fused = fused_accuracy(
            strategy, list(self.domains.values()), self.n_classes, self.seed
        )
        self.memory_bytes = int(strategy.memory_bytes())

    def metrics(self, index: int) -> dict[str, Any]:
        """What ``clfusion_after_experience`` receives for experience ``index``."""
        domain = self.plan[index].domain
        return {
            "a_t": self.a_t[domain][-1],
            "accuracy_row": self.matrix[index, : index + 1].tolist(),
        }

    def results(self) -> dict[str, Any]:
        """One seed's results (results.json's ``per_seed`` entry, without ``ssl``)."""
        A_T = {name: float(np.mean(v)) for name, v in self.a_t.items()}
        forg = metrics.forgetting(self.matrix)
        return {
            "seed": self.seed,
            "plan": [vars(e) for e in self.plan],
            "a_t": self.a_t,
            "A_T": A_T,
            "A_D": float(np.mean(list(A_T.values()))),
            "matrix": np.where(np.isnan(self.matrix), None, self.matrix).tolist(),
            "forgetting": float(np.mean(forg)) if len(forg) else 0.0,
            "final": self.final,
            "fused": self.fused,
            "fused_a_t": self.fused_a_t,
            "memory_bytes": self.memory_bytes,
            "seconds": self.seconds,
        }


def fused_accuracy(
    strategy: Any,
    domains: list[DomainFeatures],
    n_classes: int,
    seed: int,
    classes: set[int] | None = None,
) -> float:
    """Accuracy when every observation is seen by all ``domains`` and their class scores are
    fused (:func:`clfusion.experiment.fusion.fuse`, the rule ``predict`` and ROS use too), on
    the observations of :func:`fused_predictions`. ``classes`` keeps only the observations of
    those classes (all when ``None``); the pairing is drawn the same way either way.

    A ``fuses_domains`` strategy already holds these observations as its test rows (the last
    domain's entry, whose learned classes are the widest): it is scored on them directly."""
    if len(domains) < 2:
        return float("nan")
    if capabilities.has(strategy, "fuses_domains"):
        last = domains[-1]
        keep = np.isin(last.y["test"], sorted(classes if classes is not None else last.classes))
        if not keep.any():
            return float("nan")
        return metrics.accuracy(
            last.y["test"][keep], strategy.predict(last.X["test"][keep], last.name)
        )
    pred, truth = fused_predictions(strategy, domains, n_classes, seed, classes)
    return metrics.accuracy(truth, pred) if len(truth) else float("nan")


def fused_predictions(
    strategy: Any,
    domains: list[DomainFeatures],
    n_classes: int,
    seed: int,
    classes: set[int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The fused prediction and the class of every test observation of ``domains``: the
    rows of each group shared by all domains (in sorted group order), else each class's test
    rows paired across domains by the seed (the shorter side cycled; in the order of
    :func:`clfusion.experiment.pairing.by_class`). ``classes`` as in :func:`fused_accuracy`."""
    scores = [strategy.decision_function(d.X["test"], d.name) for d in domains]
    shared = pairing.shared_groups([d.groups["test"] for d in domains])
    if shared:
        rows, members, truth = _by_group(domains, shared, classes)
    else:
        rows, members, truth = _by_class(domains, n_classes, seed, classes)
    if not len(truth):
        return np.zeros(0, dtype=np.int64), truth
    fused = fusion.fuse([s[r] for s, r in zip(scores, rows, strict=True)], members)
    return strategy.classes_[np.argmax(fused, axis=1)], truth


def _by_group(
    domains: list[DomainFeatures], shared: list[str], classes: set[int] | None
) -> tuple[list[np.ndarray], list[np.ndarray] | None, np.ndarray]:
    """One observation per shared group (of ``classes``): every domain's rows of it."""
    kept = []
    for g in shared:
        label = int(domains[0].y["test"][domains[0].groups["test"] == g][0])
        if classes is None or label in classes:
            kept.append((g, label))
    index = {g: k for k, (g, _) in enumerate(kept)}
    rows, members = [], []
    for d in domains:
        mine = np.flatnonzero(np.isin(d.groups["test"], list(index)))
        rows.append(mine)
        members.append(np.array([index[g] for g in d.groups["test"][mine]], dtype=np.int64))
    return rows, members, np.array([label for _, label in kept], dtype=np.int64)


def _by_class(
    domains: list[DomainFeatures], n_classes: int, seed: int, classes: set[int] | None
) -> tuple[list[np.ndarray], None, np.ndarray]:
    """Each class's test rows paired across domains by the seed: row ``r`` of every domain's
    selection is observation ``r``."""
    pairs = pairing.by_class(
        [d.y["test"] for d in domains], range(n_classes), pairing.split_rng(seed, "test")
    )
    keep = np.ones(len(pairs.y), bool) if classes is None else np.isin(pairs.y, list(classes))
    return [i[keep] for i in pairs.index], None, pairs.y[keep]
