"""A logger chosen with ``clfusion bench --logger ncm-summary``: one line per seed on
standard error with the seed's A_D and the strategy's memory, and ``OUT/ncm-summary.csv``
with the same numbers."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from clfusion.core.files import atomic_write
from clfusion.core.hookspecs import hookimpl


class Summary:
    """Built once per run (strategy) and registered on clfusion's lifecycle hooks for it."""

    name = "ncm-summary"
    description = "one line per seed: A_D and memory (clfusion-ncm example plugin)"

    def __init__(self) -> None:
        self.lines = ["strategy,seed,A_D,memory_bytes"]

    @hookimpl
    def clfusion_after_run(self, run: dict, results: dict, strategy: Any, out: Path | None) -> None:
        memory = strategy.memory_bytes()
        print(
            f"ncm-summary: {run['strategy']} seed {run['seed']}: A_D {results['A_D']:.2f} %, "
            f"{memory} bytes",
            file=sys.stderr,
        )
        self.lines.append(f"{run['strategy']},{run['seed']},{results['A_D']!r},{memory}")
        if out is not None:
            atomic_write(Path(out) / "ncm-summary.csv", "\n".join(self.lines) + "\n")


@hookimpl
def clfusion_loggers() -> list[type]:
    return [Summary]
