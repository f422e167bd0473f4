"""av-lwf: Avalanche's ``LwF`` (Learning without Forgetting, rehearsal-free).

LwF distils the previous network's outputs on the new experience's rows into the network it
trains: ``alpha`` weighs the distillation loss, ``temperature`` softens both distributions. It
keeps no rows, only the previous network.
"""

from __future__ import annotations

from clfusion_strategies.common.avalanche import AvalancheStrategy, Param

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import NON_NEGATIVE, POSITIVE
from clfusion.core.strategy import Strategy


class AvLwF(AvalancheStrategy):
    """``avalanche.training.LwF``; ``alpha`` and ``temperature`` as above; its memory is the
    previous network it distils from."""

    name = "av-lwf"
    description = "Avalanche LwF: distillation from the previous network (rehearsal-free)"
    template = "LwF"
    params = {"alpha": Param(1.0, NON_NEGATIVE), "temperature": Param(2.0, POSITIVE)}
    plugin_name = "LwFPlugin"
    plugin_state = ("lwf.prev_model",)


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvLwF]
