"""The pseudo-labelling of the authors' published code, as exFeCAM's ``mode=authors`` runs it.

Read from github.com/nilay121/Multimodal-Fusion-using-CL (the code the paper's repository
github.com/nilay121/Continual-learning-for-multimodal-data-fusion-of-a-soft-gripper points to),
``train_test.py``:

* ``train_phase``: after each labeled batch, one random row of the batch joins its class's
  buffer while the buffer holds at most ``store_features_per_class = 5`` rows before the append
  (``len(...) <= 5``), so at most 6 rows a class (:func:`remember_one`).
* ``unlabelledPrediction``: for each class of the current experience, the whole unlabeled set is
  read in batches of the buffer's size, unshuffled, and ``CosineSimilarity(dim=1)`` compares
  buffer row i with unlabeled row i of each batch, not every pair; a row at or above the
  threshold is labeled with that class, so a row can be taken by both classes of an experience
  (:func:`paired_pseudo_labels`).
* the accepted rows of a class then go through ``prototype_training`` once, as one batch of a
  seen class: the mean is averaged with theirs and the shrunk covariance is not touched
  (:class:`PseudoMeans`).

Nothing here keeps a raw unlabeled row: only sums and counts until the experience ends.

:class:`ModeDefaults` holds what exFeCAM's parameters default to in each mode (the authors'
threshold and buffer, the gate of ``exact`` mode) when they are left ``None``.
"""

from __future__ import annotations

import numpy as np
from clfusion_strategies.common.prototypes import l2_normalize

#: the authors' buffer: ``store_features_per_class = 5`` and the ``<=`` test admit 6 rows
AUTHORS_BUFFER = 6
#: ``train_phase``'s thresholds: ``ssl_type == "random"`` 0.6, ``"unique"`` 0.55
AUTHORS_THRESHOLD = {"random": 0.6, "unseen": 0.55}

#: the pseudo-label gate's quantile in exFeCAM's ``exact`` mode (its module docstring): the
#: best trial of ``clfusion tune`` on the validation split with the held share
#: (``common/pseudo.py``'s DEFAULT_SHARE); any of 0.23-0.87 scored the same there. (0.25
#: before, chosen by counting hidden labels of accepted rows: label use, issue 32)
DEFAULT_GATE = 0.8

Key = tuple[str, int]


class ModeDefaults:
    """exFeCAM's settings whose default depends on the mode (``authors`` takes the published
    code's values): what is in force when the parameter is left ``None``."""

    mode: str
    threshold: float | None
    buffer_per_class: int | None
    gate: float | None

    @property
    def cosine_threshold(self) -> float:
        """The threshold in force: ``threshold``, else 0.6 in ``authors`` mode, else 0.8."""
        if self.threshold is not None:
            return float(self.threshold)
        return AUTHORS_THRESHOLD["random"] if self.mode == "authors" else 0.8

    @property
    def buffer_size(self) -> int:
        """The buffer in force: ``buffer_per_class``, else 6 in ``authors`` mode, else 10."""
        if self.buffer_per_class is not None:
            return int(self.buffer_per_class)
        return AUTHORS_BUFFER if self.mode == "authors" else 10

    @property
    def gate_quantile(self) -> float:
        """The gate in force: ``gate``, or by default :data:`DEFAULT_GATE` (0.8) in ``exact``
        mode and off (0) otherwise."""
        if self.gate is not None:
            return float(self.gate)
        return DEFAULT_GATE if self.mode == "exact" else 0.0


def remember_one(
    buffer: dict[Key, np.ndarray],
    X: np.ndarray,
    y: np.ndarray,
    domain: str,
    size: int,
    rng: np.random.Generator,
) -> None:
    """One random row of the batch joins its class's buffer if that holds fewer than
    ``size`` rows (``train_phase``'s ``rand_idx``)."""
    if size == 0 or len(y) == 0:
        return
    i = int(rng.integers(0, len(y)))
    key = (domain, int(y[i]))
    held = buffer.get(key)
    if held is None:
        buffer[key] = X[i][None].copy()
    elif len(held) < size:
        buffer[key] = np.vstack([held, X[i]])


def paired_pseudo_labels(
    X: np.ndarray, refs: dict[int, np.ndarray], offset: int, threshold: float
) -> dict[int, np.ndarray]:
    """Per buffered class, the mask of rows it takes: unlabeled row ``offset + k`` of the
    experience (``k`` its index in ``X``) is compared with buffer row ``(offset + k) % m`` of
    that class (``m`` rows), as the authors' unshuffled batches of the buffer's size pair
    them."""
    rows = l2_normalize(X)
    index = offset + np.arange(len(X))
    taken = {}
    for cls, buf in refs.items():
        paired = l2_normalize(buf)[index % len(buf)]
        taken[cls] = np.einsum("ij,ij->i", rows, paired) >= threshold
    return taken


class PseudoMeans:
    """Per class, the sum and count of the rows pseudo-labeled during the experience; applied
    once when it ends, as the authors' one ``prototype_training`` call per class."""

    def __init__(self) -> None:
        self.sums: dict[Key, np.ndarray] = {}
        self.counts: dict[Key, int] = {}

    def add(self, key: Key, rows: np.ndarray) -> None:
        if len(rows):
            self.sums[key] = self.sums.get(key, 0.0) + rows.sum(axis=0)
            self.counts[key] = self.counts.get(key, 0) + len(rows)

    def apply(self, prototypes: dict[Key, tuple[np.ndarray, np.ndarray]]) -> list[Key]:
        """Average each class's stored mean with its pseudo-labeled rows' mean, keep its
        covariance; return the classes changed and forget the sums."""
        changed = []
        for key, total in sorted(self.sums.items()):
            mean, cov = prototypes[key]
            prototypes[key] = ((mean + total / self.counts[key]) / 2, cov)
            changed.append(key)
        self.sums.clear()
        self.counts.clear()
        return changed
