"""av-ncm: Avalanche's ``NCMClassifier`` (nearest class mean), a peer of the prototype methods.

The class means of each experience's frozen features are computed by Avalanche's
``CurrentDataNCMUpdate`` plugin at the end of the experience and scored by its
``NCMClassifier`` (negative Euclidean distance, features L2-normalised when ``normalize``),
inside Avalanche's ``Naive`` template over the identity feature extractor: nothing is trained,
no row kept (rehearsal-free). clfusion's ``fecam`` scores its first experience by the same rule
(nearest mean of L2-normalised raw features).
"""

from __future__ import annotations

from clfusion_strategies.common.avalanche import Flag, Param, StatisticsStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class AvNCM(StatisticsStrategy):
    """Avalanche's NCM classifier on the frozen features; ``normalize`` as its own."""

    name = "av-ncm"
    description = "Avalanche NCMClassifier: nearest class mean of the frozen features"
    classifier = "NCMClassifier"
    update = "CurrentDataNCMUpdate"
    params = {"normalize": Param(True, Flag())}


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvNCM]
