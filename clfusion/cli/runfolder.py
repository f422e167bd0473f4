"""``bench --out D`` as a whole: a run writes into ``.D.partial`` beside ``D`` and swaps it in
at the end, so ``D`` always holds one complete run (the old one or the new one, never
config.json of one beside results.json of another), whatever instant the run is killed at.

The partial folder also holds the run's checkpoints (``.checkpoint``, one per strategy with
several), so ``--resume`` continues in it; a run without ``--resume`` discards it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from clfusion.core.errors import UsageError
from clfusion.core.files import partial_folder, swap_folder, sweep_litter

#: what marks a folder as a bench run's (one run, a comparison, or a config being run)
RUN_FILES = ("results.json", "comparison.md", "config.json")
CHECKPOINT = ".checkpoint"


def holds_run(folder: Path) -> Path | None:
    """The file that shows ``folder`` holds a bench run (its results, a comparison, or a
    run's results one level down), or ``None``."""
    if not folder.is_dir():
        return None
    for name in RUN_FILES:
        if (folder / name).is_file():
            return folder / name
    for sub in sorted(folder.iterdir()):
        if sub.is_dir() and (sub / "results.json").is_file():
            return sub / "results.json"
    return None


def _has_checkpoint(folder: Path) -> bool:
    if (folder / CHECKPOINT).is_dir():
        return True
    return folder.is_dir() and any((sub / CHECKPOINT).is_dir() for sub in folder.iterdir())


def stage(out: Path, *, resume: bool, force: bool) -> Path:
    """The partial folder a run of ``--out out`` writes into (module docstring): a killed run's
    with ``resume`` (when it holds a checkpoint), else a new one (created by the first file
    written, so a bad option found later leaves nothing behind). An earlier run in ``out`` is
    refused without ``force`` or ``resume``, and a folder that is not a run's at all is never
    replaced (what a user keeps there would go with it)."""
    out = _absolute(out)
    if not out.name:
        raise UsageError(f"--out {out} is the root folder, which a run cannot replace")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a folder; choose another folder")
    sweep_litter(out)
    part = partial_folder(out)
    found = holds_run(out)
    if found is None and out.is_dir() and any(out.iterdir()):
        first = sorted(p.name for p in out.iterdir())[0]
        raise UsageError(
            f"--out {out} holds files that are not a clfusion run ({first} ...), which "
            "replacing it would delete; choose a new or empty folder"
        )
    if resume and _has_checkpoint(part):
        return part
    if resume and found is not None:
        raise UsageError(f"--resume: the run in {out} is complete ({found})")
    if found is not None and not (force or resume):
        raise UsageError(
            f"--out {out} already holds a run ({found}); choose another folder or pass "
            "--force to replace it"
        )
    if part.exists():  # a killed run's, not resumed: its checkpoint is discarded
        shutil.rmtree(part)
    return part  # made by the first file written into it


def finish(part: Path, out: Path) -> Path:
    """Swap the finished run in: ``out`` replaced as a whole (its old content removed)."""
    return swap_folder(part, _absolute(out))


def _absolute(out: Path) -> Path:
    """``out`` with ``.`` and ``..`` resolved (``--out .`` names the current folder), links
    kept: the partial folder goes beside the folder the user named."""
    return Path(os.path.abspath(out))
