"""What a results.json records about how it was made (its ``provenance`` object): versions,
the git commit of a source checkout, the command line, the resolved options, the extractor
cache keys and the time, so that a number can be traced to the run that gave it."""

from __future__ import annotations

import platform
import shlex
import subprocess
import sys
from datetime import datetime, timezone
from functools import cache
from pathlib import Path
from typing import Any


@cache
def git_commit() -> str | None:
    """The commit of the checkout clfusion runs from (an editable install), else ``None``:
    an installed wheel has no repository to ask."""
    here = Path(__file__).resolve().parent
    try:
        done = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    sha = done.stdout.strip()
    return sha if done.returncode == 0 and len(sha) == 40 else None


def command_line(argv: list[str] | None) -> str:
    """The command as a shell would take it again (``argv`` without the program name)."""
    args = sys.argv[1:] if argv is None else argv
    return shlex.join(["clfusion", *args])


def collect(argv: list[str] | None, options: dict[str, Any], prepared: Any) -> dict[str, Any]:
    """results.json's ``provenance``: ``clfusion``, ``git_commit``, ``torch``, ``numpy``,
    ``python``, ``command``, ``options`` (every resolved option, as ``config.json``),
    ``extractor_cache`` (cache key per domain, ``None`` for a domain with no extractor to
    pre-train) and ``timestamp`` (UTC, ISO 8601)."""
    import numpy
    import torch

    from clfusion import __version__

    return {
        "clfusion": __version__,
        "git_commit": git_commit(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "python": platform.python_version(),
        "command": command_line(argv),
        "options": options,
        "extractor_cache": {
            name: ext.cache_key for name, ext in sorted(prepared.extractors.items())
        },
        "timestamp": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
