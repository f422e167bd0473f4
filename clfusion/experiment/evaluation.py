"""The built-in evaluation plugin: what a run measures, kept outside the run loop.

As Avalanche's ``EvaluationPlugin`` sits beside its training template, :class:`Evaluator` is a
plugin on the lifecycle hooks of :mod:`clfusion.core.hookspecs`: after each experience is learned
(``clfusion_after_training_experience``) it predicts the test rows of every domain seen so far
and fills a row of the accuracy matrix, the domain's a_t and, from the second domain on, the
fused accuracy on the classes every domain seen has learned (``fused_a_t``); after the stream
(``clfusion_after_stream``) it measures the final and fused accuracies and the strategy's
memory. Before each experience after a domain's first it also scores that experience's test
rows, still unlearned (the ``before`` accuracies forward transfer needs), and after the stream
it keeps each domain's final predictions. The runner registers one per seed and assembles the
results from what it recorded (:meth:`Evaluator.results`).

Further metrics are plugins of the evaluator: a :class:`Metric` (entry-point group
``clfusion.metrics``, hook ``clfusion_metrics``; the built-ins in ``metrics/`` register the
same way) computes its value from what the evaluator recorded (:class:`Measured`), after each
experience where it has one and for the seed at the end; results.json keeps them under
``metrics``. Definitions of the metrics: :mod:`clfusion.experiment.metrics`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from clfusion.core import capabilities, registry
from clfusion.core.errors import ClfusionError
from clfusion.core.hookspecs import hookimpl
from clfusion.experiment import fusion, metrics, pairing
from clfusion.experiment.stream import DomainFeatures, Experience, ExperienceInfo


@dataclass(frozen=True)
class Measured:
    """What the evaluator recorded of one seed so far: what a :class:`Metric` computes from.

    ``plan``: every experience of the stream; ``done``: how many are learned; ``matrix``: the
    accuracy matrix (``R[i, j]``, NaN where not measured); ``before``: per experience the
    accuracy on its test rows just before it was learned (NaN for the first experience of
    each domain, where the learner has no model of the domain yet, and for those not reached);
    ``a_t``: per domain its a_t so far; ``n_classes``: the number of class indices;
    ``final``: per domain ``(y_true, y_pred)`` on all its test rows after the stream (empty
    until then). Arrays are the evaluator's own: read them, do not change them."""

    plan: list[ExperienceInfo]
    done: int
    matrix: np.ndarray
    before: np.ndarray
    a_t: dict[str, list[float]]
    n_classes: int
    final: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    @property
    def domains(self) -> list[str]:
        """The domains of the stream, in order."""
        return list(dict.fromkeys(e.domain for e in self.plan))

    def indices(self, domain: str) -> list[int]:
        """The stream positions of ``domain``'s learned experiences."""
        return [e.index for e in self.plan[: self.done] if e.domain == domain]

    def domain_matrix(self, domain: str) -> np.ndarray:
        """``domain``'s own accuracy matrix: the rows and columns of its learned experiences."""
        learned = [e.domain for e in self.plan[: self.done]]
        return metrics.domain_blocks(self.matrix, learned).get(domain, np.empty((0, 0)))

    def classes(self, domain: str) -> list[int]:
        """Every class ``domain``'s stream teaches (its plan's, learned or not)."""
        return [c for e in self.plan if e.domain == domain for c in e.classes]


class Metric:
    """A metric plugin of the evaluator (``docs/plugins.md``, "Metrics").

    A subclass sets ``name`` (its key under results.json's ``metrics``) and ``description``,
    and implements :meth:`result`; with ``per_experience = True`` also :meth:`after_experience`
    (a column of experiences.csv and a key of ``clfusion_after_experience``'s ``metrics``). It
    is built with no arguments for every seed and computes from :class:`Measured` only, so a
    resumed run gives it what an uninterrupted one would."""

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    per_experience: ClassVar[bool] = False

    def after_experience(self, measured: Measured) -> float | None:
        """Its value after the latest learned experience (``measured.done`` of them)."""
        return None

    def result(self, measured: Measured) -> Any:
        """The seed's value at the end of the stream: JSON (numbers, lists, dicts; NaN and
        numpy values are fine, results.json writes them strictly)."""
        raise NotImplementedError

    @classmethod
    def summary(cls, values: list[Any]) -> Any:
        """The value over seeds (results.json's top-level ``metrics``) from each seed's
        :meth:`result`: by default every number as ``{"mean", "std"}`` over seeds."""
        return metrics.summary_over_seeds(values)


