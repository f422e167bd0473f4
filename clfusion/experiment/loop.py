"""The run loop: a strategy over one seed's stream.

Each seed replays the stream (:func:`clfusion.experiment.stream.experiences`, plain numpy
experiences) in a short loop that learns an experience batch by batch between the lifecycle
hooks; evaluation is a plugin on those hooks (:mod:`clfusion.experiment.evaluation`), as
Avalanche's ``EvaluationPlugin`` sits outside its training template. The hooks are called on
the plugin manager of the run's own :class:`~clfusion.experiment.hooks.Hooks`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core import capabilities, registry
from clfusion.core.errors import UsageError
from clfusion.experiment import metrics, pairing, provenance
from clfusion.experiment.evaluation import Evaluator
from clfusion.experiment.hooks import Hooks
from clfusion.experiment.prepare import Prepared
from clfusion.experiment.ssl import SSLConfig, offer_unlabeled, rescore
from clfusion.experiment.ssl import apply as ssl_split
from clfusion.experiment.ssl import seed_record as ssl_seed_record
from clfusion.experiment.ssl import summary as ssl_summary
from clfusion.experiment.stream import (
    DomainFeatures,
    Experience,
    experience_plan,
    experiences,
    ordered_domains,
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


@dataclass
class SeedRun:
    """What every lifecycle hook of one seed receives besides its own arguments."""

    hooks: Hooks
    run: dict[str, Any]
    out: Path | None
    strategy: Any

    def __post_init__(self) -> None:
        self.params = self.strategy.get_params()  # fixed for the run: learning changes none

    def call(self, hook: str, **kwargs: Any) -> None:
        """Call lifecycle ``hook`` with the common arguments (:mod:`clfusion.core.hookspecs`)."""
        getattr(self.hooks.hook, hook)(
            run=self.run, strategy=self.strategy, out=self.out, params=self.params, **kwargs
        )


def run_seed(
    strategy: Any,
    prepared: Prepared,
    seed: int,
    *,
    hooks: Hooks | None = None,
    evaluator: type = Evaluator,
    metrics: dict[str, type] | None = None,
    n_experiences: int | None = None,
    classes_per_experience: int | None = None,
    domain_order: tuple[str, ...] | None = None,
    batch_size: int = 32,
    run_info: dict | None = None,
    out: Path | None = None,
    progress: bool = True,
    ssl: SSLConfig | None = None,
    checkpoint: Any = None,
    resumed: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Replay the stream once for ``seed`` and return that seed's measurements.

    The loop learns each experience of :func:`clfusion.experiment.stream.experiences` and
    calls the lifecycle hooks (:mod:`clfusion.core.hookspecs`) on ``hooks`` (a fresh
    :class:`Hooks` when not given); what a run measures is recorded by an ``evaluator``
    (:class:`clfusion.experiment.evaluation.Evaluator`) registered on them for this seed, and
    the results are assembled from it. ``run_info`` is what the hooks' ``run`` holds (``seed``
    added); ``out`` the run's output folder, handed to the hooks as their own argument;
    ``metrics`` the evaluator's metric plugins by name (``None``: the evaluator's default,
    every installed one).

    With an active ``ssl`` protocol, the seed's labeled/unlabeled split is made here (not in
    preparation, which all seeds share), and each experience's unlabeled rows are offered
    after all its labeled batches, before ``end_experience``.

    Resuming (:mod:`clfusion.experiment.resume`): ``checkpoint(progress)`` is called after
    every experience with the seed's progress (:func:`seed_progress`); ``resumed``, such a
    progress with ``resumed["arrays"]`` the strategy's saved state, continues the seed after
    its last learned experience. The stream is replayed from its seed, the learned
    experiences skipped (their hooks are not called again), so the rest of the run sees
    exactly what an uninterrupted one would. ``domain_order``: :func:`_seed_domains`.
    """
    domains, hidden = _seed_domains(strategy, prepared, seed, ssl, domain_order)
    n, per = prepared.n_classes, classes_per_experience
    plan = experience_plan(domains, n, n_experiences, seed, classes_per_experience=per)
    ctx = SeedRun(hooks or Hooks(), dict(run_info or {}, seed=seed), out, strategy)
    routing = ssl.unlabeled if hidden else "pool"
    stream = experiences(domains, plan, seed, hidden=hidden, routing=routing)
    chosen = {} if metrics is None else {"metrics": metrics}  # an evaluator of old may lack it
    measure = evaluator(ctx.run, domains, plan, n, seed, hook=ctx.hooks.hook, **chosen)
    resume = _restore(strategy, measure, resumed, checkpoint)
    with ctx.hooks.registered(measure):
        ssl_rows = _replay(stream, len(plan), measure, ctx, batch_size, progress, resume)
        ctx.call("clfusion_after_stream")
    result = _seed_record(measure, strategy, prepared)
    if hidden:
        result["ssl"] = ssl_seed_record(ssl, [d.name for d in domains], ssl_rows)
    ctx.call("clfusion_after_run", results=result)
    return result


