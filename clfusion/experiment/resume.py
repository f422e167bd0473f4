"""Checkpoints that let a killed ``bench`` or ``fit`` continue from its last finished experience.

A checkpoint is a bundle (:mod:`clfusion.core.bundle`: every file checksummed, the folder swapped
in atomically), so a kill at any instant leaves the previous checkpoint or the new one, never a
mix. It holds the strategy's learned state (``strategy.safetensors``, what
:meth:`~clfusion.core.strategy.Strategy.state_arrays` returns), the strategy's random-generator
state (:meth:`~clfusion.core.strategy.Strategy.resume_state`, JSON) and the run's progress (JSON):
which seeds are done with their results, how many experiences of the current seed are learned,
what the evaluator has measured so far. Nothing else is needed: the stream's order is drawn
from ``default_rng(seed)`` and replayed, and the extractors come from the extractor cache.

``settings`` are the arguments that decide the outcome; a checkpoint written under other
settings is refused, so ``--resume`` can never splice two different runs together. Nor onto
other data: a checkpoint bound to its source (:meth:`Checkpoint.bind`) records the data's
fingerprint (:mod:`clfusion.experiment.fingerprint`: every row's origin, label, group, split
and file size and time, the checkpoint layout's schema and the clfusion version), and a resume
on data that differs is refused in one line naming the first row that changed.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core.bundle import BundleReader, BundleWriter
from clfusion.core.errors import UsageError
from clfusion.core.files import sweep_litter
from clfusion.experiment.results import strict

STATE = "state.json"
STRATEGY = "strategy.safetensors"


class Checkpoint:
    """The checkpoint folder ``path`` of one run whose outcome ``settings`` decide."""

    def __init__(self, path: Path, settings: dict[str, Any], source: Any = None) -> None:
        self.path = Path(path)
        self.settings = strict(settings)
        self.source: Any = None
        self.fingerprint: dict[str, Any] | None = None
        if source is not None:
            self.bind(source)

    def bind(self, source: Any) -> None:
        """Record the fingerprint of the data (a :class:`~clfusion.core.source.Source`) the
        run learns from: saved with every checkpoint, checked by :meth:`load`."""
        from clfusion.experiment.fingerprint import source_fingerprint

        self.source, self.fingerprint = source, source_fingerprint(source)

    def exists(self) -> bool:
        return self.path.is_dir()

    def load(self) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
        """``(progress, strategy arrays)``, or ``None`` when there is no checkpoint. A damaged
        checkpoint is a one-line ``DataError``; other settings a one-line ``UsageError``."""
        if not self.exists():
            return None
        reader = BundleReader(self.path)
        state = reader.json(STATE)
        saved = state.get("settings") if isinstance(state, dict) else None
        if saved != self.settings:
            raise UsageError(f"--resume: {self.path} {_difference(saved, self.settings)}")
        self._check_data(state.get("data"))
        arrays = reader.arrays(STRATEGY)[0] if reader.has(STRATEGY) else {}
        return state["progress"], arrays

    def _check_data(self, saved: Any) -> None:
        """Refuse a checkpoint of other data (or another layout), naming what changed."""
        if self.fingerprint is None:
            return
        from clfusion.experiment.fingerprint import difference

        changed = difference(saved, self.fingerprint, self.source)
        if changed is not None:
            raise UsageError(
                f"cannot resume from {self.path}: the data changed since the checkpoint: "
                f"{changed}; start afresh without --resume"
            )

    def save(self, progress: dict[str, Any], arrays: dict[str, np.ndarray] | None) -> None:
        """Replace the checkpoint by ``progress`` and the strategy's ``arrays``, atomically."""
        writer = BundleWriter(self.path)
        try:
            # unsorted: dict order is stream order (domains), which the results keep
            state = {"settings": self.settings, "progress": strict(progress)}
            if self.fingerprint is not None:
                state["data"] = self.fingerprint
            writer.json(STATE, state, sort_keys=False)
            if arrays:
                writer.arrays(STRATEGY, arrays)
            writer.commit()
        except BaseException:
            writer.abort()
            raise

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)
        sweep_litter(self.path)


def _difference(saved: Any, now: dict[str, Any]) -> str:
    """Why a checkpoint does not fit: its first setting that differs, in one phrase."""
    if not isinstance(saved, dict):
        return "is not a checkpoint of this kind of run"
    for key in sorted(set(saved) | set(now)):
        if saved.get(key) != now.get(key):
            return (
                f"was written by a run with {key}={saved.get(key)!r}, this one has "
                f"{key}={now.get(key)!r}: resume with the same arguments, or start afresh "
                "without --resume"
            )
    return "does not match this run"


def settings_of(args: Any, *ignore: str) -> dict[str, Any]:
    """The parsed arguments that decide a run's outcome: all but ``ignore`` and the ones that
    only change what is shown or whether an old run may be replaced."""
    skip = {"resume", "force", "quiet", *ignore}
    return {k: v for k, v in sorted(vars(args).items()) if k not in skip}
