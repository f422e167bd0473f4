"""clfusion: multimodal continual learning with frozen per-modality extractors.

The layers, bottom up: the plugin core (:mod:`clfusion.core`: hook specifications, the
registry, the strategy, modality and benchmark interfaces), the experiment built on it
(:mod:`clfusion.experiment`: stream, run loop, evaluation, results; :class:`Experiment`), the
products built on that (:mod:`clfusion.model`, :mod:`clfusion.tune`, :mod:`clfusion.report`,
:mod:`clfusion.ros`) and the commands (:mod:`clfusion.cli`). Every concrete strategy,
modality and benchmark is a plugin loaded from an entry point.
"""

__version__ = "0.1.0"

#: the public API, imported on first use so that ``import clfusion`` stays light (no torch)
_LAZY = {
    "Experiment": "clfusion.experiment.experiment",
    "Results": "clfusion.experiment.results",
    "Model": "clfusion.model.model",
    "ContinualClassifier": "clfusion.model.estimator",
    "Strategy": "clfusion.core.strategy",
    "Metric": "clfusion.experiment.evaluation",
    "hookimpl": "clfusion.core.hookspecs",
}

__all__ = [*_LAZY, "__version__"]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'clfusion' has no attribute {name!r}")