def _seed_record(measure: Any, strategy: Any, prepared: Prepared) -> dict[str, Any]:
    """The seed's measurements, its per-row correctness, its rehearsal buffer and the digests
    of the extractor weights its features came from (the seed's own draw by default)."""
    result = measure.results()
    _record_rows(result, measure)
    result["rehearsal_buffer"] = _rehearsal(strategy)
    result["extractors"] = provenance.digests(prepared)
    return result


def _record_rows(result: dict[str, Any], measure: Any) -> None:
    """The seed's per-row correctness (``correct``: what the comparison's bootstrap draws);
    an evaluator written before it lacks ``correct_rows``: its tables then say so."""
    if hasattr(measure, "correct_rows"):
        result["correct"] = measure.correct_rows()


def _seed_domains(
    strategy: Any,
    prepared: Prepared,
    seed: int,
    ssl: SSLConfig | None,
    order: tuple[str, ...] | None = None,
) -> tuple[list[DomainFeatures], dict[str, np.ndarray]]:
    """The domains as this seed's ``strategy`` learns them, in ``order`` (``--domain-order``;
    default the source's, and the labeled/unlabeled split is the same in any order), and per
    domain the hidden labels of its unlabeled pool (empty without an active ``ssl``)."""
    domains = strategy_view(strategy, prepared, seed)
    hidden: dict[str, np.ndarray] = {}
    if ssl is not None and ssl.active:
        domains, hidden_list = ssl_split(domains, ssl, seed)
        hidden = {d.name: h for d, h in zip(domains, hidden_list, strict=True)}
    return ordered_domains(domains, order), hidden


def _replay(
    stream: Any,
    total: int,
    evaluator: Any,
    ctx: SeedRun,
    batch_size: int,
    progress: bool,
    resume: tuple[int, list[dict], Any],
) -> list[dict]:
    """The run loop: learn each experience between its lifecycle hooks; return per experience
    what its unlabeled rows gave (empty without a semi-supervised protocol)."""
    from clfusion.core.progress import bar as progress_bar

    desc = f"{ctx.run.get('strategy')} seed {ctx.run['seed']}"
    done, ssl_rows, save = resume
    for exp in progress_bar(stream, total=total, desc=desc, disable=not progress, leave=False):
        if exp.index < done:  # learned before the interruption: replayed, not relearned
            continue
        at = {"experience": exp.as_dict(), "exp": exp.observed()}
        ctx.call("clfusion_before_experience", **at)
        ssl_rows += _learn(ctx.strategy, exp, batch_size)
        ctx.call("clfusion_after_training_experience", **at)
        ctx.call("clfusion_after_experience", metrics=evaluator.metrics(exp.index), **at)
        if save is not None:  # after the observers: what they wrote is part of what is saved
            save(seed_progress(ctx.run["seed"], exp.index + 1, evaluator, ssl_rows, ctx.strategy))
    return ssl_rows


