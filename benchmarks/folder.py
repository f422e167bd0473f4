"""The ``folder`` benchmark: bring your own data with ``--data PATH``.

``PATH`` is a folder with ``manifest.csv`` or a single ``.npz`` file (layouts in
``docs/data.md``); all checking happens in :mod:`clfusion.experiment.data`, so every command that
reads
the folder reports the same errors, each naming its file and row.
"""

from __future__ import annotations

from pathlib import Path

from clfusion.core.errors import DataError
from clfusion.core.hookspecs import hookimpl
from clfusion.core.source import Source
from clfusion.experiment.data import load_folder, registered_modalities


class FolderBenchmark:
    """Reads the user's data; the splits and domains are whatever the manifest declares."""

    name = "folder"
    description = "your own data: --data DIR with manifest.csv, or --data FILE.npz (features)"
    needs_data = True

    def build(self, data: Path | None) -> Source:
        """Load ``data``; the declaration is taken as written (the runner divides empty splits
        with its own seed)."""
        if data is None:
            raise DataError(
                "benchmark 'folder' needs --data PATH (a folder with manifest.csv or a .npz file)"
            )
        # registered_modalities() imports the plugin registry only now, never at module import:
        # this module is itself loaded by that registry.
        return load_folder(Path(data), registered_modalities())


@hookimpl
def clfusion_benchmarks() -> list[FolderBenchmark]:
    return [FolderBenchmark()]
