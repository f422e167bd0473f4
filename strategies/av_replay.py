"""av-replay: Avalanche's ``Replay`` (experience replay from a rehearsal buffer).

Each experience is trained on its rows together with batches from a buffer of earlier rows
(Avalanche's ``ReplayPlugin``, experience-balanced). The buffer holds ``per_class`` rows per
class seen (:class:`~clfusion_strategies.common.avalanche.RehearsalStrategy`), and its size is
recorded in results.json as ``rehearsal_buffer``.
"""

from __future__ import annotations

from clfusion_strategies.common.avalanche import RehearsalStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class AvReplay(RehearsalStrategy):
    """``avalanche.training.Replay``; ``per_class`` rows per class seen in the buffer."""

    name = "av-replay"
    description = "Avalanche Replay: rehearsal buffer of per_class rows per class"
    template = "Replay"
    plugin_name = "ReplayPlugin"


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvReplay]