def seed_progress(
    seed: int, done: int, evaluator: Any, ssl_rows: list[dict], strategy: Any
) -> dict[str, Any]:
    """One seed's progress after ``done`` experiences, as a checkpoint stores it (JSON)."""
    return {
        "seed": seed,
        "done": done,
        "evaluator": evaluator.state(),
        "ssl_rows": ssl_rows,
        "strategy": strategy.resume_state(),
        "arrays": strategy.state_arrays(),
    }


def _restore(
    strategy: Any, evaluator: Any, resumed: dict[str, Any] | None, checkpoint: Any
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
        known = {c for e in exp.test[exp.domain].experiences for c in e.classes}
        counts = offer_unlabeled(
            strategy, exp.unlabeled, rows, exp.unlabeled_hidden, exp.domain, batch_size, known
        )
        records.append({"index": exp.index, "domain": exp.domain, **counts})
    strategy.end_experience(exp.domain)
    held = getattr(strategy, "kept_pseudo_labels", None)  # None: a strategy written before
    kept = held() if records and callable(held) else None
    if kept is not None:  # the rows it learned, not the ones it first accepted
        records[0].update(rescore(np.asarray(kept), exp.unlabeled_hidden, known))
    return records


def _rehearsal(strategy: Any) -> int | None:
    """The rows the strategy's rehearsal buffer keeps at the end of the stream (``None``:
    rehearsal-free, or a strategy written before :meth:`Strategy.rehearsal_rows`)."""
    rows = getattr(strategy, "rehearsal_rows", None)
    value = rows() if callable(rows) else None
    return None if value is None else int(value)


def _most_rows(per_seed: list[dict]) -> int | None:
    """The largest rehearsal buffer over the seeds (``None`` when no seed kept rows)."""
    rows = [r.get("rehearsal_buffer") for r in per_seed if r.get("rehearsal_buffer") is not None]
    return max(rows) if rows else None


def summarise(
    strategy_name: str,
    benchmark: str,
    params: dict,
    per_seed: list[dict],
    prepared: Prepared,
    metric_plugins: dict[str, type] | None = None,
) -> dict:
    """Aggregate per-seed results into results.json's shape (mean and std over seeds); each
    metric plugin's values by its ``summary`` (``metric_plugins`` by name, ``None``: the
    installed ones; a plugin not among them by the default: every number as mean and std)."""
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
        "rehearsal_buffer": _most_rows(per_seed),
        "seconds": metrics.mean_std([r["seconds"] for r in per_seed]),
        "prepare_seconds": prepared.seconds,
        "metrics": _metric_summaries(
            per_seed, registry.metrics() if metric_plugins is None else metric_plugins
        ),
        "per_seed": per_seed,
        "notes": prepared.notes,
        "ssl": ssl_summary(per_seed),
        "test_rows": test_rows(prepared),
        # one preparation summarised: :class:`~clfusion.Experiment` says what its seeds drew
        "extractor_draws": "one",
    }


def test_rows(prepared: Prepared) -> dict[str, int]:
    """Per domain, how many test rows the stream scores (one row is ``100 / n`` points of
    its accuracy): results.json's ``test_rows``."""
    domains = next(iter(prepared.features.values()), [])
    return {d.name: int(len(d.y["test"])) for d in domains}


def _metric_summaries(per_seed: list[dict], plugins: dict[str, type]) -> dict[str, Any]:
    """Each metric plugin's value over the seeds that measured it."""
    names = list(dict.fromkeys(n for r in per_seed for n in r.get("metrics", {})))
    out = {}
    for name in names:
        values = [r["metrics"][name] for r in per_seed if name in r.get("metrics", {})]
        summary = getattr(plugins.get(name), "summary", None) or metrics.summary_over_seeds
        out[name] = summary(values)
    return out
