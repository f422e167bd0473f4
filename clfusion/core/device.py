"""Which torch device pre-training, feature extraction and the network baselines run on.

Set once when a command starts (``--device``), like the thread count: ``cpu`` by default,
``cuda`` (or ``cuda:N``) where torch sees a CUDA GPU. Asking for a GPU torch cannot see is a
one-line error before any work, never a silent fall back to the CPU. Networks are built and
kept on the CPU (their initial weights come from CPU generators, their saved state is CPU
arrays); they move to the device to train or run and come back after, so everything stored
is the same kind of array whatever the device. A GPU's floating-point sums differ from the
CPU's, so the device is part of the extractor cache key (for a GPU) and of results.json.
"""

from __future__ import annotations

import re

from clfusion.core.errors import UsageError

#: ``--device`` when it is not given
DEFAULT_DEVICE = "cpu"

_current = DEFAULT_DEVICE


def check_device(name: str) -> str:
    """``name`` normalised (``cpu``, ``cuda``, ``cuda:N``), or a one-line ``UsageError`` when
    it is not a device or torch cannot use it here."""
    text = str(name).strip().lower()
    if text == "cpu":
        return text
    if not re.fullmatch(r"cuda(:\d+)?", text):
        raise UsageError(f"--device must be cpu, cuda or cuda:N, got {name!r}")
    import torch

    if not torch.cuda.is_available():
        raise UsageError(
            f"--device {text}: torch sees no CUDA GPU on this machine (or this torch build "
            "has no CUDA support); use --device cpu"
        )
    index = int(text.partition(":")[2] or 0)
    if index >= torch.cuda.device_count():
        raise UsageError(
            f"--device {text}: torch sees {torch.cuda.device_count()} CUDA GPU(s), numbered from 0"
        )
    return text


def use_device(name: str) -> str:
    """Check ``name`` and make it the device of this process; return it."""
    global _current
    _current = check_device(name)
    return _current


def current_device() -> str:
    """The device in force (``cpu`` unless :func:`use_device` chose another)."""
    return _current
