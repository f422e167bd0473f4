"""A new model on a base model's extractors and preprocessing (``clfusion fit --base``,
``Model.fit(..., base=model)``): nothing is pre-trained again, so models a fleet fits
separately on one base share their extractors and :meth:`~clfusion.model.model.Model.merge`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from clfusion.core.errors import UsageError
from clfusion.model.merging import extractor_digest

if TYPE_CHECKING:
    from clfusion.model.model import Model


def fit_on_base(
    base: Model,
    source: Any,
    *,
    strategy: Any = None,
    params: dict[str, Any] | None = None,
    progress: bool = False,
    cache: Path | None = None,
    unknown_quantile: float | None = None,
) -> Model:
    """A model of ``source`` on ``base``'s domains (extractors, preprocessing, protocol).
    The strategy is the base's with its parameters (``params`` over them) unless given: two
    models merge only with the same strategy and parameters. A domain the base lacks is
    pre-trained by the base's protocol, as ``learn`` does; the base's extractor digests go
    to the new model's history."""
    from clfusion.model.model import Model, _strategy

    if strategy is None:
        strategy, params = type(base.strategy), {**base.strategy.get_params(), **(params or {})}
    quantile = base.unknown_quantile if unknown_quantile is None else unknown_quantile
    if not 0.0 < quantile <= 1.0:
        raise UsageError(f"unknown quantile must be in (0, 1], got {quantile!r}")
    model = Model(_strategy(strategy, params or {}), [], dict(base.domains))
    model.unknown_quantile, model.pretrain_protocol = quantile, base.pretrain_protocol
    model.pretrain_classes = list(base.pretrain_classes)
    learned, added = model._prepare_learning(source, source.name, progress, cache)
    model.learned = model._learn(learned)
    digests = {name: extractor_digest(part) for name, part in base.domains.items()}
    note = {"fit": source.name, "pretrain": base.pretrain_protocol, "base": digests}
    model.history.append({**note, **({"new_domains": added} if added else {})})
    return model
