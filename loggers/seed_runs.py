"""What the built-in loggers share: each seed's open run (a TensorBoard writer, an MLflow run, a
W&B run), kept from the seed's first experience to the end of its run, and the domains whose
extractor this run pre-trained. Not a logger: no entry point names this module."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Generic, TypeVar

T = TypeVar("T")


class SeedRuns(Generic[T]):
    """The open run of each (run folder, seed), started on first use. Keyed on the folder too,
    because one logger instance serves every run of its process (several ``bench --out``
    folders, seeds run one after the other)."""

    def __init__(self, start: Callable[[dict, Path, dict], T]) -> None:
        #: ``start(run, out, params)``: a new run for ``run["seed"]`` in the folder ``out``
        self.start = start
        self.open: dict[tuple[Path, int], T] = {}

    def get(self, run: dict, out: Path, params: dict) -> T:
        """The seed's open run, started now if it has none."""
        key = (Path(out), run["seed"])
        if key not in self.open:
            self.open[key] = self.start(run, out, params)
        return self.open[key]

    def forget(self, run: dict, out: Path) -> None:
        """Drop the seed's run once the logger has closed it (its run ended)."""
        del self.open[(Path(out), run["seed"])]


def trained(pretrain: dict) -> dict:
    """The domains whose extractor was pre-trained in this run, by name: an extractor taken from
    the cache has no epochs and nothing to log."""
    return {d: p for d, p in pretrain.items() if p["epochs"]}
