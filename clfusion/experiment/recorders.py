"""What an experiment writes beside results.json while it runs: ``experiences.csv``, one row
per seed and experience, rewritten whole after each experience (an interrupted run leaves a
valid file of the experiences it finished). A results file like results.json, written by the
experiment itself, not a logger a user chooses; its ``classes`` are names, ``|``-separated.
After the fixed :data:`COLUMNS`, one column per per-experience metric plugin (``bwt``,
``fwt`` so far: the value after that experience for its domain), empty where it has no value
yet."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from clfusion.core.files import atomic_write
from clfusion.core.hookspecs import hookimpl

COLUMNS = (
    "strategy", "seed", "experience", "domain", "domain_index", "classes", "a_t",
    "accuracy_row", "memory_bytes",
)  # fmt: skip


class ExperienceTable:
    """``out/experiences.csv`` of one experiment, on its lifecycle hooks."""

    def __init__(self, out: Path, classes: list[str] | None = None) -> None:
        self.path = Path(out) / "experiences.csv"
        #: the stream's class names by index: the ``classes`` column holds names, so a
        #: reader need not know the stream's class order to tell what was learned
        self.classes = classes
        self.rows: list[dict[str, Any]] = []
        #: the metric plugins' columns, in the order they first came
        self.extra: list[str] = []

    def resume(self, seeds_done: int, current_seed_done: int) -> None:
        """Continue an interrupted run's table: keep the rows it wrote for the experiences
        learned before the interruption (every experience of the first ``seeds_done`` seeds,
        the first ``current_seed_done`` of the next), so the finished file is whole."""
        if not self.path.is_file():
            return
        with open(self.path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            rows = list(reader)
            self.extra = [c for c in reader.fieldnames or [] if c not in COLUMNS]
        self.rows = [
            r
            for r in rows
            if int(r["seed"]) < seeds_done
            or (int(r["seed"]) == seeds_done and int(r["experience"]) < current_seed_done)
        ]

    @hookimpl
    def clfusion_after_experience(
        self, run: dict, experience: dict, metrics: dict, strategy: Any
    ) -> None:
        """One row more, the file rewritten; the experience's class names ``|``-separated
        (a name may hold a space)."""
        names = self.classes
        self.rows.append(
            {
                "strategy": run.get("strategy"),
                "seed": run["seed"],
                "experience": experience["index"],
                "domain": experience["domain"],
                "domain_index": experience["domain_index"],
                "classes": "|".join(str(names[c] if names else c) for c in experience["classes"]),
                "a_t": f"{metrics['a_t']:.4f}",
                "accuracy_row": " ".join(f"{a:.4f}" for a in metrics["accuracy_row"]),
                "memory_bytes": int(strategy.memory_bytes()),
                **{k: _cell(v) for k, v in metrics.items() if k not in (*COLUMNS, "accuracy_row")},
            }
        )
        self.extra += [k for k in self.rows[-1] if k not in COLUMNS and k not in self.extra]
        text = io.StringIO()
        fields = [*COLUMNS, *self.extra]
        writer = csv.DictWriter(text, fieldnames=fields, lineterminator="\n", restval="")
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write(self.path, text.getvalue())


def _cell(value: Any) -> str:
    """A metric plugin's value as a cell: four decimals, empty where undefined."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    return f"{float(value):.4f}"
