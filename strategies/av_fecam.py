"""av-fecam: Avalanche's ``FeCAMClassifier``, a peer implementation of clfusion's ``fecam``.

Class means and covariances of each experience's frozen features are computed by Avalanche's
``CurrentDataFeCAMUpdate`` plugin at the end of the experience (Tukey transform of the
features, covariance shrinkage and normalisation, its own pipeline) and scored by its
``FeCAMClassifier`` (negative Mahalanobis distance), inside Avalanche's ``Naive`` template over
the identity feature extractor. Nothing is trained and no row kept (rehearsal-free).

Where it differs from clfusion's ``fecam`` (``strategies/fecam.py``): the mean is the mean of
the Tukey-transformed features (the official code: Tukey of the raw mean), the first
experience is scored by Mahalanobis too (``fecam``: nearest class mean), and its Tukey
transform is ``x ** beta`` without the sign, NaN on a negative feature (such a distance scores
as a class that cannot win here). ``docs/experiments.md`` counts the disagreements.
"""

from __future__ import annotations

from typing import Any, ClassVar

from clfusion_strategies.common.avalanche import StatisticsStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import NON_NEGATIVE
from clfusion.core.strategy import Strategy


class AvFeCAM(StatisticsStrategy):
    """Avalanche's FeCAM classifier; ``beta`` its ``tukey1``, ``gamma1``/``gamma2`` its
    ``shrink1``/``shrink2`` (the names of clfusion's ``fecam``)."""

    name = "av-fecam"
    description = "Avalanche FeCAMClassifier: Mahalanobis to class Gaussians of the features"
    own_constraints: ClassVar[dict[str, Any]] = {
        "beta": NON_NEGATIVE,
        "gamma1": NON_NEGATIVE,
        "gamma2": NON_NEGATIVE,
    }

    def __init__(
        self,
        layers: int = 1,
        outputs: int = 100,
        beta: float = 0.5,
        gamma1: float = 1.0,
        gamma2: float = 1.0,
    ) -> None:
        self.beta = beta
        self.gamma1 = gamma1
        self.gamma2 = gamma2
        super().__init__(layers, outputs)

    def build(self, dim: int) -> Any:
        from avalanche.models import FeCAMClassifier
        from avalanche.training.plugins import CurrentDataFeCAMUpdate

        classifier = FeCAMClassifier(tukey1=self.beta, shrink1=self.gamma1, shrink2=self.gamma2)
        return self.prototype_template(dim, classifier, CurrentDataFeCAMUpdate())


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvFeCAM]