class Evaluator:
    """Measures one seed's run (``run``, the dict the hooks receive): the accuracy matrix,
    a_t, A_T, A_D, forgetting, final, fused and fused_a_t accuracy, memory and seconds, and
    the values of the metric plugins ``metrics`` (by the name results.json keeps them under;
    ``None``: every installed one)."""

    def __init__(
        self,
        run: dict,
        domains: list[DomainFeatures],
        plan: list[ExperienceInfo],
        n_classes: int,
        seed: int,
        hook: Any = None,
        metrics: dict[str, type] | None = None,
    ) -> None:
        self.run, self.plan, self.n_classes, self.seed = run, plan, n_classes, seed
        #: the hook relay of the experiment's plugin manager it reports prediction batches on
        self.hook = hook
        self.domains = {d.name: d for d in domains}
        self.matrix = np.full((len(plan), len(plan)), np.nan)
        self.before = np.full(len(plan), np.nan)
        self.done = 0
        chosen = registry.metrics() if metrics is None else metrics
        self.plugins: dict[str, Metric] = {name: cls() for name, cls in chosen.items()}
        self.predictions: dict[str, tuple[np.ndarray, np.ndarray]] = {}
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
        before = np.where(np.isnan(self.before), None, self.before).tolist()
        return {
            "matrix": matrix, "before": before, "done": self.done, "a_t": self.a_t,
            "fused_a_t": self.fused_a_t, "seconds": elapsed,
        }  # fmt: skip

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state`: the stream clock resumes at the elapsed seconds."""
        self.matrix = np.array(state["matrix"], dtype=float)
        if "before" in state:  # a checkpoint of an older version has none: NaN, undefined
            self.before = np.array(state["before"], dtype=float)
        self.done = int(state.get("done", np.isfinite(np.diag(self.matrix)).sum()))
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
    def clfusion_before_experience(self, exp: Experience, strategy: Any) -> None:
        """Start the clock; score the experience's test rows before it is learned (FWT's
        ``R[j-1, j]``), from its domain's second experience on (before the first the learner
        has no model of the domain to predict with)."""
        if self.start is None:
            self.start = time.perf_counter()
        if exp.info.domain_index == 0:
            return
        test = self.domains[exp.domain]
        sel = np.isin(test.y["test"], exp.classes)
        if sel.any():
            y_pred = strategy.predict(test.X["test"][sel], exp.domain)
            self.before[exp.index] = metrics.accuracy(test.y["test"][sel], y_pred)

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
        self.done = exp.index + 1
        if exp.domain in self.fused_a_t:
            learned = [
                {c for e in rows.experiences for c in e.classes} for rows in exp.test.values()
            ]
            so_far = [self.domains[name] for name in exp.test]
            self.fused_a_t[exp.domain].append(
                fused_accuracy(
                    strategy, so_far, self.n_classes, self.seed,
                    self.temperatures(strategy, exp.test), set.intersection(*learned),
                )
            )  # fmt: skip

    def temperatures(self, strategy: Any, names: Any) -> list[float]:
        """Each named domain's fusion temperature (:func:`fusion_temperature`) now; none for a
        ``fuses_domains`` strategy, which fuses by itself, or a single domain (nothing to fuse:
        held-out scores can cost an inverse per class)."""
        names = list(names)
        if capabilities.has(strategy, "fuses_domains") or len(names) < 2:
            return [1.0 for _ in names]
        return [fusion_temperature(strategy, self.domains[n], self.learned(n)) for n in names]

    def learned(self, domain: str) -> set[int]:
        """The classes learned so far in ``domain`` (by the plan)."""
        done = self.plan[: self.done]
        return {int(c) for e in done if e.domain == domain for c in e.classes}

    @hookimpl
    def clfusion_after_stream(self, run: dict, strategy: Any) -> None:
        self.seconds = time.perf_counter() - (self.start or time.perf_counter())
        self.predictions = {
            name: (d.y["test"], strategy.predict(d.X["test"], name))
            for name, d in self.domains.items()
        }
        self.final = {name: metrics.accuracy(*p) for name, p in self.predictions.items()}
        self.fused = fused_accuracy(
            strategy, list(self.domains.values()), self.n_classes, self.seed,
            self.temperatures(strategy, self.domains),
        )  # fmt: skip
        self.memory_bytes = int(strategy.memory_bytes())

    def measured(self) -> Measured:
        """What the metric plugins compute from (see :class:`Measured`)."""
        return Measured(
            self.plan, self.done, self.matrix, self.before, self.a_t, self.n_classes,
            self.predictions,
        )  # fmt: skip

    def metrics(self, index: int) -> dict[str, Any]:
        """What ``clfusion_after_experience`` receives for experience ``index``: a_t, the
        accuracy row and the value so far of every per-experience metric plugin (NaN where
        it has none yet)."""
        domain = self.plan[index].domain
        out: dict[str, Any] = {
            "a_t": self.a_t[domain][-1],
            "accuracy_row": self.matrix[index, : index + 1].tolist(),
        }
        measured = self.measured()
        for name, plugin in self.plugins.items():
            if plugin.per_experience:
                value = _plugin_call(name, plugin.after_experience, measured)
                out[name] = float("nan") if value is None else float(value)
        return out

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
            "metrics": self._plugin_results(),
        }

    def _plugin_results(self) -> dict[str, Any]:
        """Every metric plugin's value for the seed."""
        measured = self.measured()
        return {name: _plugin_call(name, p.result, measured) for name, p in self.plugins.items()}

    def correct_rows(self) -> dict[str, dict[str, Any]]:
        """Per domain, which test rows the final predictions got right (results.json's
        per-seed ``correct``, :func:`clfusion.experiment.uncertainty.correct_record`): what
        the comparison's bootstrap resamples. Empty before the stream has ended."""
        from clfusion.experiment.uncertainty import correct_record

        return {name: correct_record(*pair) for name, pair in self.predictions.items()}


def _plugin_call(name: str, method: Any, measured: Measured) -> Any:
    """``method(measured)`` of metric plugin ``name``; a plugin that raises is one line naming
    it (a third party's bug must say whose it is)."""
    try:
        return method(measured)
    except Exception as exc:
        reason = " ".join(str(exc).split())
        why = type(exc).__name__ + (f": {reason}" if reason else "")
        raise ClfusionError(f"metric plugin {name!r} failed: {why}") from exc


def fused_accuracy(
    strategy: Any,
    domains: list[DomainFeatures],
    n_classes: int,
    seed: int,
    temperatures: list[float],
    classes: set[int] | None = None,
) -> float:
    """Accuracy when every observation is seen by all ``domains`` and their class scores are
    fused (:func:`clfusion.experiment.fusion.fuse` with the domains' ``temperatures``, the
    rule ``predict`` and ROS use too), on the observations of :func:`fused_predictions`.
    ``classes`` keeps only the observations of those classes (all when ``None``); the pairing
    is drawn the same way either way.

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
    pred, truth = fused_predictions(strategy, domains, n_classes, seed, temperatures, classes)
    return metrics.accuracy(truth, pred) if len(truth) else float("nan")


def fused_predictions(
    strategy: Any,
    domains: list[DomainFeatures],
    n_classes: int,
    seed: int,
    temperatures: list[float],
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
    fused = fusion.fuse([s[r] for s, r in zip(scores, rows, strict=True)], temperatures, members)
    return strategy.classes_[np.argmax(fused, axis=1)], truth


def fusion_temperature(strategy: Any, domain: DomainFeatures, classes: set[int]) -> float:
    """A domain's :func:`clfusion.experiment.fusion.temperature` from the held-out scores
    (``Strategy.held_out_scores``) of its training rows of the ``classes`` it has learned.
    Only the learner's own labeled training rows are read, with the labels it was given
    them with; never a test row, never a hidden label."""
    X, y = domain.X["train"], domain.y["train"]
    learned = np.isin(y, sorted(classes))
    if not learned.any():
        return 1.0
    X, y = X[learned], y[learned]
    scores = np.asarray(strategy.held_out_scores(X, y, domain.name), dtype=np.float64)
    own = np.searchsorted(strategy.classes_, y)
    scored = np.isfinite(scores[np.arange(len(y)), own])
    return fusion.temperature(scores[scored], own[scored])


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
