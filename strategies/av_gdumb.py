"""av-gdumb: Avalanche's ``GDumb`` (a class-balanced buffer, the network retrained on it).

GDumb keeps a class-balanced buffer of the stream and, at every experience, resets the network
to its initial weights and trains it on the buffer alone. The buffer holds ``per_class`` rows
per class seen (:class:`~clfusion_strategies.common.avalanche.RehearsalStrategy`).
"""

from __future__ import annotations

from clfusion_strategies.common.avalanche import RehearsalStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class AvGDumb(RehearsalStrategy):
    """``avalanche.training.GDumb``; ``per_class`` rows per class seen in the buffer."""

    name = "av-gdumb"
    description = "Avalanche GDumb: retrained from scratch on a class-balanced buffer"
    template = "GDumb"
    plugin_name = "GDumbPlugin"


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvGDumb]
