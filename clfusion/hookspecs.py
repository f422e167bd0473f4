"""Every hook clfusion calls, in one place (as pytest's ``hookspecs``).

Registration hooks are answered by the modules listed in the entry-point groups
``clfusion.strategies``, ``clfusion.modalities`` and ``clfusion.benchmarks``; built-ins use
those same groups. Lifecycle hooks are called by the stream runner so a plugin can observe or
log a run without the runner knowing it exists.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pluggy

hookspec = pluggy.HookspecMarker("clfusion")
hookimpl = pluggy.HookimplMarker("clfusion")


@hookspec
def clfusion_strategies() -> list[type]:
    """Return strategy classes (subclasses of :class:`clfusion.strategy.Strategy`).

    Called once when the registry is first used; each class's ``name`` must be unique.
    """


@hookspec
def clfusion_modalities() -> list[Any]:
    """Return modality instances (implementing :class:`clfusion.modality.Modality`).

    A modality owns how a file becomes an array and which extractor turns arrays into features.
    """


@hookspec
def clfusion_benchmarks() -> list[Any]:
    """Return benchmark instances (implementing :class:`clfusion.benchmark.Benchmark`)."""


@hookspec
def clfusion_before_experience(run: dict, experience: dict) -> None:
    """Called before a strategy sees the training data of an experience.

    ``run`` holds ``strategy``, ``benchmark``, ``seed``; ``experience`` holds ``index`` (global
    position in the stream), ``domain``, ``domain_index`` (position within the domain) and
    ``classes`` (the class indices it introduces).
    """


@hookspec
def clfusion_after_predict_batch(
    run: dict, experience: dict, domain: str, y_true: Any, y_pred: Any
) -> None:
    """Called after each evaluation batch is predicted (numpy arrays of class indices)."""


@hookspec
def clfusion_after_experience(run: dict, experience: dict, metrics: dict) -> None:
    """Called after an experience is learned and evaluated; ``metrics`` has ``a_t`` (percent)
    and ``accuracy_row`` (accuracy on every experience seen so far, percent)."""


@hookspec
def clfusion_after_run(run: dict, results: dict) -> None:
    """Called once per seed after the whole stream, with that seed's results."""


@hookspec
def clfusion_report_figures(runs: list[dict], out: Path) -> list[Path]:
    """Draw figures from finished runs and return the paths of the files written.

    ``runs`` holds every ``results.json`` found below the directory given to ``clfusion
    report`` (as dicts, the shape :func:`clfusion.runner.summarise` writes); ``out`` is the
    folder to write into. Each implementation picks the runs it can use (for example a noisy
    run and its clean twin) and ignores the others, returning ``[]`` when none fit, so a
    report over any folder of runs never fails because one kind of figure has no data.
    """
