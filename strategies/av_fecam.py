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

from clfusion_strategies.common.avalanche import Param, StatisticsStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import NON_NEGATIVE
from clfusion.core.strategy import Strategy


class AvFeCAM(StatisticsStrategy):
    """Avalanche's FeCAM classifier; ``beta`` its ``tukey1``, ``gamma1``/``gamma2`` its
    ``shrink1``/``shrink2`` (the names of clfusion's ``fecam``)."""

    name = "av-fecam"
    description = "Avalanche FeCAMClassifier: Mahalanobis to class Gaussians of the features"
    classifier = "FeCAMClassifier"
    update = "CurrentDataFeCAMUpdate"
    params = {
        "beta": Param(0.5, NON_NEGATIVE, keyword="tukey1"),
        "gamma1": Param(1.0, NON_NEGATIVE, keyword="shrink1"),
        "gamma2": Param(1.0, NON_NEGATIVE, keyword="shrink2"),
    }


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvFeCAM]
