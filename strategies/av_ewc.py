"""av-ewc: Avalanche's ``EWC`` (Elastic Weight Consolidation, rehearsal-free).

EWC adds ``ewc_lambda`` times a Fisher-weighted distance to the weights learned on earlier
experiences to the loss (Avalanche's ``separate`` mode: one penalty per past experience). It
keeps no rows, only the importances and a copy of the weights.
"""

from __future__ import annotations

from clfusion_strategies.common.avalanche import AvalancheStrategy, Param

from clfusion.core.hookspecs import hookimpl
from clfusion.core.params import NON_NEGATIVE
from clfusion.core.strategy import Strategy


class AvEWC(AvalancheStrategy):
    """``avalanche.training.EWC``; ``ewc_lambda`` is the regularisation strength; its memory
    is the importances and saved weights of every past experience."""

    name = "av-ewc"
    description = "Avalanche EWC: Fisher-weighted penalty on earlier weights (rehearsal-free)"
    template = "EWC"
    params = {"ewc_lambda": Param(100.0, NON_NEGATIVE)}
    plugin_name = "EWCPlugin"
    plugin_state = ("importances", "saved_params")


@hookimpl
def clfusion_strategies() -> list[type[Strategy]]:
    return [AvEWC]
