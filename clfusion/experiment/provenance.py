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


def collect(argv: list[str] | None, options: dict[str, Any], draws: Any) -> dict[str, Any]:
    """results.json's ``provenance``: ``clfusion``, ``git_commit``, ``torch``, ``numpy``,
    ``python``, ``command``, ``options`` (every resolved option, as ``config.json``),
    ``extractor_cache`` (cache key per domain, ``None`` for a domain with no extractor to
    pre-train), ``extractors`` (per domain the SHA-256 of the extractor's weights, as a model
    bundle records it; ``None`` likewise), ``data`` (per domain the SHA-256 of its
    ``decoded`` samples and ``prepared`` inputs), ``decoders`` (:func:`decoders`) and
    ``timestamp`` (UTC, ISO 8601). ``draws``: the run's
    :class:`~clfusion.experiment.prepare.Draws`; where its seeds drew several extractors, a
    domain's cache key and digest are lists, one per seed in seed order."""
    import numpy
    import torch

    from clfusion import __version__

    seeds = sorted(draws.by_seed)
    prepared = [draws.by_seed[s] for s in seeds]
    return {
        "clfusion": __version__,
        "git_commit": git_commit(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "python": platform.python_version(),
        "command": command_line(argv),
        "options": options,
        "extractor_cache": _per_domain(
            [{n: e.cache_key for n, e in p.extractors.items()} for p in prepared]
        ),  # fmt: skip
        "extractors": _per_domain([digests(p) for p in prepared]),
        "data": {name: dict(d) for name, d in sorted(draws.first.digests.items())},
        "decoders": decoders(),
        "timestamp": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def digests(prepared: Any) -> dict[str, str | None]:
    """Per domain the SHA-256 of a preparation's extractor weights (``None``: no network)."""
    return {name: ext.digest() for name, ext in sorted(prepared.extractors.items())}


def _per_domain(values: list[dict[str, Any]]) -> dict[str, Any]:
    """Per domain the one value every seed shares, or the list of each seed's."""
    out: dict[str, Any] = {}
    for name in sorted(values[0]):
        seen = [v[name] for v in values]
        out[name] = seen[0] if len(set(seen)) == 1 else seen
    return out


#: the libraries that decode and prepare samples (a file's bytes to a prepared array), by the
#: distribution that installs them; ``opencv`` is whichever OpenCV wheel is installed
DECODERS = {
    "soundfile": ("soundfile",),
    "librosa": ("librosa",),
    "soxr": ("soxr",),
    "scipy": ("scipy",),
    "opencv": ("opencv-python-headless", "opencv-python", "opencv-contrib-python"),
    "numpy": ("numpy",),
    "torch": ("torch",),
}


@cache
def decoders() -> dict[str, str | None]:
    """The versions of the decoding libraries (:data:`DECODERS`; ``None``: not installed)
    and of the libsndfile soundfile loads: the same file may decode or prepare otherwise
    under other versions (librosa's STFT runs on scipy's FFT)."""
    from importlib import metadata

    found: dict[str, str | None] = {}
    for name, dists in DECODERS.items():
        found[name] = None
        for dist in dists:
            try:
                found[name] = metadata.version(dist)
                break
            except metadata.PackageNotFoundError:
                continue
    try:
        import soundfile

        found["libsndfile"] = str(soundfile.__libsndfile_version__)
    except (ImportError, OSError, AttributeError):  # soundfile without its library
        found["libsndfile"] = None
    return found
