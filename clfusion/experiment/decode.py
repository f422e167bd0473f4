"""Decoding samples with their modality, every error naming the sample's origin (a manifest
row, a file): shared by the experiment's preparation, the saved model and the ROS replay."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from clfusion.core.errors import ClfusionError, DataError, SampleError


def load_raw(modality: Any, item: Any, origin: str) -> np.ndarray:
    """One sample decoded by ``modality`` (an in-memory array as it is), a decoder's error
    naming ``origin``. Shared: :mod:`clfusion.model.model` reads a predicted row the same way."""
    if isinstance(item, np.ndarray):
        return item
    try:
        return modality.load(Path(item))
    except ClfusionError as exc:
        raise DataError(f"{origin}: {exc}") from None
    except Exception as exc:  # a decoder's own exception still names the row
        raise DataError(f"{origin}: cannot read {item}: {exc}") from None


def wrap_sample_errors(dom: Any, call: Any, *args: Any, index: np.ndarray | None = None) -> Any:
    """``call(*args)`` (a modality's ``fit_prepare`` or ``prepare``), naming the failing
    sample's origin; ``index`` maps batch positions back to the domain's samples when the
    batch is a subset (the pre-training rows). Shared: :mod:`clfusion.model.model` prepares a
    saved model's rows with the same error messages."""
    try:
        return call(*args)
    except SampleError as exc:
        i = int(exc.index if index is None else index[exc.index])
        raise DataError(f"domain {dom.name!r}: {dom.origins[i]}: {exc.reason}") from None
    except ClfusionError as exc:
        raise DataError(f"domain {dom.name!r}: {exc}") from None


def load_domain(dom: Any, modality: Any, progress: bool) -> list[np.ndarray]:
    """Every sample of one domain decoded by its modality, a bad file named by its row.
    Shared: :mod:`clfusion.model.model` decodes the data it fits and learns the same way."""
    from clfusion.core.progress import bar as progress_bar

    pairs = list(zip(dom.items, dom.origins, strict=True))
    bar = progress_bar(pairs, desc=f"load {dom.name}", disable=not progress, leave=False)
    return [load_raw(modality, item, origin) for item, origin in bar]
