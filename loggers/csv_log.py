"""The per-experience CSV every ``clfusion bench`` run writes: ``experiences.csv`` beside
results.json, one row per seed and experience, rewritten whole after each experience (an
interrupted run leaves a valid file of the experiences it finished)."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any, ClassVar

from clfusion.core.files import atomic_write
from clfusion.core.hookspecs import hookimpl

COLUMNS = (
    "strategy", "seed", "experience", "domain", "domain_index", "classes", "a_t",
    "accuracy_row", "memory_bytes",
)  # fmt: skip


class CSVLogger:
    """One ``experiences.csv`` per run folder."""

    name: ClassVar[str] = "csv"
    description: ClassVar[str] = "per-experience a_t and memory as OUT/experiences.csv (always on)"
    extra: ClassVar[str | None] = None

    def __init__(self) -> None:
        self.rows: dict[Path, list[dict[str, Any]]] = {}

    @hookimpl
    def clfusion_after_experience(
        self, run: dict, experience: dict, metrics: dict, strategy: Any, out: Path | None
    ) -> None:
        if out is None:  # a run that writes nothing (clfusion tune)
            return
        rows = self.rows.setdefault(Path(out), [])
        rows.append(
            {
                "strategy": run.get("strategy"),
                "seed": run["seed"],
                "experience": experience["index"],
                "domain": experience["domain"],
                "domain_index": experience["domain_index"],
                "classes": " ".join(str(c) for c in experience["classes"]),
                "a_t": f"{metrics['a_t']:.4f}",
                "accuracy_row": " ".join(f"{a:.4f}" for a in metrics["accuracy_row"]),
                "memory_bytes": int(strategy.memory_bytes()),
            }
        )
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write(Path(out) / "experiences.csv", text.getvalue())


@hookimpl
def clfusion_loggers() -> list[type]:
    return [CSVLogger]
