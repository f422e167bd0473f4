"""Precomputed feature vectors (``.npy``), used as they are.

For data a user has already turned into vectors (another extractor, hand-made sensor
features) there is nothing to pre-train: ``build_network`` returns ``None`` and the core uses
the prepared vectors directly as features. Checks are strict because a NaN or a ragged vector
would otherwise surface much later as a singular covariance matrix.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from clfusion.core.errors import DataError
from clfusion.core.hookspecs import hookimpl
from clfusion.core.modality import ModalityBase

if TYPE_CHECKING:
    from torch import nn


def _check_vector(array: Any, where: str) -> np.ndarray:
    """Return ``array`` as a finite float32 1-D vector or raise ``DataError`` saying why.

    Booleans and integers count as numeric; complex, string and object arrays do not. The
    finiteness check runs after the float32 cast, so float64 values beyond float32's range
    (which would become infinite) are refused too.
    """
    if not isinstance(array, np.ndarray):
        raise DataError(f"{where}: expected a numpy array, got {type(array).__name__}")
    if array.ndim != 1:
        raise DataError(f"{where}: expected a 1-D vector, got shape {array.shape}")
    if array.size == 0:
        raise DataError(f"{where}: vector is empty")
    if not (
        array.dtype == np.bool_
        or np.issubdtype(array.dtype, np.integer)
        or np.issubdtype(array.dtype, np.floating)
    ):
        raise DataError(f"{where}: values must be real numbers, got dtype {array.dtype}")
    with np.errstate(over="ignore"):
        vector = array.astype(np.float32)
    if not np.all(np.isfinite(vector)):
        bad = int(np.flatnonzero(~np.isfinite(vector))[0])
        raise DataError(f"{where}: non-finite value {float(array[bad])} at index {bad}")
    return vector


class FeaturesModality(ModalityBase):
    """1-D feature vectors stored one per ``.npy`` file; identity extractor."""

    name = "features"
    description = "precomputed 1-D feature vectors (.npy), used as they are"
    extensions = (".npy",)
    #: nothing to pre-train, so clfusion carves no pre-training rows from this domain
    trainable = False

    def load(self, path: Path) -> np.ndarray:
        """Read one ``.npy`` file (no pickles: a data file must not run code) as float32."""
        path = Path(path)
        try:
            array = np.load(path, allow_pickle=False)
        except Exception as exc:  # OSError, ValueError (pickled/corrupt), EOFError, ...
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise DataError(f"cannot read features {path}: {reason}") from exc
        if not isinstance(array, np.ndarray):  # an .npz archive gives an NpzFile
            if hasattr(array, "close"):
                array.close()
            raise DataError(f"cannot read features {path}: not a single .npy array")
        return _check_vector(array, f"cannot read features {path}")

    def prepare(
        self, raws: Sequence[np.ndarray], state: dict[str, np.ndarray] | None
    ) -> np.ndarray:
        """Stack the vectors to float32 ``(N, D)``; all must have the same length ``D``."""
        vectors = [_check_vector(raw, f"features sample {i}") for i, raw in enumerate(raws)]
        if not vectors:
            return np.empty((0, 0), dtype=np.float32)
        length = len(vectors[0])
        for i, vector in enumerate(vectors):
            if len(vector) != length:
                raise DataError(
                    f"features sample {i}: length {len(vector)} differs from sample 0's {length}"
                )
        return np.stack(vectors).astype(np.float32, copy=False)

    def build_network(
        self, input_shape: tuple[int, ...], n_classes: int
    ) -> tuple[nn.ModuleList, nn.Module] | None:
        """No network: the vectors are the features."""
        return None

    def config(self) -> dict[str, Any]:
        """Identity extractor: nothing is trained, but the key still names what was done."""
        return {**super().config(), "extractor": "identity"}


@hookimpl
def clfusion_modalities() -> list[Any]:
    """Register the features modality."""
    return [FeaturesModality()]
