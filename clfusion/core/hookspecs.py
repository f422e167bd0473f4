"""Every hook clfusion calls, in one place (as pytest's ``hookspecs``).

Registration hooks are answered by the modules listed in the entry-point groups
``clfusion.strategies``, ``clfusion.modalities`` and ``clfusion.benchmarks``; built-ins use
those same groups. Figures of ``clfusion report`` come from the modules of the group
``clfusion.reports``. Lifecycle hooks are called by the run loop so a plugin can observe or log
a run without the loop knowing it exists; evaluation itself is such a plugin
(:class:`clfusion.experiment.evaluation.Evaluator`), and observers (loggers) are listed in the
group ``clfusion.loggers``; the evaluator's own plugins, metrics, come from the group
``clfusion.metrics``. A module implementing a hook that is not specified here is refused when
the plugins load (``check_pending``), so a misspelled hook name cannot go unnoticed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pluggy

hookspec = pluggy.HookspecMarker("clfusion")
hookimpl = pluggy.HookimplMarker("clfusion")


@hookspec
def clfusion_strategies() -> list[type]:
    """Return strategy classes (subclasses of :class:`clfusion.core.strategy.Strategy`).

    Called once when the registry is first used. A ``name`` another plugin also offers is
    reachable as ``DISTRIBUTION:NAME`` (the built-in keeps the bare name; see
    :func:`clfusion.core.registry._registry`).
    """


@hookspec
def clfusion_modalities() -> list[Any]:
    """Return modality instances (implementing :class:`clfusion.core.modality.Modality`).

    A modality owns how a file becomes an array and which extractor turns arrays into features.
    """


@hookspec
def clfusion_benchmarks() -> list[Any]:
    """Return benchmark instances (implementing :class:`clfusion.core.source.Benchmark`)."""


@hookspec
def clfusion_loggers() -> list[type]:
    """Return logger classes that a run chooses by name (``clfusion bench --logger NAME``).

    Each class has ``name`` and ``description`` (and optionally ``needs``, a module that must
    import, with ``extra``, the pip extra that installs it), is built with no arguments once
    per chosen run and registered on the lifecycle hooks below for that run only: its methods
    decorated with ``hookimpl`` are called like a module's. A module of the group
    ``clfusion.loggers`` that implements lifecycle hooks itself observes every run.
    """


@hookspec
def clfusion_metrics() -> list[type]:
    """Return metric classes (subclasses of :class:`clfusion.experiment.evaluation.Metric`):
    plugins of the built-in evaluator, each measured in every run, its value kept under its
    ``name`` in results.json's ``metrics`` (per seed and over seeds) and, for one with
    ``per_experience = True``, in a column of experiences.csv.

    Called once when the registry is first used; a ``name`` another plugin also offers is
    reachable (and recorded) as ``DISTRIBUTION:NAME``, as for strategies.
    """


# -- lifecycle hooks ------------------------------------------------------------------------
# Called by the run loop (clfusion.experiment.loop.run_seed) for every strategy and seed, on the
# experiment's own plugin manager (clfusion.experiment.hooks.Hooks: the installed modules that
# implement one of these hooks, the experiment's loggers and, seed by seed, its evaluator):
# after_pretrain once per run before its first seed, then in this order per experience:
# before_experience, (learning), after_training_experience (the built-in evaluator,
# clfusion.experiment.evaluation.Evaluator, measures here and calls after_predict_batch),
# after_experience; then once per seed after_stream and after_run. Every
# lifecycle hook also receives what an observer needs:
#
# * ``strategy``: the strategy object itself (read ``memory_bytes()``, ``save()`` a checkpoint;
#   an observer must not change it); not given to after_pretrain, called before any is built;
# * ``out``: the run's output folder (a ``Path``; ``clfusion bench`` writes results.json there),
#   or ``None`` where the run writes nothing of its own (``clfusion tune``, a direct call);
# * ``params``: the strategy's parameters (``strategy.get_params()``).
#
# An implementation takes any subset of a hook's arguments (pluggy), so one written for the
# older, shorter signatures keeps working.


@hookspec
def clfusion_after_pretrain(run: dict, pretrain: dict, out: Path | None, params: dict) -> None:
    """Called once per run (by :meth:`clfusion.experiment.experiment.Experiment.run`, not
    again when a run is resumed), before its first seed, with how each domain's frozen
    extractor was made. ``run`` holds ``strategy`` and ``benchmark`` (no ``seed``: the
    extractors are shared by every seed); ``pretrain`` maps each domain's name to
    ``modality``, ``network`` (False for an identity extractor), ``from_cache`` (the weights
    were loaded, nothing was trained), ``pretrained`` (the modality's own pretrained weights,
    frozen as loaded, nothing trained), ``seconds`` (the training time; 0 from the cache),
    ``accuracy`` (the last epoch's train accuracy in percent, ``None`` from the cache) and
    ``epochs``: per epoch ``{"epoch", "loss", "accuracy"}`` (mean training cross-entropy, train
    accuracy in percent), empty when nothing was trained.
    """


@hookspec
def clfusion_before_experience(
    run: dict, experience: dict, exp: Any, strategy: Any, out: Path | None, params: dict
) -> None:
    """Called before a strategy sees the training data of an experience.

    ``run`` holds ``strategy`` (its name), ``benchmark``, ``seed`` (and ``tuning: True`` under
    ``clfusion tune``); ``experience`` holds ``index`` (global position in the stream),
    ``domain``, ``domain_index`` (position within the domain) and ``classes`` (the class
    indices it introduces); ``exp`` is the :class:`clfusion.experiment.stream.Experience` itself
    (its
    training, unlabeled and test rows as numpy arrays).
    """


@hookspec
def clfusion_after_training_experience(
    run: dict, experience: dict, exp: Any, strategy: Any, out: Path | None, params: dict
) -> None:
    """Called after the strategy learned an experience (its labeled batches, its unlabeled
    rows, ``end_experience``) and before ``clfusion_after_experience``: the built-in evaluator
    predicts every domain seen so far here. Arguments as ``clfusion_before_experience``."""


@hookspec
def clfusion_after_predict_batch(
    run: dict,
    experience: dict,
    domain: str,
    y_true: Any,
    y_pred: Any,
    strategy: Any,
    out: Path | None,
    params: dict,
) -> None:
    """Called by the built-in evaluator after each evaluation batch is predicted: after each
    experience, once per domain seen so far (in stream order), its test rows of the classes
    learned so far; ``y_true`` and ``y_pred`` are numpy arrays of class indices."""


@hookspec
def clfusion_after_experience(
    run: dict,
    experience: dict,
    metrics: dict,
    exp: Any,
    strategy: Any,
    out: Path | None,
    params: dict,
) -> None:
    """Called after an experience is learned and evaluated; ``metrics`` has ``a_t`` (percent)
    and ``accuracy_row`` (accuracy on every experience seen so far, percent), as the built-in
    evaluator recorded them, and the value so far of every per-experience metric plugin under
    its name (NaN where it has none yet)."""


@hookspec
def clfusion_after_stream(run: dict, strategy: Any, out: Path | None, params: dict) -> None:
    """Called once per seed after the strategy learned the last experience, before the
    results are assembled: the built-in evaluator measures the final and fused accuracies and
    the strategy's memory here."""


@hookspec
def clfusion_after_run(
    run: dict, results: dict, strategy: Any, out: Path | None, params: dict
) -> None:
    """Called once per seed after the whole stream, with that seed's results (results.json's
    ``per_seed`` entry)."""


@hookspec
def clfusion_report_figures(runs: list[dict], out: Path) -> list[Path]:
    """Draw the figures this plugin can from saved results; return the PNG paths written.

    ``runs`` holds every ``results.json`` found below the report's folder, each as loaded
    (see ``docs/stream.md`` for its fields) plus two keys added by the report: ``label`` (a
    unique, human-readable name: the strategy, ``-k<value>`` for an ablation run, or the run's
    folder when two runs would share a name) and ``source`` (the path of the ``results.json``).
    ``out`` is an existing folder. Each implementation draws only what the runs hold data for
    and returns ``[]`` when there is nothing for it (it must not fail because a run lacks what
    another figure needs); it writes PNGs with :func:`clfusion.report.writer.save_figure` (atomic,
    Agg backend) under names of its own, so that figures of different plugins never overwrite
    one another.
    """
