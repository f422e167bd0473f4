"""av-gdumb: Avalanche's ``GDumb`` (a class-balanced buffer, the network retrained on it).

GDumb keeps a class-balanced buffer of the stream and, at every experience, resets the network
to its initial weights and trains it on the buffer alone. The buffer holds ``per_class`` rows
per class seen (:class:`~clfusion_strategies.common.avalanche.RehearsalStrategy`).
"""

from __future__ import annotations

from typing import Any

from clfusion_strategies.common.avalanche import Learner, RehearsalStrategy

from clfusion.core.hookspecs import hookimpl
from clfusion.core.strategy import Strategy


class AvGDumb(RehearsalStrategy):
    """``avalanche.training.GDumb``; ``per_class`` rows per class seen in the buffer."""

    name = "av-gdumb"
    description = "Avalanche GDumb: retrained from scratch on a class-balanced buffer"

    def build(self, dim: int) -> Any:
        from avalanche.training import GDumb

        model, optimizer, criterion = self.network(dim)
        return GDumb(
            model=model,
            optimizer=optimizer,
            criterion=criterion,
            mem_size=self.per_class,
            **self.common(),
        )

    def _plugin(self, learner: Learner) -> Any:
        from avalanche.training.plugins import GDumbPlugin

        return next(p for p in learner.template.plugins if isinstance(p, GDumbPlugin))

    def resize(self, learner: Learner) -> None:
        plugin = self._plugin(learner)
        plugin.mem_size = plugin.storage_policy.max_size = self.per_class * learner.seen

    def rows(self, learner: Learner) -> int:
        return len(self._plugin(learner).storage_policy.buffer)


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvGDumb]
