"""clfusion: multimodal continual learning with frozen per-modality extractors.

The core defines hooks (:mod:`clfusion.core.hookspecs`), the estimator surface strategies implement
(:mod:`clfusion.core.strategy`), what a modality provides (:mod:`clfusion.core.modality`), what a
benchmark
returns (:mod:`clfusion.core.source`) and the stream runner; every concrete strategy, modality and
benchmark is a plugin loaded from an entry point.
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    # ``Model`` imports torch; loaded on first use so ``import clfusion`` stays light
    if name == "Model":
        from clfusion.model.model import Model

        return Model
    raise AttributeError(f"module 'clfusion' has no attribute {name!r}")
