"""av-ncm: Avalanche's ``NCMClassifier`` (nearest class mean), a peer of the prototype methods.

The class means of each experience's frozen features are computed by Avalanche's
``CurrentDataNCMUpdate`` plugin at the end of the experience and scored by its
``NCMClassifier`` (negative Euclidean distance, features L2-normalised when ``normalize``),
inside Avalanche's ``Naive`` template over the identity feature extractor: nothing is trained,
no row kept (rehearsal-free). clfusion's ``fecam`` scores its first experience by the same rule
(nearest mean of L2-normalised raw features).
"""

from __future__ import annotations

from typing import Any, ClassVar

from clfusion_strategies.common.avalanche import StatisticsStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class AvNCM(StatisticsStrategy):
    """Avalanche's NCM classifier on the frozen features; ``normalize`` as its own."""

    name = "av-ncm"
    description = "Avalanche NCMClassifier: nearest class mean of the frozen features"
    own_constraints: ClassVar[dict[str, Any]] = {}

    def __init__(self, layers: int = 1, outputs: int = 100, normalize: bool = True) -> None:
        self.normalize = normalize
        super().__init__(layers, outputs)

    @classmethod
    def check_params(cls, params: dict[str, Any]) -> None:
        super().check_params(params)
        if not isinstance(params.get("normalize", True), bool):
            from clfusion.core.errors import UsageError

            raise UsageError(f"av-ncm normalize must be true or false, got {params['normalize']!r}")

    def build(self, dim: int) -> Any:
        from avalanche.models import NCMClassifier
        from avalanche.training.plugins import CurrentDataNCMUpdate

        return self.prototype_template(
            dim, NCMClassifier(normalize=self.normalize), CurrentDataNCMUpdate()
        )


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvNCM]
