"""Redraw the figures of docs/experiments.md from the stored results files of docs/results/.

A figure is never drawn from a run that is not stored: each entry of :data:`FIGURES` names a
results folder (``LABEL.json`` files, as tools/doc_tables.py reads them), the rows to draw and
the report plugin's file to keep. The rows are laid out as ``LABEL/results.json`` in a
temporary folder, ``clfusion report`` (:func:`clfusion.report.writer.write_report`, every
figure plugin) draws them there, and the chosen PNG is copied to docs/figures/.

    python tools/doc_figures.py
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: (results folder, rows in legend order, the report's file, the docs' file)
#: (more than 5 rows: the report draws bars, not the radar, so the bars are the figure)
AV_DIGITS = ["exfecam", "fecam", "fetril", "joint", "joint-frozen", "naive-add", "naive-concat"]
FIGURES = [
    (
        "docs/results/av-digits-disjoint",
        AV_DIGITS,
        "bars-av-digits.png",
        "docs/figures/bars-av-digits-disjoint.png",
    ),
    (
        "docs/results/av-digits-disjoint",
        AV_DIGITS,
        "a_t-av-digits.png",
        "docs/figures/a_t-av-digits-disjoint.png",
    ),
]


def draw(folder: str, rows: list[str], made: str, target: str, root: Path = ROOT) -> Path:
    """One figure: the report of ``rows`` of ``folder``, its file ``made`` copied to
    ``target``; rows without a stored file are left out."""
    from clfusion.report.writer import write_report

    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp) / "runs"
        for label in rows:
            source = root / folder / f"{label}.json"
            if source.exists():
                (runs / label).mkdir(parents=True)
                shutil.copy(source, runs / label / "results.json")
        if not runs.is_dir():
            raise ValueError(f"{folder}: none of the rows {rows} has a stored results file")
        write_report(runs, Path(tmp) / "report")
        out = root / target
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(Path(tmp) / "report" / made, out)
    return out


def main() -> int:
    for entry in FIGURES:
        print(f"wrote {draw(*entry).relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
